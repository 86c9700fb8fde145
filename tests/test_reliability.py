"""The service under faults and hostile input: body limits enforced while the body streams in, job leases
kept by a heartbeat of their own, a stop that hands running jobs back, retrying a failed job, the gzip
copies of tileset files under concurrent writers, cache headers of keyed tiles, the one error body for
unknown routes, long filter lists and bounded event streams. See docs/reliability.md."""

from __future__ import annotations

import gzip
import json
import signal
import socket
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server import jobs as jobs_module
from server.app import create_app
from server.db import Database, database_for, utcnow
from server.events import EventFilter, query_events
from server.jobs import JobQueue, Runner, WorkerPool, enqueue
from server.routers.tiles import _gzipped
from server.settings import Settings
from tests.conftest import BOOTSTRAP, LiveServer, leftovers, make_key
from workers.executor import LocalExecutor

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}


# --------------------------------------------------------------------------------------- live server

@pytest.fixture
def live(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=0,
                        max_upload_bytes=200_000, max_audio_bytes=100_000, max_json_bytes=50_000)
    server = LiveServer(settings)
    yield server, settings
    server.stop()


def _chunked_post(port: int, path: str, head: bytes, chunk: bytes, total_chunks: int,
                  content_type: str) -> tuple[bytes, int]:
    """POST a chunked body (no Content-Length) of ``head`` then up to ``total_chunks`` chunks, stopping as
    soon as the server answers or closes; returns (the response, body bytes sent before it came)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    s.sendall(f"POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {BOOTSTRAP}\r\n"
              f"Content-Type: {content_type}\r\nTransfer-Encoding: chunked\r\n\r\n".encode())
    sent = 0
    s.setblocking(False)
    response = b""
    try:
        for piece in [head] + [chunk] * total_chunks:
            try:
                response += s.recv(65536)
            except BlockingIOError:
                pass
            if response:
                break
            s.setblocking(True)
            try:
                s.sendall(f"{len(piece):x}\r\n".encode() + piece + b"\r\n")
            except (BrokenPipeError, ConnectionResetError):
                break
            s.setblocking(False)
            sent += len(piece)
            time.sleep(0.002)
        s.setblocking(True)
        s.settimeout(10)
        while b"\r\n\r\n" not in response or len(response.split(b"\r\n\r\n", 1)[1]) < 20:
            try:
                more = s.recv(65536)
            except (ConnectionResetError, TimeoutError):
                break
            if not more:
                break
            response += more
    finally:
        s.close()
    return response, sent


def _status_and_body(response: bytes) -> tuple[int, dict]:
    head, _, body = response.partition(b"\r\n\r\n")
    return int(head.split(b" ", 2)[1]), json.loads(body)


def test_a_chunked_upload_over_the_limit_is_refused_while_it_streams_and_leaves_nothing(live):
    server, settings = live
    head = (b"--b\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.xyz\"\r\n"
            b"Content-Type: application/octet-stream\r\n\r\n")
    chunk = b"1.0 2.0 3.0\n" * 1000  # 12 kB
    response, sent = _chunked_post(server.port, "/api/maps", head, chunk, 400, "multipart/form-data; boundary=b")
    status, body = _status_and_body(response)
    assert status == 413 and body["error"]["code"] == "file_too_large"
    assert body["error"]["details"]["limit"] == settings.max_upload_bytes + 64 * 1024
    # refused once past the limit: far less than the 4.8 MB the client had to send
    assert sent < settings.max_upload_bytes + 64 * 1024 + 40 * len(chunk)
    assert leftovers(settings) == {"maps": [], "jobs": [], "files": []}


def test_a_chunked_json_body_over_the_limit_is_413_before_it_is_parsed(live):
    server, settings = live
    chunk = b" " * 4096
    response, sent = _chunked_post(server.port, "/api/reports", b'{"reports": [', chunk, 200, "application/json")
    status, body = _status_and_body(response)
    assert status == 413 and body["error"]["code"] == "body_too_large"
    assert sent < settings.max_json_bytes + 40 * len(chunk)


def test_declared_lengths_over_the_limits_are_413_at_once(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", bootstrap_key=BOOTSTRAP, workers=0,
                        max_audio_bytes=1000, max_json_bytes=2000)
    with TestClient(create_app(settings)) as c:
        sensor = {"id": "s1", "kind": "acoustic", "position": {"x": 0, "y": 0, "z": 0}}
        assert c.post("/api/sensors", json=sensor, headers=ADMIN).status_code == 201
        r = c.post("/api/reports", content=b"{" + b" " * 3000 + b"}", headers={**ADMIN, "Content-Type": "application/json"})
        assert r.status_code == 413 and r.json()["error"] == {
            "code": "body_too_large", "message": "the request body has 3002 bytes; the limit is 2000",
            "details": {"limit": 2000, "bytes": 3002}}
        wav = b"RIFF" + b"\0" * (1000 + 70 * 1024)
        r = c.post("/api/sensors/s1/audio", files={"file": ("a.wav", wav, "audio/wav")}, headers=ADMIN)
        assert r.status_code == 413 and r.json()["error"]["code"] == "file_too_large"
        # under the envelope's slack but over the clip limit: the route's own check, same code
        r = c.post("/api/sensors/s1/audio", files={"file": ("a.wav", b"RIFF" + b"\0" * 5000, "audio/wav")}, headers=ADMIN)
        assert r.status_code == 413 and r.json()["error"]["code"] == "file_too_large"
        assert not (settings.data_dir / "clips").exists() or not any((settings.data_dir / "clips").iterdir())
        # small bodies pass
        assert c.post("/api/reports", json={"reports": []}, headers=ADMIN).status_code in (200, 422)


# --------------------------------------------------------------------------------------- jobs

def _queue_job(db: Database, kind: str = "build_map") -> str:
    with db.transaction() as conn:
        return enqueue(conn, kind, None)


def _job(db: Database, job_id: str):
    with db.connect() as conn:
        return conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()


@pytest.fixture
def db(tmp_path, database_url):
    """The job queue's tests run on both databases (PostgreSQL claims with FOR UPDATE SKIP LOCKED)."""
    d = Database(tmp_path / "j.sqlite3") if database_url is None else database_for(database_url, tmp_path)
    d.migrate()
    return d


