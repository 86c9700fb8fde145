"""The job a map upload answers with covers the navigation job its map build queues: a client that
polls it until it ends finds the map's cells, PVS, LOD and cell tiles built (CONTRACT.md's flow)."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from schemas.errors import ErrorInfo
from server.app import create_app
from server.db import Database, utcnow
from server.settings import Settings
from server.views import MAP_SHARE
from tests.conftest import BOOTSTRAP

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}


def _client(tmp_path, nav: bool) -> tuple[TestClient, Database]:
    settings = Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=0, nav=nav)
    db = Database(settings.db_path)
    db.migrate()
    with db.transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points, cells, params) VALUES ('map_1', 'm', 'processing', ?, 'npy', 0, 'm', 1.0, '[0, 0, 0]', "
            "'{\"min\": [0, 0, 0], \"max\": [1, 1, 1]}', 0, NULL, '{}')", (utcnow(),))
    return TestClient(create_app(settings)), db


def _job(db: Database, job_id: str, kind: str, state: str, stage: str, progress: float, created: str,
         error: ErrorInfo | None = None) -> None:
    with db.transaction() as conn:
        conn.execute("INSERT INTO jobs (id, map_id, kind, state, stage, progress, error, created_at, finished_at) "
                     "VALUES (?, 'map_1', ?, ?, ?, ?, ?, ?, ?)",
                     (job_id, kind, state, stage, progress, error.model_dump_json() if error else None, created,
                      created if state in ("succeeded", "failed") else None))


def _set(db: Database, job_id: str, **values) -> None:
    with db.transaction() as conn:
        for k, v in values.items():
            conn.execute(f"UPDATE jobs SET {k} = ? WHERE id = ?", (v, job_id))


def test_the_upload_job_runs_until_the_navigation_job_ends(tmp_path):
    c, db = _client(tmp_path, nav=True)
    _job(db, "job_map", "build_map", "running", "planes", 0.5, "2026-01-01T00:00:00Z")
    job = c.get("/api/jobs/job_map", headers=ADMIN).json()
    assert (job["state"], job["stage"], job["progress"], job["nav_job_id"]) == ("running", "planes", MAP_SHARE * 0.5, None)
    # the map stages done: the navigation job queued in the same transaction
    _set(db, "job_map", state="succeeded", stage="tiles", progress=1.0, finished_at="2026-01-01T00:01:00Z")
    _job(db, "job_nav", "build_nav", "queued", "queued", 0.0, "2026-01-01T00:01:00Z")
    job = c.get("/api/jobs/job_map", headers=ADMIN).json()
    assert (job["state"], job["stage"], job["progress"], job["nav_job_id"]) == ("running", "queued", MAP_SHARE, "job_nav")
    assert job["kind"] == "build_map" and job["finished_at"] is None
    _set(db, "job_nav", state="running", stage="pvs", progress=0.5)
    job = c.get("/api/jobs/job_map", headers=ADMIN).json()
    assert (job["state"], job["stage"]) == ("running", "pvs")
    assert job["progress"] == pytest.approx(MAP_SHARE + (1 - MAP_SHARE) * 0.5)
    _set(db, "job_nav", state="succeeded", stage="content", progress=1.0, finished_at="2026-01-01T00:05:00Z")
    job = c.get("/api/jobs/job_map", headers=ADMIN).json()
    assert (job["state"], job["stage"], job["progress"], job["finished_at"]) == \
        ("succeeded", "content", 1.0, "2026-01-01T00:05:00Z")
    assert job["error"] is None
    # the navigation job itself answers as it is
    nav = c.get("/api/jobs/job_nav", headers=ADMIN).json()
    assert (nav["kind"], nav["state"], nav["nav_job_id"]) == ("build_nav", "succeeded", None)


def test_a_failed_navigation_job_fails_the_upload_job_with_its_error(tmp_path):
    c, db = _client(tmp_path, nav=True)
    _job(db, "job_map", "build_map", "succeeded", "tiles", 1.0, "2026-01-01T00:00:00Z")
    error = ErrorInfo(code="no_free_space", message="the map has no navigable space", details={"voxels": 0})
    _job(db, "job_nav", "build_nav", "failed", "cells", 0.1, "2026-01-01T00:01:00Z", error)
    job = c.get("/api/jobs/job_map", headers=ADMIN).json()
    assert (job["state"], job["stage"], job["nav_job_id"]) == ("failed", "cells", "job_nav")
    assert job["error"] == json.loads(error.model_dump_json())
    assert job["progress"] == pytest.approx(MAP_SHARE + (1 - MAP_SHARE) * 0.1)


def test_a_failed_map_job_and_a_server_without_navigation_answer_the_map_job_as_it_is(tmp_path):
    c, db = _client(tmp_path, nav=True)
    error = ErrorInfo(code="no_points", message="the file has no points", details=None)
    _job(db, "job_map", "build_map", "failed", "load", 0.05, "2026-01-01T00:00:00Z", error)
    job = c.get("/api/jobs/job_map", headers=ADMIN).json()
    assert (job["state"], job["progress"], job["error"]["code"], job["nav_job_id"]) == ("failed", 0.05, "no_points", None)
    # built where navigation was off: nothing follows, the map job is the whole build
    _set(db, "job_map", state="succeeded", stage="tiles", progress=1.0, error=None)
    job = c.get("/api/jobs/job_map", headers=ADMIN).json()
    assert (job["state"], job["progress"], job["nav_job_id"]) == ("succeeded", 1.0, None)
    c2, db2 = _client(tmp_path / "off", nav=False)
    _job(db2, "job_map", "build_map", "running", "planes", 0.5, "2026-01-01T00:00:00Z")
    assert c2.get("/api/jobs/job_map", headers=ADMIN).json()["progress"] == 0.5
    _set(db2, "job_map", state="succeeded", stage="tiles", progress=1.0)
    _job(db2, "job_nav", "build_nav", "running", "pvs", 0.5, "2026-01-01T00:01:00Z")
    assert c2.get("/api/jobs/job_map", headers=ADMIN).json()["state"] == "succeeded"
