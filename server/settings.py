"""Typed settings, read from ``NAVTILES_*`` environment variables (and CLI flags that override them)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated
from urllib.parse import urlsplit

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="NAVTILES_", extra="ignore")

    data_dir: Path = Field(Path("var"), description="sqlite database, uploads and built tiles live here")
    database_url: str | None = Field(None, description="the metadata database: sqlite:///path or "
                                     "postgresql://user@host:port/db (default: navtiles.sqlite3 in the data dir)")
    host: str = "127.0.0.1"
    port: int = 8000
    bootstrap_key: SecretStr | None = Field(None, description="an admin key accepted without being stored")

    max_upload_bytes: int = Field(2 * 1024**3, description="uploads above this size are refused with 413")
    max_points: int = Field(50_000_000, description="point clouds above this count are refused with 413")
    max_audio_bytes: int = Field(64 * 1024**2, ge=1, description="audio clips above this size are refused with 413 "
                                 "while they stream in")
    max_json_bytes: int = Field(8 * 1024**2, ge=1, description="any other request body (JSON) above this size is "
                                "refused with 413 while it streams in")

    workers: int = Field(1, ge=0, description="embedded worker threads claiming jobs; 0 leaves jobs to `navtiles worker`")
    audio_workers: int = Field(1, ge=0, description="worker threads beside those that take only audio jobs, so a clip "
                               "is analysed while a map builds (a pool with no general worker has none)")
    nav: bool = Field(True, description="builds include navigation cells, their PVS and per-cell LOD")
    nav_params: dict = Field(default_factory=dict, description='JSON overrides of the navigation parameters, e.g. {"cells": {"voxel_m": 2}} (see workers/navmap.py)')
    nav_processes: int = Field(2, ge=1, description="worker processes of the PVS stage (unless NAVTILES_DASK_SCHEDULER is set)")
    job_lease_s: float = Field(30.0, gt=0, description="a running job whose lease is older than this is claimed again")
    job_poll_s: float = Field(0.5, gt=0)
    job_max_attempts: int = Field(3, ge=1)

    rate_reports_per_s: float = Field(100.0, ge=0, description="POST /api/reports requests per second per key, "
                                      "sustained (token bucket per server process; 0: no limit)")
    rate_reports_burst: int = Field(1000, ge=1, description="POST /api/reports requests a key may send at once")
    rate_audio_per_s: float = Field(1.0, ge=0, description="POST /api/sensors/{id}/audio clips per second per key, "
                                    "sustained (0: no limit)")
    rate_audio_burst: int = Field(120, ge=1, description="audio clips a key may send at once")
    rate_uploads_per_s: float = Field(0.1, ge=0, description="POST /api/maps uploads per second per key, sustained "
                                      "(0: no limit)")
    rate_uploads_burst: int = Field(30, ge=1, description="map uploads a key may send at once")

    demo: bool = Field(False, description="generate and ingest the demo city on first start")
    demo_points: int = Field(1_000_000, ge=100_000, le=5_000_000)
    demo_seed: int = 7
    demo_update: bool = Field(True, description="once the demo map and its cells are built, the demo queues its "
                                                "version 2: a re-survey after four edits (needs nav)")
    demo_sensors: bool = Field(True, description="the demo also registers data-ferrying sensors (with their radio "
                                                 "range and data waiting) on the demo map")

    otel: bool = Field(False, description="FastAPI's OpenTelemetry spans, metrics and logs, for a process with an "
                                           "OpenTelemetry SDK configured; off, requests skip its check")
    tak_url: str | None = Field(None, description="push the CoT form of new events to a TAK server or ATAK: "
                                "udp://host:port (one datagram per event) or tcp://host:port (a stream, "
                                "reconnecting with backoff); none by default (see docs/tak.md)")
    tak_stale_s: float = Field(600.0, gt=0, le=31_536_000, description="a CoT event goes stale this many seconds "
                               "after the later of its time and its receipt")
    tak_types: dict[str, str] = Field(default_factory=dict, description='CoT types by event type, e.g. {"radiation": '
                                      '"b-d-c-n-r"} (JSON); the others a-u-G')
    tak_sensor_ce_m: float = Field(5.0, ge=0, description="CoT ce (1 sigma, m) of an event at its sensor's registered position")
    tak_sensor_le_m: float = Field(5.0, ge=0, description="CoT le (1 sigma, m) of an event at its sensor's registered position")
    tak_report_ce_m: float = Field(10.0, ge=0, description="CoT ce (1 sigma, m) of a position a report carried")
    tak_report_le_m: float = Field(15.0, ge=0, description="CoT le (1 sigma, m) of a position a report carried")
    tak_queue: int = Field(10_000, ge=1, description="CoT events waiting for a slow or absent TAK receiver; "
                           "past this the oldest are dropped")
    tak_backoff_s: float = Field(0.5, gt=0, description="first wait before reconnecting to a TCP TAK receiver (doubles)")
    tak_backoff_max_s: float = Field(30.0, gt=0, description="longest wait between TCP reconnection attempts")
    tak_write_timeout_s: float = Field(10.0, gt=0, description="a TCP TAK receiver that takes no data for this long "
                                       "is dropped and reconnected")
    web_dist: Path | None = Field(None, description="built viewer to serve at /; default web/dist of the checkout")
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="origins whose browser pages may call the API and fetch tiles "
                                          "(comma-separated, * for any); none by default")

    tile_url_secret: SecretStr | None = Field(
        None, description="the secret signing tile URLs (docs/scaling.md): set, POST /api/maps/{id}/tile-token hands "
                          "out tokens that nginx's secure_link (deploy/nginx.conf, the same secret) and the tile "
                          "routes accept instead of a key, and map answers and stream plans name token URLs; "
                          "unset: tiles need a key and the route answers 404")
    tile_url_base: str | None = Field(
        None, description="the public origin serving /tiles (nginx or a CDN), e.g. https://tiles.example.org: the "
                          "token URLs the API hands out are absolute on it; unset: relative to the API (needs "
                          "NAVTILES_TILE_URL_SECRET)")

    @field_validator("tile_url_base", mode="before")
    @classmethod
    def _base(cls, value: object) -> object:
        if isinstance(value, str):
            value = value.strip().rstrip("/") or None
            if value is not None and not re.fullmatch(r"https?://[^/?#\s]+(/[^?#\s]*)?", value):
                raise ValueError(f"NAVTILES_TILE_URL_BASE must be an http(s) URL without query, got {value!r}")
        return value

    @model_validator(mode="after")
    def _signed(self) -> Settings:
        secret = self.tile_url_secret
        # it is written into nginx's configuration too, inside a quoted string where $ starts a variable
        if secret is not None and not re.fullmatch(r"[A-Za-z0-9._~+/=-]{16,}", secret.get_secret_value()):
            raise ValueError("NAVTILES_TILE_URL_SECRET must be at least 16 letters, digits or ._~+/=- "
                             "(e.g. openssl rand -hex 32)")
        if self.tile_url_base is not None and secret is None:
            raise ValueError("NAVTILES_TILE_URL_BASE needs NAVTILES_TILE_URL_SECRET: the tiles it serves are "
                             "fetched with token URLs")
        return self

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        if isinstance(value, str):
            return [v.strip() for v in value.split(",") if v.strip()]
        return value

    @field_validator("tak_url")
    @classmethod
    def _check_tak_url(cls, value: str | None) -> str | None:
        if value is None or value.strip() == "":
            return None
        split = urlsplit(value.strip())
        try:
            port = split.port
        except ValueError:
            port = None
        if split.scheme not in ("udp", "tcp") or not split.hostname or port is None or port == 0:
            raise ValueError("NAVTILES_TAK_URL must be udp://host:port or tcp://host:port")
        return value.strip()

    @field_validator("tak_types")
    @classmethod
    def _check_tak_types(cls, value: dict[str, str]) -> dict[str, str]:
        for event_type, cot_type in value.items():
            if event_type not in ("acoustic_event", "radiation"):
                raise ValueError(f"NAVTILES_TAK_TYPES: {event_type!r} is not an event type (acoustic_event, radiation)")
            if not re.fullmatch(r"[A-Za-z0-9_]+(-[A-Za-z0-9_]+)*", cot_type):
                raise ValueError(f"NAVTILES_TAK_TYPES: {cot_type!r} is not a CoT type such as a-u-G")
        return value

    @field_validator("database_url")
    @classmethod
    def _database_url(cls, value: str | None) -> str | None:
        if value in (None, ""):
            return None
        if value.startswith("sqlite:///") and len(value) > len("sqlite:///"):
            return value
        if value.startswith(("postgresql://", "postgres://")):
            return value
        shown = value.split("@", 1)[-1] if "@" in value else value
        raise ValueError(f"NAVTILES_DATABASE_URL must be sqlite:///path or postgresql://user@host:port/db, "
                         f"got {shown!r}")

    @property
    def db_path(self) -> Path:
        """The sqlite file (on PostgreSQL: the file sqlite would use, which stays unused)."""
        if self.database_url is not None and self.database_url.startswith("sqlite:///"):
            return Path(self.database_url[len("sqlite:///"):])
        return self.data_dir / "navtiles.sqlite3"

    @property
    def maps_dir(self) -> Path:
        return self.data_dir / "maps"

    @property
    def tmp_dir(self) -> Path:
        return self.data_dir / "tmp"