def test_a_stage_silent_for_longer_than_the_lease_keeps_it_and_runs_once(tmp_path, db, monkeypatch):
    settings = Settings(data_dir=tmp_path, job_lease_s=0.3, job_poll_s=0.02)
    runs = []

    def silent_stage(self, job):
        runs.append(self.owner)
        time.sleep(1.5)  # five leases without a progress report
        with self.db.transaction() as conn:
            assert self.queue.succeed(conn, job.id, self.owner)

    monkeypatch.setattr(Runner, "_build_map", silent_stage)
    job_id = _queue_job(db)
    _run_until_succeeded(WorkerPool(settings, db, 2), db, job_id)  # a second worker watches for an expired lease
    assert len(runs) == 1 and _job(db, job_id)["attempts"] == 1


def _run_until_succeeded(pool: WorkerPool, db, job_id: str, timeout: float = 10.0) -> None:
    """Start ``pool``, wait until the job has succeeded (fails the test after ``timeout`` s), stop it."""
    pool.start()
    try:
        t0 = time.monotonic()
        while _job(db, job_id)["state"] != "succeeded":
            assert time.monotonic() - t0 < timeout
            time.sleep(0.05)
    finally:
        pool.stop()


def test_a_stop_hands_the_running_job_back_and_the_next_start_finishes_it(tmp_path, db, monkeypatch):
    settings = Settings(data_dir=tmp_path, job_lease_s=30, job_poll_s=0.02)
    started = threading.Event()
    calls = []

    def stage(self, job):
        calls.append(job.attempts)
        progress = self._heartbeat(job, lambda s, f: f)
        if len(calls) == 1:
            started.set()
            while True:  # until the stop reaches the progress report
                progress("pvs", 0.5)
                time.sleep(0.01)
        with self.db.transaction() as conn:
            assert self.queue.succeed(conn, job.id, self.owner)

    monkeypatch.setattr(Runner, "_build_nav", stage)
    job_id = _queue_job(db, "build_nav")
    pool = WorkerPool(settings, db, 1)
    pool.start()
    assert started.wait(10)
    pool.stop()
    row = _job(db, job_id)
    assert (row["state"], row["attempts"], row["lease_owner"], row["error"]) == ("queued", 0, None, None)
    _run_until_succeeded(WorkerPool(settings, db, 1), db, job_id)
    assert calls == [1, 1]


