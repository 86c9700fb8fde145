"""The HTTP API of CONTRACT.md: health, auth, maps, jobs, tiles; uploads end to end on a fresh app."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import open_database
from server.settings import Settings
from tests.conftest import assert_error, leftovers, make_key, shared_path, wait_job
from workers.io.writers import write_point_cloud

SCHEMA_DIR_REL = "spec/3d-tiles-1.1-schema"


@pytest.fixture
def settings(tmp_path: Path, database_url: str | None) -> Settings:
    """The API on both databases: sqlite (the default) and PostgreSQL (NAVTILES_DATABASE_URL)."""
    return Settings(data_dir=tmp_path / "data", bootstrap_key="nt_test_bootstrap_key_0123456789", workers=1,
                    job_poll_s=0.05, max_points=2_000_000, max_upload_bytes=200 * 1024**2, database_url=database_url)


def small_cloud(path: Path, n: int = 20_000, seed: int = 1) -> Path:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([500_000, 4_000_000, 100], [500_060, 4_000_040, 112], size=(n, 3))
    write_point_cloud(path, xyz, rng.integers(0, 255, size=(n, 3), dtype=np.uint8))
    return path


def upload(client: TestClient, headers, path: Path, **data):
    with open(path, "rb") as f:
        return client.post("/api/maps", headers=headers, files={"file": (path.name, f)}, data=data)


def test_health_is_public(client):
    r = client.get("/api/health")
    assert r.status_code == 200 and r.json()["status"] == "ok" and r.json()["version"]


@pytest.mark.parametrize("path", ["/api/maps", "/api/maps/x", "/api/jobs/x", "/tiles/x/tileset.json", "/api/me"])
def test_missing_or_invalid_key_is_401(client, path):
    assert_error(client.get(path), 401, "missing_key")
    assert_error(client.get(path, headers={"Authorization": "Bearer nt_nope"}), 401, "invalid_key")
    assert_error(client.get(path, headers={"Authorization": "Basic abc"}), 401, "malformed_authorization")


def test_roles(client, settings, admin, tmp_path):
    operator = make_key(settings, "operator")
    ingest = make_key(settings, "ingest", ["s1"])
    assert client.get("/api/me", headers=admin).json() == {"key_id": "bootstrap", "role": "admin", "sensor_ids": []}
    me = client.get("/api/me", headers=ingest).json()
    assert me["role"] == "ingest" and me["sensor_ids"] == ["s1"]
    assert client.get("/api/maps", headers=operator).status_code == 200
    assert_error(client.get("/api/maps", headers=ingest), 403, "forbidden")
    cloud = small_cloud(tmp_path / "c.ply", n=200)
    assert_error(upload(client, operator, cloud), 403, "forbidden")
    assert leftovers(settings) == {"maps": [], "jobs": [], "files": []}


def test_unknown_map_and_job_are_404_with_error_body(client, admin):
    assert_error(client.get("/api/maps/map_nope", headers=admin), 404, "map_not_found")
    assert_error(client.delete("/api/maps/map_nope", headers=admin), 404, "map_not_found")
    assert_error(client.get("/api/jobs/job_nope", headers=admin), 404, "job_not_found")
    assert_error(client.get("/tiles/map_nope/tileset.json", headers=admin), 404, "map_not_found")


def test_upload_build_serve_delete(client, settings, admin, tmp_path):
    cloud = small_cloud(tmp_path / "block.las")
    r = upload(client, admin, cloud, name="block", units="m")
    assert r.status_code == 202, r.text
    ids = r.json()
    assert set(ids) == {"map_id", "job_id"}
    job = wait_job(client, ids["job_id"], admin)
    assert job["state"] == "succeeded" and job["progress"] == 1 and job["error"] is None, job
    assert job["map_id"] == ids["map_id"] and job["attempts"] == 1 and job["finished_at"]

    m = client.get(f"/api/maps/{ids['map_id']}", headers=admin).json()
    assert m["state"] == "ready" and m["name"] == "block" and m["points"] == 20_000
    assert m["source_format"] == "las" and m["units"] == "m" and m["unit_scale"] == 1.0
    assert m["tileset_url"] == f"/tiles/{ids['map_id']}/tileset.json"
    assert m["job"]["id"] == ids["job_id"]
    # local = input * unit_scale - origin: the input spans x 500000..500060, y 4e6..4e6+40, z 100..112
    origin, lo, hi = np.array(m["origin"]), np.array(m["bounds"]["min"]), np.array(m["bounds"]["max"])
    assert np.allclose(lo + origin, [500_000, 4_000_000, 100], atol=0.05)
    assert np.allclose(hi + origin, [500_060, 4_000_040, 112], atol=0.05)
    assert [x["id"] for x in client.get("/api/maps", headers=admin).json()["maps"]] == [ids["map_id"]]

    ts = client.get(m["tileset_url"], headers=admin)
    assert ts.status_code == 200 and ts.headers["content-type"].startswith("application/json")
    tileset = ts.json()
    assert tileset["asset"]["version"] == "1.1" and tileset["root"]["refine"] == "ADD"
    etag = ts.headers["etag"]
    assert client.get(m["tileset_url"], headers={**admin, "If-None-Match": etag}).status_code == 304
    assert client.get(m["tileset_url"], headers={**admin, "If-None-Match": '"other"'}).status_code == 200

    uri = _first_content(tileset["root"])
    glb_id = client.get(f"/tiles/{ids['map_id']}/{uri}", headers={**admin, "Accept-Encoding": "identity"})
    assert glb_id.status_code == 200 and glb_id.content[:4] == b"glTF"
    assert "content-encoding" not in glb_id.headers
    raw = client.get(f"/tiles/{ids['map_id']}/{uri}", headers={**admin, "Accept-Encoding": "gzip"})
    assert raw.headers.get("content-encoding") == "gzip" and raw.content == glb_id.content  # decoded by the client
    assert raw.headers["etag"] != glb_id.headers["etag"]
    assert_error(client.get(f"/tiles/{ids['map_id']}/content/%2E%2E/%2E%2E/cloud/meta.json", headers=admin), 404, "tile_not_found")
    assert_error(client.get(f"/tiles/{ids['map_id']}/content/none.glb", headers=admin), 404, "tile_not_found")

    operator = make_key(settings, "operator")
    assert_error(client.delete(f"/api/maps/{ids['map_id']}", headers=operator), 403, "forbidden")
    assert client.delete(f"/api/maps/{ids['map_id']}", headers=admin).status_code == 204
    assert_error(client.get(f"/api/maps/{ids['map_id']}", headers=admin), 404, "map_not_found")
    assert leftovers(settings) == {"maps": [], "jobs": [], "files": []}


def test_gzip_body_is_really_gzip(client, admin, tmp_path):
    ids = upload(client, admin, small_cloud(tmp_path / "c.npy", n=5000)).json()
    wait_job(client, ids["job_id"], admin)
    r = client.get(f"/tiles/{ids['map_id']}/tileset.json", headers={**admin, "Accept-Encoding": "gzip"})
    assert r.headers["content-encoding"] == "gzip"
    # Fetch the raw bytes again without httpx decoding them.
    with client.stream("GET", f"/tiles/{ids['map_id']}/tileset.json",
                       headers={**admin, "Accept-Encoding": "gzip"}) as s:
        body = b"".join(s.iter_raw())
    assert json.loads(gzip.decompress(body)) == r.json()


def _first_content(tile: dict) -> str:
    if "content" in tile:
        return tile["content"]["uri"]
    for child in tile.get("children", []):
        return _first_content(child)
    raise AssertionError("tileset without content")


def test_upload_without_file_or_with_bad_units(client, settings, admin, tmp_path):
    assert_error(client.post("/api/maps", headers=admin, data={"name": "x"}), 400, "missing_file")
    err = assert_error(upload(client, admin, small_cloud(tmp_path / "c.xyz", n=100), units="furlong"), 400, "unknown_units")
    assert set(err["details"]["allowed"]) == {"m", "ft", "us-ft"}
    assert leftovers(settings) == {"maps": [], "jobs": [], "files": []}


def test_upload_over_the_size_limit_is_413(tmp_path, admin):
    s = Settings(data_dir=tmp_path / "d", bootstrap_key="nt_test_bootstrap_key_0123456789", max_upload_bytes=10_000)
    cloud = small_cloud(tmp_path / "big.xyz", n=2000)
    with TestClient(create_app(s)) as c:
        assert_error(upload(c, admin, cloud), 413, "file_too_large")
        assert leftovers(s) == {"maps": [], "jobs": [], "files": []}


def test_bad_inputs_are_4xx_and_leave_nothing(tmp_path, admin):
    from tests.data_gen import BAD_INPUT_FORM, BAD_INPUTS, make_bad_file

    s = Settings(data_dir=tmp_path / "d", bootstrap_key="nt_test_bootstrap_key_0123456789", max_points=1000)
    with TestClient(create_app(s)) as c:
        for kind, (status, code) in BAD_INPUTS.items():
            path = make_bad_file(kind, tmp_path / kind)
            extra = BAD_INPUT_FORM.get(kind, {})
            r = upload(c, admin, path, **extra)
            assert r.status_code == status and r.json()["error"]["code"] == code, (kind, r.text)
            assert leftovers(s) == {"maps": [], "jobs": [], "files": []}, kind


def test_job_survives_restart(tmp_path, admin, database_url):
    """Queued with no worker running, then a restarted server (with a worker) picks the job up."""
    base = dict(data_dir=tmp_path / "d", bootstrap_key="nt_test_bootstrap_key_0123456789", job_poll_s=0.05,
                database_url=database_url)
    cloud = small_cloud(tmp_path / "c.ply", n=3000)
    with TestClient(create_app(Settings(workers=0, **base))) as c:
        ids = upload(c, admin, cloud).json()
        assert c.get(f"/api/jobs/{ids['job_id']}", headers=admin).json()["state"] == "queued"
    with TestClient(create_app(Settings(workers=1, **base))) as c:
        job = wait_job(c, ids["job_id"], admin)
        assert job["state"] == "succeeded"
        assert c.get(f"/api/maps/{ids['map_id']}", headers=admin).json()["state"] == "ready"


def test_running_job_of_a_dead_worker_is_claimed_again(tmp_path, admin, database_url):
    """A job left 'running' by a worker that died is taken over once its lease expires."""
    from server.jobs import JobQueue

    base = dict(data_dir=tmp_path / "d", bootstrap_key="nt_test_bootstrap_key_0123456789", job_poll_s=0.05,
                job_lease_s=0.5, database_url=database_url)
    with TestClient(create_app(Settings(workers=0, **base))) as c:
        ids = upload(c, admin, small_cloud(tmp_path / "c.ply", n=3000)).json()
    q = JobQueue(open_database(Settings(**base)), lease_s=0.5, max_attempts=3)
    claimed = q.claim("dead-worker")
    assert claimed is not None and claimed.id == ids["job_id"] and claimed.attempts == 1
    assert q.claim("other") is None  # the lease is still valid
    with TestClient(create_app(Settings(workers=1, **base))) as c:
        job = wait_job(c, ids["job_id"], admin)
    assert job["state"] == "succeeded" and job["attempts"] == 2


@pytest.mark.parametrize("database_url", [None], ids=["sqlite"])  # the database's part is tested above
def test_real_clouds_upload_and_build(client, admin):
    """The README of ../shared/data/realworld states each file's point count and bounds."""
    cases = {
        "ahn3_cropped_2.laz": (208_432, None, "m"),
        "autzen_trim.las": (110_000, (358.9, 171.5, 34.8), "ft"),
        "office1.pcd": (254_456, (4.149, 3.777, 3.531), "m"),
    }
    for name, (points, extent, units) in cases.items():
        path = shared_path(f"data/realworld/{name}")
        r = upload(client, admin, path)
        assert r.status_code == 202, (name, r.text)
        job = wait_job(client, r.json()["job_id"], admin, timeout=120)
        assert job["state"] == "succeeded", (name, job)
        m = client.get(f"/api/maps/{r.json()['map_id']}", headers=admin).json()
        assert m["points"] == points and m["units"] == units, (name, m)
        if extent:
            size = np.array(m["bounds"]["max"]) - np.array(m["bounds"]["min"])
            assert np.allclose(size, extent, atol=0.06), (name, size)
        assert client.get(m["tileset_url"], headers=admin).status_code == 200


def test_audio_workers_take_audio_jobs_past_an_older_map_build(tmp_path):
    """A pool with one general worker also has an audio-only one, which claims a clip's job even
    when a map build queued before it is waiting (or running)."""
    from server.db import Database
    from server.jobs import JobQueue, WorkerPool, enqueue

    settings = Settings(data_dir=tmp_path / "d", bootstrap_key="nt_test_bootstrap_key_0123456789", workers=0)
    with TestClient(create_app(settings)):
        pass
    db = Database(settings.db_path)
    with db.transaction() as conn:
        build = enqueue(conn, "build_nav", None)
        audio = enqueue(conn, "analyze_audio", None)
    q = JobQueue(db, lease_s=30, max_attempts=3)
    assert q.claim("audio", ("analyze_audio",)).id == audio
    assert q.claim("audio", ("analyze_audio",)) is None  # the build is not an audio job
    assert q.claim("any").id == build
    kinds = [r.kinds for r in WorkerPool(settings, db, 1).runners]
    assert kinds == [None, ("analyze_audio",)]
    assert WorkerPool(settings, db, 0).runners == []
    assert [r.kinds for r in WorkerPool(settings.model_copy(update={"audio_workers": 0}), db, 2).runners] == [None, None]
