"""Database rows to wire models."""

from __future__ import annotations

import functools
import json
import sqlite3
from typing import Any

from schemas.errors import ErrorInfo
from schemas.jobs import JobPublic
from schemas.maps import FaceCounts, MapPublic, MapReport, MapVersion
from server.mapstore import georef_of, row_version
from server.tileurls import TileUrls
from tiles.layout import TILESET_FILE
from workers.geo import tileset_transform


def job_public(row: sqlite3.Row) -> JobPublic:
    return JobPublic(
        id=row["id"], map_id=row["map_id"], clip_id=row["clip_id"], kind=row["kind"], state=row["state"], stage=row["stage"],
        progress=row["progress"], error=ErrorInfo.model_validate_json(row["error"]) if row["error"] else None,
        attempts=row["attempts"], created_at=row["created_at"], started_at=row["started_at"],
        finished_at=row["finished_at"],
    )


#: the share of an upload's progress taken by its map stages when the navigation stages follow
MAP_SHARE = 0.2


def upload_job_public(conn: sqlite3.Connection, row: sqlite3.Row, nav: bool) -> JobPublic:
    """A job as the client that started it follows it. A ``build_map`` job on a server that builds
    navigation cells (``nav``) covers the ``build_nav`` job it queues too: while that one is queued or
    running the map job is ``running`` at its stage, its progress is ``MAP_SHARE`` for the map stages
    plus the rest for the navigation stages, and it ends as that one ends (with its error if it
    fails). The map itself is ``ready``, and viewable, as soon as its own stages are done."""
    job = job_public(row)
    if row["kind"] != "build_map" or not nav or row["state"] == "failed":
        return job
    if row["state"] != "succeeded":
        return job.model_copy(update={"progress": round(MAP_SHARE * job.progress, 6)})
    follow = conn.execute("SELECT * FROM jobs WHERE map_id = ? AND kind = 'build_nav' AND created_at >= ? "
                          "ORDER BY created_at, id LIMIT 1", (row["map_id"], row["created_at"])).fetchone()
    if follow is None:  # built where navigation was off: the map job is the whole build
        return job
    nav_job = job_public(follow)
    done = nav_job.state in ("succeeded", "failed")
    return job.model_copy(update={
        "state": nav_job.state if done else "running", "stage": nav_job.stage,
        "progress": 1.0 if nav_job.state == "succeeded" else round(MAP_SHARE + (1 - MAP_SHARE) * nav_job.progress, 6),
        "error": nav_job.error, "finished_at": nav_job.finished_at if done else None, "nav_job_id": nav_job.id})


def latest_job(conn: sqlite3.Connection, map_id: str) -> JobPublic | None:
    row = conn.execute(
        "SELECT * FROM jobs WHERE map_id = ? ORDER BY created_at DESC, id DESC LIMIT 1", (map_id,)
    ).fetchone()
    return job_public(row) if row else None


def map_public(conn: sqlite3.Connection, row: sqlite3.Row, urls: TileUrls | None = None) -> MapPublic:
    """A map as the API answers it; its ``tileset_url`` signed (server/tileurls.py) when ``urls`` signs."""
    ready = row["state"] == "ready"
    tileset_url = None
    if ready:
        tileset_url = (f"/tiles/{row['id']}/{TILESET_FILE}" if urls is None
                       else urls.url(row["id"], TILESET_FILE, urls.map_token(row["id"])))
    return MapPublic(
        id=row["id"], name=row["name"], state=row["state"], created_at=row["created_at"],
        source_format=row["source_format"], source_bytes=row["source_bytes"], units=row["units"],
        unit_scale=row["unit_scale"], origin=json.loads(row["origin"]), bounds=json.loads(row["bounds"]),
        points=row["points"], dropped_points=row["dropped_points"], planes=row["planes"], cells=row["cells"],
        faces=FaceCounts.model_validate(json.loads(row["faces"])),
        tileset_url=tileset_url,
        tileset_bytes=row["tileset_bytes"] if ready else None,
        report=MapReport.model_validate_json(row["report"]) if ready and row["report"] else None,
        job=latest_job(conn, row["id"]),
        version=row_version(row),
        versions=map_versions(conn, row),
        **placement(row),
    )


def map_versions(conn: sqlite3.Connection, row: sqlite3.Row) -> list[MapVersion]:
    """Every version of the map, oldest first: 1 (its build), then each update's row of map_versions."""
    first = conn.execute("SELECT id FROM jobs WHERE map_id = ? AND kind = 'build_map' ORDER BY created_at, id LIMIT 1",
                         (row["id"],)).fetchone()
    out = [MapVersion(version=1, created_at=row["created_at"], job_id=first[0] if first else None)]
    for v in conn.execute("SELECT version, created_at, job_id, report FROM map_versions WHERE map_id = ? "
                          "ORDER BY version", (row["id"],)):
        report = json.loads(v["report"]) if v["report"] else {}
        totals = report.get("totals")
        out.append(MapVersion(version=v["version"], created_at=v["created_at"], job_id=v["job_id"],
                              base=report.get("from"),
                              totals={k: int(n) for k, n in totals.items()} if isinstance(totals, dict) else None,
                              cells_changed=len(report["cells_changed"]) if "cells_changed" in report else None))
    return out


def placement(row: sqlite3.Row) -> dict[str, Any]:
    """A georeferenced map's ``crs``, ``crs_name``, ``origin_wgs84``, ``ecef_transform`` (the tileset
    root's) and ``ecef_residual_m``, with ``vertical_unit_scale`` when z has a unit of its own; {} for
    any other map."""
    return dict(_placement(row["georef"], row["bounds"])) if georef_of(row) is not None else {}


@functools.lru_cache(maxsize=256)
def _placement(georef_raw: str, bounds_raw: str) -> tuple[tuple[str, Any], ...]:
    georef = georef_of({"georef": georef_raw})
    assert georef is not None
    bounds = json.loads(bounds_raw)
    matrix, residual = georef.ecef_transform(bounds["min"], bounds["max"])
    out: dict[str, Any] = {"crs": georef.crs, "crs_name": georef.name, "origin_wgs84": list(georef.origin_wgs84()),
                           "ecef_transform": tileset_transform(matrix), "ecef_residual_m": round(residual, 6)}
    if georef.vertical_unit_scale != georef.unit_scale:
        out["vertical_unit_scale"] = georef.vertical_unit_scale
    return tuple(out.items())
