"""The fast path of the cell, delta and upgrade tile routes (server/middleware.py) on a synthetic map: it
answers exactly what the routes answer, and a deleted map, a revoked key, a map no longer ready, a
navigation job or a rebuilt index takes effect on the very next request. ``navtiles serve
--processes 2`` serves from two processes and runs its job workers once, in the parent."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

import server.routers.tiles as tile_routes
from server.app import create_app
from server.db import Database, utcnow
from server.middleware import TileFastPath
from server.settings import Settings
from tests.conftest import BOOTSTRAP, make_key
from tests.test_cell_tiles import _set, _store
from tiles.cells import SetEncoder, load_cell_content, write_cell_content
from tiles.compress import ENCODERS

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}
MAP_ID = "map_00112233445566aa"
STORE = _store(10, seed=4)
NEIGHBORS = [[1], [0, 2], [1, 3], [2, 4], [3]]
#: response headers that are the server's, not the route's
SERVER_HEADERS = {"date", "server"}


def _sets(seed: int) -> list:
    rng = np.random.default_rng(seed)
    features = sorted(STORE["fine"])
    return [_set(sorted(rng.choice(features, 5, replace=False).tolist()), rng.integers(0, 3, 5).tolist())
            for _ in NEIGHBORS]


def _write_map(map_dir: Path, seed: int) -> None:
    """The files the tile routes read: the cell content of five cells in a row, and their cells.json."""
    write_cell_content(map_dir / "navtiles", SetEncoder(STORE), _sets(seed), NEIGHBORS)
    cells = [{"id": i, "kind": "aerial", "min": [i * 10.0, 0.0, 0.0], "max": [i * 10.0 + 10.0, 10.0, 10.0],
              "neighbors": nb} for i, nb in enumerate(NEIGHBORS)]
    (map_dir / "nav").mkdir(parents=True, exist_ok=True)
    (map_dir / "nav" / "cells.json").write_text(json.dumps({"cells": cells}))


def _register(db: Database, map_id: str = MAP_ID) -> None:
    with db.transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points, cells, params) VALUES (?, 'synthetic', 'ready', ?, 'npy', 0, 'm', 1.0, '[0, 0, 0]', "
            "'{\"min\": [0, 0, 0], \"max\": [50, 10, 10]}', 0, 5, '{}')", (map_id, utcnow()))


@pytest.fixture
def served(tmp_path):
    """(client, settings, db, routes-only client): the synthetic map registered and ready."""
    settings = Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=0)
    db = Database(settings.db_path)
    db.migrate()
    _write_map(settings.maps_dir / MAP_ID, seed=1)
    _register(db)
    reference = create_app(settings)  # the same app without the fast path: the routes answer everything
    reference.user_middleware = [m for m in reference.user_middleware if m.cls is not TileFastPath]
    with TestClient(create_app(settings)) as c:
        yield c, settings, db, TestClient(reference)


@pytest.fixture
def route_calls(monkeypatch) -> list[str]:
    """The URLs the tile routes themselves answered (not the fast path)."""
    calls: list[str] = []
    original = tile_routes.tile_content

    async def counting(row, request):
        calls.append(request.url.path)
        return await original(row, request)

    monkeypatch.setattr(tile_routes, "tile_content", counting)
    return calls


def _answer(r) -> tuple[int, list[tuple[str, str]], bytes]:
    headers = sorted((k.lower(), v) for k, v in r.headers.multi_items() if k.lower() not in SERVER_HEADERS)
    return r.status_code, headers, r.content


def _error_code(r) -> str:
    return r.json()["error"]["code"]


def test_the_fast_path_answers_exactly_as_the_routes(served, route_calls):
    c, settings, _db, routes = served
    index = load_cell_content(settings.maps_dir / MAP_ID / "navtiles")
    urls = [f"/tiles/{MAP_ID}/cells/{i}.glb" for i in range(len(NEIGHBORS))]
    urls += [f"/tiles/{MAP_ID}/cells/{a}/to/{b}.glb" for a, b in index.deltas]
    assert index.upgrades is not None and set(index.upgrades) == set(index.deltas)
    urls += [f"/tiles/{MAP_ID}/cells/{a}/upgrade/{b}.glb" for a, b in index.upgrades]
    assert c.get(urls[0], headers=ADMIN).status_code == 200  # loads the map's index (through the route)
    assert route_calls == [urls[0]]
    route_calls.clear()
    codings = ["identity", "gzip", "gzip, deflate", "br;q=0, gzip;q=0.5", "*", "", "gzip;q=0, identity;q=0"]
    if "zstd" in ENCODERS:
        codings += ["zstd", "gzip, zstd"]
    operator = make_key(settings, "operator")
    full = [urls[3], urls[len(NEIGHBORS) + 2], urls[-3]]  # a cell, a delta and an upgrade: every variant
    compared = 0
    for url in urls:
        for coding in codings if url in full else ["gzip", "identity"]:
            tag = routes.get(url, headers={**ADMIN, "Accept-Encoding": coding}).headers["etag"]
            variants = (None, tag, f"W/{tag}", "*", f'"x", {tag}', '"other"', '"' + tag.strip('"') + '.zst"')
            for inm in variants if url in full else (None, tag):
                for method in ("GET", "HEAD") if url in full else ("GET",):
                    h = {**(operator if compared % 2 else ADMIN), "Accept-Encoding": coding}
                    if inm is not None:
                        h["If-None-Match"] = inm
                    before = len(route_calls)
                    fast = c.request(method, url, headers=h)
                    assert len(route_calls) == before, (url, h)  # the middleware answered
                    reference = routes.request(method, url, headers=h)
                    assert len(route_calls) == before + 1  # the reference app's route answered
                    assert _answer(fast) == _answer(reference), (method, url, h)
                    assert fast.status_code == (304 if inm in (tag, f"W/{tag}", "*", f'"x", {tag}') else 200)
                    assert (fast.content == b"") == (method == "HEAD" or fast.status_code == 304)
                    compared += 1
    assert compared == len(full) * len(codings) * 7 * 2 + (len(urls) - len(full)) * 2 * 2
    # a header sent twice: both read the first
    for twice in ([("Accept-Encoding", "identity"), ("Accept-Encoding", "gzip")],
                  [("If-None-Match", '"other"'), ("If-None-Match", "*")]):
        h = [("Authorization", ADMIN["Authorization"]), *twice]
        assert _answer(c.get(urls[-1], headers=h)) == _answer(routes.get(urls[-1], headers=h))
    entry = index.cells[3]
    g = c.get(urls[3], headers={**ADMIN, "Accept-Encoding": "gzip"})
    assert g.headers["etag"] == f'"{entry.file}.gz"' and int(g.headers["content-length"]) == entry.gzip_bytes
    assert g.headers["cache-control"] == "private, max-age=0, must-revalidate"
    assert g.headers["content-type"] == "model/gltf-binary" and g.headers["vary"] == "Accept-Encoding"
    assert g.content == index.read(entry)


def test_what_the_fast_path_does_not_answer_gets_the_routes_errors(served, route_calls):
    c, settings, _db, _routes = served
    assert c.get(f"/tiles/{MAP_ID}/cells/0.glb", headers=ADMIN).status_code == 200
    cases = [(f"/tiles/{MAP_ID}/cells/5.glb", ADMIN, 404, "cell_not_found"),
             (f"/tiles/{MAP_ID}/cells/-1.glb", ADMIN, 404, "cell_not_found"),
             (f"/tiles/{MAP_ID}/cells/0/to/2.glb", ADMIN, 404, "delta_not_found"),
             (f"/tiles/{MAP_ID}/cells/1/to/1.glb", ADMIN, 404, "delta_not_found"),
             (f"/tiles/{MAP_ID}/cells/1/to/9.glb", ADMIN, 404, "cell_not_found"),
             (f"/tiles/{MAP_ID}/cells/0/upgrade/2.glb", ADMIN, 404, "delta_not_found"),
             (f"/tiles/{MAP_ID}/cells/0/upgrade/7.glb", ADMIN, 404, "cell_not_found"),
             ("/tiles/map_ffffffffffffffff/cells/0.glb", ADMIN, 404, "map_not_found"),
             (f"/tiles/{MAP_ID}/cells/0.glb", {}, 401, "missing_key"),
             (f"/tiles/{MAP_ID}/cells/0.glb", {"Authorization": "Bearer nt_wrong"}, 401, "invalid_key"),
             (f"/tiles/{MAP_ID}/cells/0.glb", {"Authorization": "Basic abc"}, 401, "malformed_authorization"),
             (f"/tiles/{MAP_ID}/cells/0.glb", make_key(settings, "ingest", ["s1"]), 403, "forbidden")]
    for url, headers, status, code in cases:
        route_calls.clear()
        r = c.get(url, headers=headers)
        assert (r.status_code, _error_code(r)) == (status, code), (url, r.text)
        assert c.head(url, headers=headers).status_code == status
        if code in ("cell_not_found", "delta_not_found"):
            assert url in route_calls  # the map admitted, the entry missing: the route answers
    assert c.get(f"/tiles/{MAP_ID}/cells/x.glb", headers=ADMIN).status_code == 422
    # content written before the upgrades existed: its deltas are served, its upgrades are the route's 409
    old = "map_00112233445566cc"
    _write_map(settings.maps_dir / old, seed=3)
    path = settings.maps_dir / old / "navtiles" / "index.json"
    doc = json.loads(path.read_text())
    del doc["upgrades"]
    path.write_text(json.dumps(doc))
    _register(Database(settings.db_path), old)
    for _ in range(2):
        assert c.get(f"/tiles/{old}/cells/0/to/1.glb", headers=ADMIN).status_code == 200
    route_calls.clear()
    r = c.get(f"/tiles/{old}/cells/0/upgrade/1.glb", headers=ADMIN)
    assert r.status_code == 409 and _error_code(r) == "upgrades_not_built"
    assert route_calls == [f"/tiles/{old}/cells/0/upgrade/1.glb"]
    assert c.post(f"/tiles/{MAP_ID}/cells/0.glb", headers=ADMIN).status_code == 405


def test_a_deleted_map_is_404_at_once(served):
    c, settings, db, _routes = served
    url = f"/tiles/{MAP_ID}/cells/2.glb"
    for _ in range(3):
        assert c.get(url, headers=ADMIN).status_code == 200
    assert c.delete(f"/api/maps/{MAP_ID}", headers=ADMIN).status_code == 204
    r = c.get(url, headers=ADMIN)
    assert r.status_code == 404 and _error_code(r) == "map_not_found"
    assert c.head(url, headers=ADMIN).status_code == 404

    # a map whose row another process deletes (its files still on disk) is 404 on the next request too
    other = "map_00112233445566bb"
    _write_map(settings.maps_dir / other, seed=2)
    _register(db, other)
    url = f"/tiles/{other}/cells/0/to/1.glb"
    assert c.get(url, headers=ADMIN).status_code == 200
    tag = c.get(url, headers=ADMIN).headers["etag"]
    subprocess.run([sys.executable, "-c", "import sqlite3, sys; c = sqlite3.connect(sys.argv[1]); "
                    "c.execute('DELETE FROM maps WHERE id = ?', (sys.argv[2],)); c.commit()",
                    str(settings.db_path), other], check=True)
    assert (settings.maps_dir / other / "navtiles" / "index.json").is_file()
    r = c.get(url, headers={**ADMIN, "If-None-Match": tag})
    assert r.status_code == 404 and _error_code(r) == "map_not_found"


def test_a_revoked_key_is_401_at_once(served):
    c, _settings, db, _routes = served
    key = make_key(_settings, "operator")
    url = f"/tiles/{MAP_ID}/cells/1.glb"
    assert c.get(url, headers=key).status_code == 200
    assert c.get(url, headers=key).status_code == 200
    with db.transaction() as conn:
        conn.execute("UPDATE api_keys SET revoked_at = ?", (utcnow(),))
    r = c.get(url, headers=key)
    assert r.status_code == 401 and _error_code(r) == "invalid_key"
    assert c.get(url, headers=ADMIN).status_code == 200  # the bootstrap key is not stored


def test_state_changes_and_a_rebuild_take_effect_at_once(served):
    c, settings, db, _routes = served
    url = f"/tiles/{MAP_ID}/cells/4.glb"
    for _ in range(2):  # the first loads the map through the route, the second is admitted and kept
        first = c.get(url, headers={**ADMIN, "Accept-Encoding": "gzip"})
        assert first.status_code == 200

    with db.transaction() as conn:
        conn.execute("UPDATE maps SET state = 'processing' WHERE id = ?", (MAP_ID,))
    r = c.get(url, headers=ADMIN)
    assert r.status_code == 409 and _error_code(r) == "map_not_ready"
    with db.transaction() as conn:
        conn.execute("UPDATE maps SET state = 'ready' WHERE id = ?", (MAP_ID,))
        conn.execute("INSERT INTO jobs (id, map_id, kind, state, stage, progress, created_at) "
                     "VALUES ('job_rebuild', ?, 'build_nav', 'queued', 'queued', 0, ?)", (MAP_ID, utcnow()))
    r = c.get(url, headers={**ADMIN, "If-None-Match": first.headers["etag"], "Accept-Encoding": "gzip"})
    assert r.status_code == 409 and _error_code(r) == "cells_not_ready"

    # the job rewrites the content with other sets, then succeeds
    time.sleep(0.01)  # a new index.json modification time
    _write_map(settings.maps_dir / MAP_ID, seed=9)
    with db.transaction() as conn:
        conn.execute("UPDATE jobs SET state = 'succeeded' WHERE id = 'job_rebuild'")
    index = load_cell_content(settings.maps_dir / MAP_ID / "navtiles")
    assert index.cells[4].file not in first.headers["etag"]
    again = c.get(url, headers={**ADMIN, "If-None-Match": first.headers["etag"], "Accept-Encoding": "gzip"})
    assert again.status_code == 200 and again.headers["etag"] == f'"{index.cells[4].file}.gz"'
    assert again.content == index.read(index.cells[4])
    assert c.get(url, headers={**ADMIN, "If-None-Match": again.headers["etag"],
                               "Accept-Encoding": "gzip"}).status_code == 304


def test_a_304_reads_no_file(served, route_calls):
    c, settings, _db, _routes = served
    index = load_cell_content(settings.maps_dir / MAP_ID / "navtiles")
    assert c.get(f"/tiles/{MAP_ID}/cells/0.glb", headers=ADMIN).status_code == 200
    a, b = 3, 2
    entry = index.deltas[(a, b)]
    index.path(entry, "gzip").unlink()  # never fetched: not in memory, and now not on disk either
    for coding, tag in (("identity", f'"{entry.file}"'), ("gzip", f'"{entry.file}.gz"')):
        r = c.get(f"/tiles/{MAP_ID}/cells/{a}/to/{b}.glb", headers={**ADMIN, "Accept-Encoding": coding,
                                                                     "If-None-Match": tag})
        assert r.status_code == 304 and r.headers["etag"] == tag and r.content == b""
    assert route_calls == [f"/tiles/{MAP_ID}/cells/0.glb"]


# --------------------------------------------------------------------------- several processes


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        for child in Path(f"/proc/{pid}/task/{task}/children").read_text().split():
            out += [int(child), *_children(int(child))]
    return out


def _serve_two_processes(tmp_path: Path) -> tuple[Database, subprocess.Popen, int, list[int]]:
    """``navtiles serve --workers 1 --processes 2`` on a data directory holding one map: (database,
    the supervising process, its port, the two HTTP processes), once one of them answers."""
    data = tmp_path / "data"
    db = Database(data / "navtiles.sqlite3")
    db.migrate()
    _write_map(data / "maps" / MAP_ID, seed=1)
    _register(db)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "NAVTILES_BOOTSTRAP_KEY": BOOTSTRAP, "NAVTILES_NAV": "false", "NAVTILES_JOB_POLL_S": "0.05"}
    env.pop("NAVTILES_WORKERS", None)
    proc = subprocess.Popen([str(Path(sys.executable).parent / "navtiles"), "serve", "--host", "127.0.0.1", "--port",
                             str(port), "--data-dir", str(data), "--workers", "1", "--processes", "2"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while True:
            assert proc.poll() is None, proc.stderr.read()
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=2).close()
                break
            except OSError:
                assert time.monotonic() - t0 < 60, "navtiles serve --processes 2 did not answer in 60 s"
                time.sleep(0.2)
        t0 = time.monotonic()
        while True:  # both HTTP processes up: two children started by multiprocessing's spawn
            servers = [c for c in _children(proc.pid)
                       if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
            if len(servers) == 2 or time.monotonic() - t0 > 30:
                break
            time.sleep(0.2)
        assert len(servers) == 2
    except BaseException:
        proc.kill()
        proc.wait(30)
        raise
    return db, proc, port, servers


def _stop(proc: subprocess.Popen) -> int:
    proc.terminate()
    try:
        return proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def test_serve_with_two_processes_runs_the_job_workers_once(tmp_path):
    import httpx

    from tests.test_api import small_cloud

    db, proc, port, servers = _serve_two_processes(tmp_path)
    base = f"http://127.0.0.1:{port}"
    try:
        for child in servers:  # the HTTP processes run no job workers
            environ = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
            assert b"NAVTILES_WORKERS=0" in environ
        with httpx.Client(base_url=base, headers=ADMIN, timeout=30) as c:
            for i in range(20):  # a new connection each time, so the kernel spreads them over the processes
                r = httpx.get(f"{base}/tiles/{MAP_ID}/cells/{i % 5}.glb", headers={**ADMIN, "Accept-Encoding": "gzip"})
                assert r.status_code == 200 and r.headers["content-encoding"] == "gzip"
            path = small_cloud(tmp_path / "cloud.npy", n=20_000)
            try:
                with open(path, "rb") as f:
                    r = c.post("/api/maps", files={"file": (path.name, f)}, data={"name": "cloud", "sigma_m": "0.03"})
            except httpx.TransportError as exc:  # the server's own account of it, not only the client's
                proc.terminate()
                pytest.fail(f"upload failed: {exc!r}; log: {proc.communicate(timeout=20)[1][-4000:]}")
            if r.status_code != 202:
                proc.terminate()
                pytest.fail(f"upload answered {r.status_code} {r.text}; log: {proc.communicate(timeout=20)[1][-4000:]}")
            job_id = r.json()["job_id"]
            t0 = time.monotonic()
            while (job := c.get(f"/api/jobs/{job_id}").json())["state"] not in ("succeeded", "failed"):
                assert time.monotonic() - t0 < 120, job
                time.sleep(0.1)
            assert job["state"] == "succeeded", job
        with db.connect() as conn:
            owners = [r["lease_owner"] for r in conn.execute("SELECT lease_owner FROM jobs")]
        assert owners and all(o.split(":")[1] == str(proc.pid) for o in owners), (proc.pid, owners)
    finally:
        code = _stop(proc)
    assert code == 0


def _accepted_and_read(port: int, client_port: int) -> bool:
    """Whether a server process accepted the connection from ``client_port`` and read every byte sent
    on it: /proc/net/tcp gives a socket an inode once accept() made it a file, and its receive queue."""
    want_local, want_remote = f":{port:04X}", f":{client_port:04X}"
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if f[1].endswith(want_local) and f[2].endswith(want_remote):
            return f[9] != "0" and int(f[4].split(":")[1], 16) == 0
    return False


@pytest.mark.slow
def test_serve_with_two_processes_keeps_a_connection_whose_process_is_starved_of_cpu(tmp_path):
    """An HTTP process that gets no CPU for longer than uvicorn's default health-ping timeout (5 s), as
    on a busy machine, keeps its connections: its upload in the middle of its body completes."""
    from tests.test_api import small_cloud

    db, proc, port, servers = _serve_two_processes(tmp_path)
    try:
        body_file = small_cloud(tmp_path / "cloud.npy", n=2_000).read_bytes()
        boundary = "b0undary"
        body = (f'--{boundary}\r\nContent-Disposition: form-data; name="name"\r\n\r\ncloud\r\n'
                f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="cloud.npy"\r\n'
                f"Content-Type: application/octet-stream\r\n\r\n").encode() + body_file + f"\r\n--{boundary}--\r\n".encode()
        head = (f"POST /api/maps HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: {ADMIN['Authorization']}\r\n"
                f"Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: {len(body)}\r\n\r\n").encode()
        with socket.create_connection(("127.0.0.1", port), timeout=60) as sock:
            sock.sendall(head + body[: len(body) // 2])
            t0 = time.monotonic()
            while not _accepted_and_read(port, sock.getsockname()[1]):
                assert time.monotonic() - t0 < 30, "no server process read the upload's first half"
                time.sleep(0.05)
            for child in servers:  # no CPU for 12 s: longer than two of the supervisor's 5 s pings in a row
                os.kill(child, signal.SIGSTOP)
            try:
                time.sleep(12)
            finally:
                for child in servers:
                    with contextlib.suppress(ProcessLookupError):  # a process killed as hung
                        os.kill(child, signal.SIGCONT)
            answer = b""
            with contextlib.suppress(ConnectionError):  # closed by the server: no answer
                sock.sendall(body[len(body) // 2:])
                while b"\r\n\r\n" not in answer and (chunk := sock.recv(65536)):
                    answer += chunk
        assert answer.startswith(b"HTTP/1.1 202 "), answer[:300]  # b"": closed without an answer
        assert sorted(c for c in _children(proc.pid)
                      if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()) == sorted(servers)
        with db.connect() as conn:
            assert conn.execute("SELECT COUNT(*) FROM maps WHERE name = 'cloud'").fetchone()[0] == 1
    finally:
        code = _stop(proc)
    assert code == 0