def test_an_error_caused_by_the_stop_requeues_instead_of_failing(tmp_path, db, monkeypatch):
    """Ctrl-C reaches a stage's pool processes too (one process group): what breaks then is the stop's."""
    settings = Settings(data_dir=tmp_path, job_poll_s=0.02)
    started = threading.Event()

    def stage(self, job):
        started.set()
        self.stopping.wait(10)
        raise BrokenProcessPool("A process in the process pool was terminated abruptly")

    monkeypatch.setattr(Runner, "_build_nav", stage)
    job_id = _queue_job(db, "build_nav")
    pool = WorkerPool(settings, db, 1)
    pool.start()
    assert started.wait(10)
    pool.stop()
    row = _job(db, job_id)
    assert (row["state"], row["attempts"], row["error"]) == ("queued", 0, None)


def test_a_stop_that_times_out_still_hands_the_job_back(tmp_path, db, monkeypatch):
    settings = Settings(data_dir=tmp_path, job_poll_s=0.02)
    started = threading.Event()
    release = threading.Event()

    def stage(self, job):
        started.set()
        release.wait(10)  # reports nothing, so it never sees the stop

    monkeypatch.setattr(Runner, "_build_nav", stage)
    job_id = _queue_job(db, "build_nav")
    pool = WorkerPool(settings, db, 1)
    pool.start()
    assert started.wait(10)
    pool.stop(timeout=0.2)
    row = _job(db, job_id)
    release.set()
    assert (row["state"], row["attempts"], row["lease_owner"]) == ("queued", 0, None)


def test_an_error_that_is_not_the_stops_still_fails_the_job(tmp_path, db, monkeypatch):
    settings = Settings(data_dir=tmp_path, job_poll_s=0.02)

    def stage(self, job):
        raise BrokenProcessPool("A process in the process pool was terminated abruptly")

    monkeypatch.setattr(Runner, "_build_nav", stage)
    job_id = _queue_job(db, "build_nav")
    queue = JobQueue(db, lease_s=30, max_attempts=3)
    assert Runner(settings, db, queue, "w").run_once()
    row = _job(db, job_id)
    assert row["state"] == "failed" and json.loads(row["error"])["code"] == "internal_error"


def _pool_signals(_item: int) -> tuple[object, object]:
    return signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)


def test_stage_pool_processes_leave_ctrl_c_and_sigterm_to_their_parent():
    with LocalExecutor(processes=2) as ex:
        got = ex.map(_pool_signals, [0, 1, 2, 3])
    assert set(got) == {(signal.SIG_IGN, signal.SIG_IGN)}


def test_a_failed_job_is_retried_through_the_api(client, settings, admin, monkeypatch):
    db = Database(settings.db_path)
    now = utcnow()
    with db.transaction() as conn:
        conn.execute("INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, "
                     "origin, bounds, points) VALUES ('map_00000000000000aa', 'm', 'failed', ?, 'xyz', 1, 'm', 1, "
                     "'[0,0,0]', '{\"min\":[0,0,0],\"max\":[1,1,1]}', 1)", (now,))
        job_id = enqueue(conn, "build_map", "map_00000000000000aa")
    queue = JobQueue(db, lease_s=30, max_attempts=3)
    from schemas.errors import ErrorInfo
    queue.fail(job_id, "map_00000000000000aa", ErrorInfo(code="internal_error", message="boom"))
    operator = make_key(settings, "operator")
    assert client.post(f"/api/jobs/{job_id}/retry", headers=operator).status_code == 403
    assert client.post("/api/jobs/job_nope/retry", headers=admin).json()["error"]["code"] == "job_not_found"
    monkeypatch.setattr(jobs_module.Runner, "run_once", lambda self: False)  # keep it queued for the check
    r = client.post(f"/api/jobs/{job_id}/retry", headers=admin)
    assert r.status_code == 202, r.text
    job = r.json()
    assert (job["state"], job["attempts"], job["error"], job["progress"]) == ("queued", 0, None, 0)
    with db.connect() as conn:
        assert conn.execute("SELECT state FROM maps WHERE id = 'map_00000000000000aa'").fetchone()[0] == "processing"
    r = client.post(f"/api/jobs/{job_id}/retry", headers=admin)
    assert r.status_code == 409 and r.json()["error"]["code"] == "job_not_failed"


