"""PostgreSQL as the metadata database: the dialect translation, migrations and their version, job
claiming under concurrency (FOR UPDATE SKIP LOCKED), idempotent report ingest under concurrent duplicate
posts, and the tile fast path noticing commits (LISTEN/NOTIFY). The API, durability and job tests that
run on both databases are in test_api.py, test_reports_durability.py and test_reliability.py."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta

import httpx
import pydantic
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import PgDatabase, database_for, migrations, pg_ddl, pg_sql, utcnow
from server.jobs import JobQueue, enqueue
from server.settings import Settings
from tests.conftest import BOOTSTRAP, make_key
from tests.test_reports_durability import HEADERS, Server
from tests.test_tile_serving import MAP_ID, _register, _write_map

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}


@pytest.fixture
def pg(pg_cluster, tmp_path) -> PgDatabase:
    db = database_for(pg_cluster.database(), tmp_path)
    assert isinstance(db, PgDatabase)
    db.migrate()
    return db


def test_statements_are_translated_mechanically():
    assert pg_sql("SELECT a FROM t WHERE b = ? AND c LIKE '5%' AND d = '?'") == \
        "SELECT a FROM t WHERE b = %s AND c LIKE '5%%' AND d = '?'"
    assert pg_sql("UPDATE s SET n = MAX(COALESCE(n, ?), ?), m = MIN(a - 1, 0), k = MAX(k)") == \
        "UPDATE s SET n = GREATEST(COALESCE(n, %s), %s), m = LEAST(a - 1, 0), k = MAX(k)"
    assert pg_sql("SELECT id FROM maps WHERE id IN (SELECT value FROM json_each(?))") == \
        "SELECT id FROM maps WHERE id IN (SELECT jsonb_array_elements_text(%s::jsonb))"
    assert pg_sql("BEGIN IMMEDIATE") == "BEGIN" and pg_sql("SELECT last_insert_rowid()") == "SELECT lastval()"
    assert pg_ddl("seq INTEGER PRIMARY KEY AUTOINCREMENT, n INTEGER, x REAL, h BLOB, s TEXT") == \
        "seq BIGSERIAL PRIMARY KEY, n BIGINT, x DOUBLE PRECISION, h BYTEA, s TEXT"


def test_the_database_url_is_checked_at_startup(tmp_path):
    assert database_for(None, tmp_path).path == tmp_path / "navtiles.sqlite3"
    assert database_for("sqlite:////x/y.db", tmp_path).path.as_posix() == "/x/y.db"
    for bad in ("mysql://u@h/db", "sqlite://relative", "postgres"):
        with pytest.raises(pydantic.ValidationError, match="NAVTILES_DATABASE_URL"):
            Settings(data_dir=tmp_path, database_url=bad)
        with pytest.raises(ValueError, match="NAVTILES_DATABASE_URL"):
            database_for(bad, tmp_path)
    s = Settings(data_dir=tmp_path, database_url="postgresql://u:secret@h:5/db")
    assert "secret" not in database_for(s.database_url, tmp_path).path


def test_migrations_are_versioned_in_schema_version(pg):
    assert pg.migrate() == len(migrations())  # again: nothing to do
    with pg.connect() as conn:
        assert conn.execute("SELECT version FROM schema_version").fetchall() == [(len(migrations()),)]
        tables = {r["tablename"] for r in conn.execute("SELECT tablename FROM pg_tables WHERE schemaname = 'public'")}
        assert {"maps", "jobs", "api_keys", "sensors", "events", "clips", "tours", "schema_version"} <= tables
        # 64-bit integers where sqlite has them (microsecond times pass 2^31)
        kind = conn.execute("SELECT data_type FROM information_schema.columns WHERE table_name = 'events' "
                            "AND column_name = 'time_us'").fetchone()[0]
        assert kind == "bigint"
        conn.execute("UPDATE schema_version SET version = ?", (len(migrations()) + 1,))
    with pytest.raises(RuntimeError, match="newer than this navtiles"):
        pg.migrate()


def test_a_locked_job_is_skipped_not_waited_for(pg):
    with pg.transaction() as conn:
        first = enqueue(conn, "build_map", None)
    time.sleep(0.002)
    with pg.transaction() as conn:
        second = enqueue(conn, "build_map", None)
    q = JobQueue(pg, lease_s=30, max_attempts=3)
    with pg.transaction() as holder:  # another worker, mid-claim, holds the oldest job's row
        holder.execute("SELECT id FROM jobs WHERE id = ? FOR UPDATE", (first,))
        got: list = []
        claimer = threading.Thread(target=lambda: got.extend([q.claim("w2"), q.claim("w3")]), daemon=True)
        claimer.start()
        claimer.join(5.0)  # a claim that waits for the lock would wait for this transaction to end
        assert not claimer.is_alive(), "the claim waited for the locked job instead of skipping it"
        assert got[0] is not None and got[0].id == second and got[1] is None
    assert q.claim("w1").id == first


@pytest.mark.slow
def test_concurrent_workers_never_claim_the_same_job(pg):
    n_jobs, n_workers = 60, 4
    with pg.transaction() as conn:
        jobs = {enqueue(conn, "build_map", None) for _ in range(n_jobs)}
    claims: dict[str, list[str]] = {f"w{i}": [] for i in range(n_workers)}
    errors: list[BaseException] = []
    go = threading.Barrier(n_workers)

    def worker(name: str) -> None:
        q = JobQueue(pg, lease_s=300, max_attempts=3)
        try:
            go.wait()
            while (job := q.claim(name)) is not None:
                claims[name].append(job.id)
                time.sleep(0.001)  # the job "runs"; the others claim meanwhile
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(n,)) for n in claims]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    taken = [j for c in claims.values() for j in c]
    assert len(taken) == n_jobs and set(taken) == jobs  # each job exactly once
    assert sum(1 for c in claims.values() if c) >= 2  # they did claim side by side
    with pg.connect() as conn:
        rows = conn.execute("SELECT id, lease_owner, attempts, state FROM jobs").fetchall()
    owner = {j: w for w, c in claims.items() for j in c}
    assert all(r["state"] == "running" and r["attempts"] == 1 and r["lease_owner"] == owner[r["id"]] for r in rows)


def _reports(k: int, n: int) -> list[dict]:
    t0 = datetime(2024, 5, 1, tzinfo=UTC)
    return [{"id": f"r{k:03d}-{i:03d}", "sensor_id": "bg-1", "type": "radiation", "cpm": 10.0 + i,
             "time": (t0 + timedelta(seconds=k, milliseconds=i)).isoformat().replace("+00:00", "Z")}
            for i in range(n)]


@pytest.mark.slow
def test_concurrent_duplicate_posts_store_each_report_once(pg, tmp_path):
    """Two ``navtiles serve`` processes on one database, eight clients posting overlapping batches at once."""
    servers = [Server(tmp_path / f"data{i}", env={"NAVTILES_DATABASE_URL": pg.url, "NAVTILES_RATE_REPORTS_PER_S": "0"})
               for i in range(2)]
    for s in servers:
        s.data_dir.mkdir()
    try:
        bases = [s.start() for s in servers]
        with httpx.Client(base_url=bases[0], headers=HEADERS, timeout=30) as c:
            r = c.post("/api/sensors", json={"id": "bg-1", "kind": "radiation", "position": {"x": 0, "y": 0, "z": 0}})
            assert r.status_code == 201, r.text
        batches = [_reports(k, 20) + _reports(k + 1, 20) for k in range(16)]  # batch k: reports of k and k + 1
        answers: list[dict] = []
        lock = threading.Lock()
        go = threading.Barrier(8)

        def poster(t: int) -> None:
            with httpx.Client(base_url=bases[t % 2], headers=HEADERS, timeout=30) as c:
                go.wait()
                for k in range(len(batches)):  # every client posts every batch, in the same order
                    r = c.post("/api/reports", json={"reports": batches[k]})
                    assert r.status_code == 200, r.text
                    with lock:
                        answers.append(r.json())

        threads = [threading.Thread(target=poster, args=(t,)) for t in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        unique = {r["id"] for b in batches for r in b}
        assert len(answers) == 8 * len(batches), [s.log() for s in servers]
        assert sum(a["accepted"] for a in answers) == len(unique)  # each report stored by exactly one post
        assert all(a["accepted"] + a["duplicates"] == 40 for a in answers)
        with pg.connect() as conn:
            ids = [r[0] for r in conn.execute("SELECT report_id FROM events ORDER BY seq")]
            seqs = [r[0] for r in conn.execute("SELECT seq FROM events ORDER BY seq")]
            count = conn.execute("SELECT reports FROM sensors WHERE id = 'bg-1'").fetchone()[0]
        assert sorted(ids) == sorted(unique) and count == len(unique)
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no gap a resuming stream could fall in
    finally:
        for s in servers:
            s.stop()


def test_the_tile_fast_path_sees_commits_of_this_and_other_processes(pg, tmp_path):
    settings = Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=0, database_url=pg.url)
    _write_map(settings.maps_dir / MAP_ID, seed=1)
    _register(pg)
    with TestClient(create_app(settings)) as c:
        url = f"/tiles/{MAP_ID}/cells/1.glb"
        key = make_key(settings, "operator")
        for _ in range(2):  # the second is the fast path's: admitted and kept
            assert c.get(url, headers=key).status_code == 200
        with pg.transaction() as conn:  # this process: at once
            conn.execute("UPDATE api_keys SET revoked_at = ?", (utcnow(),))
        r = c.get(url, headers=key)
        assert r.status_code == 401 and r.json()["error"]["code"] == "invalid_key"
        assert c.get(url, headers=ADMIN).status_code == 200
        # another process: once its notification arrives
        subprocess.run([sys.executable, "-c", "import psycopg, sys; c = psycopg.connect(sys.argv[1], autocommit=True); "
                        "c.execute(\"UPDATE maps SET state = 'processing' WHERE id = %s\", (sys.argv[2],))",
                        pg.url, MAP_ID], check=True)
        deadline = time.monotonic() + 5
        while (r := c.get(url, headers=ADMIN)).status_code == 200:
            assert time.monotonic() < deadline, "the fast path kept serving a map no longer ready"
            time.sleep(0.01)
        assert r.status_code == 409 and r.json()["error"]["code"] == "map_not_ready"
