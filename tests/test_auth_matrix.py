"""Every route × every kind of caller, with the exact status each must get.

The callers: no key, a revoked key (an admin key, admitted by the tile fast path and the raw tile
protocol before it was revoked with ``navtiles keys revoke``), the ingest key of sensor A, the ingest
key of sensor B, an operator and an admin. The routes are read from the app itself, so a route
without an entry in :data:`CASES` fails :func:`test_every_route_has_a_row`; the tile routes are asked
twice (the second answer comes from the fast path once the first has loaded the map) through the ASGI
app, and again over sockets through ``navtiles serve``'s raw protocol. A refused request stores
nothing. The map is a real one, uploaded and built with its navigation stages once per module.
"""

from __future__ import annotations

import io
import json
import logging
import uuid
import wave
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server import cli
from server.app import create_app
from server.db import Database, utcnow
from server.protocol import TileHttpProtocol
from server.settings import Settings
from tests.conftest import BOOTSTRAP, make_key, wait_job, wait_nav
from tests.test_tile_protocol import _exchange, _request, _Server
from workers.io.writers import write_point_cloud

PRINCIPALS = ("none", "revoked", "ingest_a", "ingest_b", "operator", "admin")
SENSOR_A, SENSOR_B = "aaus-a", "aaus-b"
NAV_PARAMS = {"cells": {"voxel_m": 2.0, "clearance_m": 1.0, "max_aerial_cell_m": [12.0, 12.0, 12.0]},
              "pvs": {"uniform_rays": 256, "initial_rays": 1, "adaptive_rays": 1, "adaptive_rounds": 1,
                      "coherence_passes": 1, "sample_edge_m": 8.0}}

#: expected status per principal, in the order of PRINCIPALS
PUBLIC = (200,) * 6
SELF = (401, 401, 200, 200, 200, 200)
READ = (401, 401, 403, 403, 200, 200)


def _seen_from_the_origin(w) -> list[dict]:
    """The map's planes as a scan at the map's origin with the map's axes would see them."""
    planes = w.client.get(f"/api/maps/{w.map_id}/planes", headers=w.keys["admin"]).json()["planes"]
    return [{"normal": p["normal"], "offset": p["offset"], "inliers": p["inliers"]} for p in planes]


def admin_only(ok: int) -> tuple[int, ...]:
    return (401, 401, 403, 403, 403, ok)


def own_sensor(sensor: str, ok: int) -> tuple[int, ...]:
    """Admin and the sensor's own ingest key; the other sensor's key is refused (403) like an operator."""
    return (401, 401, ok if sensor == SENSOR_A else 403, ok if sensor == SENSOR_B else 403, 403, ok)


def app_routes(app) -> set[tuple[str, str]]:
    """(method, path) of every route the app answers, walking the routers it includes."""

    def walk(routes, prefix: str) -> Iterator[tuple[str, object]]:
        for r in routes:
            if hasattr(r, "original_router"):  # an included router (FastAPI keeps it whole)
                yield from walk(r.original_router.routes, prefix + (r.include_context.prefix or ""))
            elif hasattr(r, "routes") and not hasattr(r, "methods") and getattr(r, "path", "") != "":
                yield from walk(r.routes, prefix + r.path)
            else:
                yield prefix, r

    out = set()
    for prefix, r in walk(app.routes, ""):
        methods = getattr(r, "methods", None)
        path = prefix + getattr(r, "path", "")
        if methods is None:  # a mount: the viewer's static files at /
            out.add(("GET", path or "/"))
            continue
        out.update((m, path) for m in methods)
    return out


@dataclass
class World:
    client: TestClient
    settings: Settings
    raw: _Server
    map_id: str
    job_id: str
    clip_id: str
    cell: int
    neighbor: int
    centers: dict[int, list[float]]
    keys: dict[str, dict[str, str]]
    upload: Path
    wav: bytes
    tour_id: str


def _wav(seconds: float = 0.5, rate: int = 16000, seed: int = 3) -> bytes:
    rng = np.random.default_rng(seed)
    samples = (rng.normal(0, 0.1, int(seconds * rate)) * 32767).astype("<i2")
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(samples.tobytes())
    return buf.getvalue()