# --------------------------------------------------------------------------------------- tiles, routes

def test_concurrent_gzip_copies_are_never_cut_short(tmp_path):
    src = tmp_path / "tileset.json"
    data = json.dumps({"x": np.random.default_rng(3).random(200_000).tolist()}).encode()
    src.write_bytes(data)
    errors = []

    def worker():
        try:
            for _ in range(5):
                gz = _gzipped(src)
                assert gzip.decompress(gz.read_bytes()) == data
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    for _ in range(3):
        (tmp_path / "tileset.json.gz").unlink(missing_ok=True)
        threads = [threading.Thread(target=worker) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert errors == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tileset.json", "tileset.json.gz"]


def test_unknown_routes_answer_the_error_body(client):
    r = client.get("/api/no-such-route")
    assert r.status_code == 404 and r.json() == {"error": {
        "code": "route_not_found", "message": "there is no route '/api/no-such-route'; /docs and "
        "schemas/openapi.json list the API", "details": {"path": "/api/no-such-route"}}}


def test_an_empty_cursor_is_the_first_page_and_long_filter_lists_are_answered(client, admin):
    assert client.get("/api/events?cursor=", headers=admin).json() == {"events": [], "next_cursor": None}
    sensor = {"id": "s1", "kind": "radiation", "position": {"x": 0, "y": 0, "z": 0}}
    assert client.post("/api/sensors", json=sensor, headers=admin).status_code == 201
    reports = [{"id": f"r{i}", "sensor_id": "s1", "time": f"2026-01-01T00:00:0{i}Z", "type": "radiation", "cpm": 10 + i}
               for i in range(3)]
    assert client.post("/api/reports", json={"reports": reports}, headers=admin).json()["accepted"] == 3
    ids = "&".join(f"sensor_id=x{i}" for i in range(4000))  # as long as a URL may be (httpx: 64 kB)
    r = client.get(f"/api/events?{ids}&sensor_id=s1", headers=admin)
    assert r.status_code == 200 and [e["report_id"] for e in r.json()["events"]] == ["r0", "r1", "r2"]
    # past SQLite's variable limit (250,000 here, 32,766 in many builds): still one statement
    filt = EventFilter(sensor_ids=(*(f"x{i}" for i in range(260_000)), "s1"), labels=("a",) * 3)
    sql, params = filt.where()
    assert len(params) == 2
    with Database(client.app.state.navtiles.settings.db_path).connect() as conn:
        events, _ = query_events(conn, EventFilter(sensor_ids=filt.sensor_ids), limit=10)
    assert [e.report_id for e in events] == ["r0", "r1", "r2"]


def test_the_event_stream_ends_after_max_events_or_its_timeout(client, admin):
    sensor = {"id": "s1", "kind": "radiation", "position": {"x": 0, "y": 0, "z": 0}}
    client.post("/api/sensors", json=sensor, headers=admin)
    reports = [{"id": f"r{i}", "sensor_id": "s1", "time": f"2026-01-01T00:00:0{i}Z", "type": "radiation", "cpm": 10 + i}
               for i in range(3)]
    client.post("/api/reports", json={"reports": reports}, headers=admin)
    t0 = time.monotonic()
    with client.stream("GET", "/api/events/stream?after=0&max_events=2", headers=admin) as r:
        text = "".join(r.iter_text())
    assert text.count("event: event") == 2 and '"r0"' in text and '"r1"' in text and '"r2"' not in text
    with client.stream("GET", "/api/events/stream?timeout_s=0.5", headers=admin) as r:
        text = "".join(r.iter_text())
    assert text.count("event: event") == 0 and time.monotonic() - t0 < 10
    assert client.get("/api/events/stream?timeout_s=0", headers=admin).status_code == 422


def test_keyed_tiles_are_private_like_their_tileset():
    from server.navcontent import CACHE_CONTROL

    assert CACHE_CONTROL == "private, max-age=0, must-revalidate"
    conf = (Path(__file__).resolve().parent.parent / "deploy" / "nginx.conf").read_text()
    assert "public" not in conf.split("add_header Cache-Control", 1)[1].split(";", 1)[0]