def _cloud(path: Path, n: int, seed: int = 1) -> Path:
    """A floor and two walls, noisy: three planes and a few dozen navigation cells."""
    rng = np.random.default_rng(seed)
    floor = np.c_[rng.uniform(0, 30, n), rng.uniform(0, 20, n), rng.normal(0, 0.02, n)]
    wall1 = np.c_[rng.uniform(0, 30, n // 2), rng.normal(10, 0.02, n // 2), rng.uniform(0, 8, n // 2)]
    wall2 = np.c_[rng.normal(15, 0.02, n // 2), rng.uniform(0, 10, n // 2), rng.uniform(0, 6, n // 2)]
    xyz = np.r_[floor, wall1, wall2]
    write_point_cloud(path, xyz, rng.integers(0, 255, (len(xyz), 3), dtype=np.uint8))
    return path


def tile_urls(w: World) -> dict[str, str]:
    m = w.map_id
    return {"cell": f"/tiles/{m}/cells/{w.cell}.glb", "delta": f"/tiles/{m}/cells/{w.cell}/to/{w.neighbor}.glb",
            "upgrade": f"/tiles/{m}/cells/{w.cell}/upgrade/{w.neighbor}.glb", "tileset": f"/tiles/{m}/tileset.json"}


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Iterator[World]:
    yield from build_world(tmp_path_factory)


def build_world(tmp_path_factory) -> Iterator[World]:
    """The module's map, sensors, clip and keys, the app and a raw-protocol server on them."""
    tmp = tmp_path_factory.mktemp("auth")
    web = tmp / "web"
    web.mkdir()
    (web / "index.html").write_text("<!doctype html><title>navtiles</title>")
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=NAV_PARAMS, nav_processes=1, web_dist=web,
                        tile_url_secret="auth-matrix-tile-secret-0123")
    admin = {"Authorization": f"Bearer {BOOTSTRAP}"}
    cloud = _cloud(tmp / "room.npy", 5000)
    with TestClient(create_app(settings)) as c:
        with open(cloud, "rb") as f:
            r = c.post("/api/maps", headers=admin, files={"file": (cloud.name, f)}, data={"name": "room"})
        assert r.status_code == 202, r.text
        ids = r.json()
        assert wait_job(c, ids["job_id"], admin, timeout=120)["state"] == "succeeded"
        m = wait_nav(c, ids["map_id"], admin, timeout=120)
        assert m["state"] == "ready" and m["job"]["state"] == "succeeded", m
        cells = c.get(f"/api/maps/{m['id']}/cells", headers=admin).json()["cells"]
        cell = next(x for x in cells if x["neighbors"])
        centers = {x["id"]: [(a + b) / 2 for a, b in zip(x["min"], x["max"], strict=True)] for x in cells}
        for sid in (SENSOR_A, SENSOR_B):
            r = c.post("/api/sensors", headers=admin, json=sensor_body(sid))
            assert r.status_code == 201, r.text
        wav = _wav()
        r = c.post(f"/api/sensors/{SENSOR_A}/audio", headers=admin, files={"file": ("a.wav", wav)})
        assert r.status_code == 202, r.text
        clip = r.json()
        assert wait_job(c, clip["job_id"], admin)["state"] == "succeeded"
        r = c.post("/api/tours", headers=admin, json=tour_body())
        assert r.status_code == 200, r.text
        tour_id = r.json()["id"]
        keys = {"none": {}, "admin": admin, "operator": make_key(settings, "operator"),
                "ingest_a": make_key(settings, "ingest", [SENSOR_A]),
                "ingest_b": make_key(settings, "ingest", [SENSOR_B])}
        db = Database(settings.db_path)
        with db.transaction() as conn:
            revoked, ident = cli_key(conn)
        keys["revoked"] = {"Authorization": f"Bearer {revoked}"}
        # uvicorn logs each request when its access logger has handlers (pytest's capture gives it
        # some), and the raw protocol then leaves every request to the app
        patch = pytest.MonkeyPatch()
        patch.setattr(logging.getLogger("uvicorn.access"), "hasHandlers", lambda: False)
        raw = _Server(create_app(settings.model_copy(update={"workers": 0, "audio_workers": 0})), TileHttpProtocol)
        try:
            w = World(c, settings, raw, m["id"], ids["job_id"], clip["clip_id"], cell["id"], cell["neighbors"][0],
                      centers, keys, cloud, wav, tour_id)
            # the revoked key, while it was an admin's: admitted by the fast path and the raw protocol
            for url in tile_urls(w).values():
                for _ in range(2):
                    assert c.get(url, headers=keys["revoked"]).status_code == 200
                assert raw_statuses(raw, "GET", url, keys["revoked"], times=2) == [200, 200]
                before = raw.app.http
                assert raw_statuses(raw, "GET", url, keys["revoked"]) == [200]
                assert raw.app.http == before + (url.endswith("tileset.json"))  # the protocol answered
            assert cli.main(["keys", "revoke", ident, "--data-dir", str(settings.data_dir)]) == 0
            yield w
        finally:
            raw.stop()
            patch.undo()


def cli_key(conn) -> tuple[str, str]:
    from server.auth import create_key

    key, ident = create_key(conn, "admin", label="to be revoked")
    return key, ident.key_id


def raw_statuses(server: _Server, method: str, url: str, headers: dict[str, str], times: int = 1) -> list[int]:
    """Statuses of ``times`` identical requests on one keep-alive connection through the raw protocol."""
    h = {**headers, "Accept-Encoding": "gzip"}
    got = _exchange(server, [(method, _request(method, url, h))] * times)
    return [int(r[9:12]) for r in got]


def sensor_body(sid: str) -> dict:
    return {"id": sid, "kind": "acoustic", "position": {"x": 1.0, "y": 2.0, "z": 0.5}}


def tour_body() -> dict:
    return {"start": {"x": 0.0, "y": 0.0, "heading": 0.0}, "sensor_ids": [SENSOR_A],
            "sensors": [{"id": "t1", "x": 200.0, "y": 50.0, "data_bytes": 10_000.0, "rate_bps": 10_000.0,
                         "comm_radius_m": 60.0}],
            "vehicle": {"kind": "fixed_wing", "speed_mps": 15.0, "turn_radius_m": 30.0}}


def report_body(sid: str, who: str) -> dict:
    now = datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return {"reports": [{"id": f"r-{who}-{uuid.uuid4().hex[:8]}", "sensor_id": sid, "time": now,
                         "type": "acoustic_event", "label": "siren", "confidence": 0.9}]}


def victim_map(w: World) -> str:
    """A map row of its own for one DELETE (a failed upload: no files)."""
    map_id = f"map_{uuid.uuid4().hex[:16]}"
    with Database(w.settings.db_path).transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points) VALUES (?, 'victim', 'failed', ?, 'npy', 0, 'm', 1.0, '[0, 0, 0]', "
            "'{\"min\": [0, 0, 0], \"max\": [1, 1, 1]}', 0)", (map_id, utcnow()))
    return map_id


def victim_job(w: World) -> str:
    """A failed map build of its own (on a victim map) for one retry."""
    map_id, job_id = victim_map(w), f"job_{uuid.uuid4().hex[:16]}"
    error = json.dumps({"code": "internal_error", "message": "failed before the retry", "details": None})
    with Database(w.settings.db_path).transaction() as conn:
        conn.execute("INSERT INTO jobs (id, map_id, kind, state, stage, progress, error, attempts, created_at, "
                     "finished_at) VALUES (?, ?, 'build_map', 'failed', 'read', 0.1, ?, 3, ?, ?)",
                     (job_id, map_id, error, utcnow(), utcnow()))
    return job_id


def job_row(w: World, target: str) -> dict:
    """The job a retry URL names, as stored (a refused retry leaves it as it was)."""
    job_id = target.split("/")[3]
    with Database(w.settings.db_path).connect() as conn:
        return dict(conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone())


Request = Callable[[World, str], tuple[str, dict]]
"""(url, keyword arguments of TestClient.request) of a case for one principal."""


@dataclass
class Case:
    method: str
    route: str
    request: Request
    expect: tuple[int, ...]
    name: str = ""
    tile: str | None = None  # a tile route: also asked twice, and through the raw protocol
    stream: bool = False
    writes: bool = field(default=False)
    #: what a refused request must leave as it was, beyond :func:`stored` (from the world and the URL)
    untouched: Callable[[World, str], object] | None = None

    @property
    def id(self) -> str:
        return f"{self.method} {self.route}{' ' + self.name if self.name else ''}"


def url(template: str) -> Request:
    return lambda w, who: (template.format(m=w.map_id, j=w.job_id, c=w.clip_id, cell=w.cell, n=w.neighbor,
                                           a=SENSOR_A, b=SENSOR_B, t=w.tour_id), {})


def tile(kind: str) -> Request:
    return lambda w, who: (tile_urls(w)[kind], {})


def _path(w: World) -> list[list[float]]:
    return [w.centers[w.cell], w.centers[w.neighbor]]


CASES = [
    Case("GET", "/openapi.json", url("/openapi.json"), PUBLIC),
    Case("HEAD", "/openapi.json", url("/openapi.json"), PUBLIC),
    Case("GET", "/docs", url("/docs"), PUBLIC),
    Case("HEAD", "/docs", url("/docs"), PUBLIC),
    Case("GET", "/docs/oauth2-redirect", url("/docs/oauth2-redirect"), PUBLIC),
    Case("HEAD", "/docs/oauth2-redirect", url("/docs/oauth2-redirect"), PUBLIC),
    Case("GET", "/redoc", url("/redoc"), PUBLIC),
    Case("HEAD", "/redoc", url("/redoc"), PUBLIC),
    Case("GET", "/", url("/"), PUBLIC, name="(the viewer)"),
    Case("GET", "/api/health", url("/api/health"), PUBLIC),
    Case("GET", "/api/me", url("/api/me"), SELF),
    Case("POST", "/api/maps", lambda w, who: ("/api/maps", {
        "files": {"file": ("tiny.npy", w.upload.read_bytes())}, "data": {"name": f"upload by {who}"}}),
         admin_only(202), writes=True),
    Case("GET", "/api/maps", url("/api/maps"), READ),
    Case("GET", "/api/maps/{map_id}", url("/api/maps/{m}"), READ),
    Case("DELETE", "/api/maps/{map_id}", lambda w, who: (f"/api/maps/{victim_map(w)}", {}), admin_only(204),
         writes=True),
    Case("GET", "/api/maps/{map_id}/planes", url("/api/maps/{m}/planes"), READ),
    Case("GET", "/api/maps/{map_id}/mesh.glb", url("/api/maps/{m}/mesh.glb?lod=coarse"), READ),
    Case("GET", "/api/maps/{map_id}/mesh.obj", url("/api/maps/{m}/mesh.obj?lod=coarse"), READ),
    Case("GET", "/api/maps/{map_id}/tileset.zip", url("/api/maps/{m}/tileset.zip"), READ),
    Case("GET", "/api/maps/{map_id}/cells", url("/api/maps/{m}/cells"), READ),
    Case("GET", "/api/maps/{map_id}/cells/locate", lambda w, who: (f"/api/maps/{w.map_id}/cells/locate", {
        "params": dict(zip("xyz", w.centers[w.cell], strict=True))}), READ),
    Case("GET", "/api/maps/{map_id}/cells/{cell_id}/lod", url("/api/maps/{m}/cells/{cell}/lod"), READ),
    Case("GET", "/api/maps/{map_id}/cells/{cell_id}/pvs", url("/api/maps/{m}/cells/{cell}/pvs"), READ),
    Case("POST", "/api/maps/{map_id}/stream-plan", lambda w, who: (f"/api/maps/{w.map_id}/stream-plan", {
        "json": {"path": _path(w), "speed_mps": 10.0}}), READ),
    Case("POST", "/api/maps/{map_id}/localize", lambda w, who: (f"/api/maps/{w.map_id}/localize", {
        "json": {"planes": _seen_from_the_origin(w)}}), READ),
    Case("POST", "/api/maps/{map_id}/localize/replay", lambda w, who: (f"/api/maps/{w.map_id}/localize/replay", {
        "json": {"path": [[1.0, 1.0, 1.5], [3.0, 1.0, 1.5]], "speed_mps": 2.0, "scan_hz": 1.0, "icp": False}}), READ),
    Case("POST", "/api/maps/{map_id}/routes", lambda w, who: (f"/api/maps/{w.map_id}/routes", {
        "json": {"start": {"cell": w.cell}, "goal": {"cell": w.neighbor}}}), READ),
    Case("GET", "/api/maps/{map_id}/visibility", lambda w, who: (f"/api/maps/{w.map_id}/visibility", {
        "params": dict(zip("xyz", w.centers[w.cell], strict=True))}), READ),
    Case("POST", "/api/maps/{map_id}/tile-token", lambda w, who: (f"/api/maps/{w.map_id}/tile-token", {
        "json": {"ttl_s": 60}}), READ),
    # the upload is refused after the key (its format is none navtiles reads): no update is queued
    Case("POST", "/api/maps/{map_id}/updates", lambda w, who: (f"/api/maps/{w.map_id}/updates", {
        "files": {"file": ("scan.txt", b"not a point cloud")}}), admin_only(400), writes=True),
    # the map has had no update: 404 no_updates past the key
    Case("GET", "/api/maps/{map_id}/changes", url("/api/maps/{m}/changes"), (401, 401, 403, 403, 404, 404)),
    Case("GET", "/api/maps/{map_id}/changes.geojson", url("/api/maps/{m}/changes.geojson"),
         (401, 401, 403, 403, 404, 404)),
    Case("POST", "/api/maps/{map_id}/cells/{cell_id}/missing", lambda w, who: (
        f"/api/maps/{w.map_id}/cells/{w.cell}/missing", {"json": {"features": [], "lods": []}}), READ),
    Case("GET", "/api/jobs/{job_id}", url("/api/jobs/{j}"), READ),
    Case("POST", "/api/jobs/{job_id}/retry", lambda w, who: (f"/api/jobs/{victim_job(w)}/retry", {}),
         admin_only(202), writes=True, untouched=job_row),
    *[Case(method, route, tile(kind), READ, tile=kind) for kind, route in (
        ("cell", "/tiles/{map_id}/cells/{cell_id}.glb"),
        ("delta", "/tiles/{map_id}/cells/{from_id}/to/{to_id}.glb"),
        ("upgrade", "/tiles/{map_id}/cells/{from_id}/upgrade/{to_id}.glb")) for method in ("GET", "HEAD")],
    Case("GET", "/tiles/{map_id}/{rel:path}", tile("tileset"), READ, tile="tileset"),
    Case("POST", "/api/sensors", lambda w, who: ("/api/sensors", {"json": sensor_body(SENSOR_A)}),
         own_sensor(SENSOR_A, 200), name="(sensor A again)", writes=True),
    Case("POST", "/api/sensors", lambda w, who: ("/api/sensors", {"json": sensor_body(SENSOR_B)}),
         own_sensor(SENSOR_B, 200), name="(sensor B again)", writes=True),
    Case("POST", "/api/sensors", lambda w, who: ("/api/sensors", {"json": sensor_body(f"new-{who}")}),
         admin_only(201), name="(a new sensor)", writes=True),
    Case("GET", "/api/sensors", url("/api/sensors"), READ),
    Case("GET", "/api/sensors/{sensor_id}", url("/api/sensors/{a}"), READ),
    *[Case("POST", "/api/reports", lambda w, who, s=s: ("/api/reports", {"json": report_body(s, who)}),
           own_sensor(s, 200), name=f"(for {s})", writes=True) for s in (SENSOR_A, SENSOR_B)],
    Case("GET", "/api/events", url("/api/events"), READ),
    Case("GET", "/api/events.geojson", url("/api/events.geojson"), READ),
    Case("GET", "/api/events/stream", url("/api/events/stream"), READ, stream=True),
    Case("GET", "/api/events.cot", url("/api/events.cot"), READ),
    Case("GET", "/api/events/cot/stream", url("/api/events/cot/stream"), READ, stream=True),
    *[Case("POST", "/api/sensors/{sensor_id}/audio", lambda w, who, s=s: (
        f"/api/sensors/{s}/audio", {"files": {"file": ("clip.wav", w.wav)}}), own_sensor(s, 202), name=f"(of {s})",
        writes=True) for s in (SENSOR_A, SENSOR_B)],
    Case("GET", "/api/clips/{clip_id}", url("/api/clips/{c}"), READ),
    Case("GET", "/api/clips/{clip_id}/audio", url("/api/clips/{c}/audio"), READ),
    Case("POST", "/api/tours", lambda w, who: ("/api/tours", {"json": tour_body()}), READ[:4] + (200, 200),
         writes=True),
    Case("GET", "/api/tours", url("/api/tours"), READ),
    Case("GET", "/api/tours/{tour_id}", url("/api/tours/{t}"), READ),
    Case("POST", "/api/tours/{tour_id}/simulate", lambda w, who: (f"/api/tours/{w.tour_id}/simulate", {"json": {}}),
         READ),
]


def stored(settings: Settings) -> dict[str, int]:
    """What a request could store (background jobs aside: navigation jobs, events of analysed clips)."""
    with Database(settings.db_path).connect() as conn:
        return {
            "maps": conn.execute("SELECT count(*) FROM maps").fetchone()[0],
            "sensors": conn.execute("SELECT count(*) FROM sensors").fetchone()[0],
            "reports": conn.execute("SELECT count(*) FROM events WHERE source = 'report'").fetchone()[0],
            "clips": conn.execute("SELECT count(*) FROM clips").fetchone()[0],
            "jobs": conn.execute("SELECT count(*) FROM jobs WHERE kind != 'build_nav'").fetchone()[0],
            "tours": conn.execute("SELECT count(*) FROM tours").fetchone()[0],
        }


def test_every_route_has_a_row(world):
    routes = app_routes(world.client.app)
    covered = {(c.method, c.route) for c in CASES}
    assert routes - covered == set(), "routes without a row in CASES"
    assert covered - routes == set(), "rows of CASES for routes the app does not have"
    assert len(routes) >= 41 and all(len(c.expect) == len(PRINCIPALS) for c in CASES)


def _error_code(r) -> str | None:
    try:
        return r.json()["error"]["code"]
    except (ValueError, KeyError, TypeError):
        return None


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_status_of_every_principal(world, case: Case):
    w = world
    got, codes = [], []
    for who in PRINCIPALS:
        target, kwargs = case.request(w, who)
        headers = w.keys[who]
        before = stored(w.settings) if case.writes else None
        kept = case.untouched(w, target) if case.untouched else None
        if case.stream:
            with w.client.stream(case.method, target, headers=headers) as r:
                status = r.status_code
                code = None if status < 400 else json.loads(r.read())["error"]["code"]
        else:
            r = w.client.request(case.method, target, headers=headers, **kwargs)
            status, code = r.status_code, (_error_code(r) if case.method != "HEAD" else None)
            if case.tile is not None:  # again: now the fast path answers the admitted ones
                again = w.client.request(case.method, target, headers=headers)
                assert again.status_code == status and again.content == r.content, (who, target)
        got.append(status)
        codes.append(code)
        if case.writes and status >= 400:
            assert stored(w.settings) == before, (who, "a refused request stored something")
            if case.untouched:
                assert case.untouched(w, target) == kept, (who, "a refused request changed something")
        elif case.untouched:  # the admitted one did change it
            assert case.untouched(w, target) != kept, (who, target)
    assert tuple(got) == case.expect, dict(zip(PRINCIPALS, got, strict=True))
    if case.method != "HEAD":
        for who, status, code in zip(PRINCIPALS, got, codes, strict=True):
            if status == 401:
                assert code == ("missing_key" if who == "none" else "invalid_key"), (who, code)
            elif status == 403:
                assert code in ("forbidden", "foreign_sensor"), (who, code)
                assert code == "foreign_sensor" or who in ("ingest_a", "ingest_b", "operator")


@pytest.mark.parametrize("case", [c for c in CASES if c.tile], ids=lambda c: c.id)
def test_tile_routes_over_the_raw_protocol(world, case: Case):
    """``navtiles serve``'s protocol applies the same rules: twice on one connection, the second answered
    by the protocol itself for an admitted key (the revoked one was admitted before its revocation)."""
    w = world
    got = []
    for who in PRINCIPALS:
        target, _ = case.request(w, who)
        statuses = raw_statuses(w.raw, case.method, target, w.keys[who], times=2)
        before = w.raw.app.http
        statuses += raw_statuses(w.raw, case.method, target, w.keys[who])
        assert statuses[0] == statuses[1] == statuses[2], (who, statuses)
        # the protocol itself answers a cell, delta or upgrade of an admitted key; the app all else
        answered_by_protocol = case.tile != "tileset" and who in ("operator", "admin")
        assert w.raw.app.http == before + (0 if answered_by_protocol else 1), (who, target)
        got.append(statuses[0])
    assert tuple(got) == case.expect, dict(zip(PRINCIPALS, got, strict=True))


def test_keys_are_stored_hashed_and_revocation_is_listed(world, capsys):
    w = world
    with Database(w.settings.db_path).connect() as conn:
        rows = conn.execute("SELECT id, key_hash, revoked_at FROM api_keys").fetchall()
    secrets = [h["Authorization"].removeprefix("Bearer ") for k, h in w.keys.items() if k not in ("none", "admin")]
    dump = b"".join(p.read_bytes() for p in Path(w.settings.db_path).parent.glob("navtiles.sqlite3*"))
    for s in secrets:
        assert s.encode() not in dump  # no key in the database file, only its hash
    assert len(rows) == 4 and sum(r["revoked_at"] is not None for r in rows) == 1
    capsys.readouterr()
    assert cli.main(["keys", "list", "--json", "--data-dir", str(w.settings.data_dir)]) == 0
    listed = json.loads(capsys.readouterr().out)["keys"]
    assert {k["id"] for k in listed} == {r["id"] for r in rows}
    assert all("key" not in k and "key_hash" not in k for k in listed)
    revoked = next(k for k in listed if k["revoked_at"])
    assert revoked["role"] == "admin" and revoked["label"] == "to be revoked"
    # revoking again says so; revoking by the key itself finds the same row; an unknown id is an error
    assert cli.main(["keys", "revoke", revoked["id"], "--json", "--data-dir", str(w.settings.data_dir)]) == 0
    assert json.loads(capsys.readouterr().out) == {"id": revoked["id"], "revoked": True, "was_active": False}
    key = w.keys["revoked"]["Authorization"].removeprefix("Bearer ")
    assert cli.main(["keys", "revoke", key, "--json", "--data-dir", str(w.settings.data_dir)]) == 0
    assert json.loads(capsys.readouterr().out)["id"] == revoked["id"]
    assert cli.main(["keys", "revoke", "key_nope", "--data-dir", str(w.settings.data_dir)]) == 2
    assert "key_not_found" in capsys.readouterr().err


#: the status of a body that is not JSON, per principal: the key is checked first (401, a role's
#: 403), then the body (422) — before a check that needs the body (an ingest key's own sensors)
NOT_JSON = {
    "/api/maps/{map_id}/stream-plan": (401, 401, 403, 403, 422, 422),
    "/api/maps/{map_id}/cells/{cell_id}/missing": (401, 401, 403, 403, 422, 422),
    "/api/maps/{map_id}/tile-token": (401, 401, 403, 403, 422, 422),
    "/api/sensors": (401, 401, 422, 422, 403, 422),
    "/api/reports": (401, 401, 422, 422, 403, 422),
    "/api/tours": (401, 401, 403, 403, 422, 422),
    "/api/tours/{tour_id}/simulate": (401, 401, 403, 403, 422, 422),
    "/api/maps/{map_id}/localize": (401, 401, 403, 403, 422, 422),
    "/api/maps/{map_id}/localize/replay": (401, 401, 403, 403, 422, 422),
    "/api/maps/{map_id}/routes": (401, 401, 403, 403, 422, 422),
}


@pytest.mark.parametrize("route", sorted(NOT_JSON))
def test_a_body_that_is_not_json_is_refused_for_the_key_first(world, route):
    w = world
    assert set(NOT_JSON) == {c.route for c in CASES if c.method == "POST" and "json" in c.request(w, "none")[1]}
    case = next(c for c in CASES if c.route == route)
    got = []
    for who in PRINCIPALS:
        target, _ = case.request(w, who)
        r = w.client.post(target, headers={**w.keys[who], "Content-Type": "application/json"}, content=b'{"not json')
        got.append(r.status_code)
        assert r.json()["error"]["code"] == {401: "missing_key" if who == "none" else "invalid_key",
                                             403: "forbidden", 422: "validation_error"}[r.status_code]
    assert tuple(got) == NOT_JSON[route], dict(zip(PRINCIPALS, got, strict=True))
