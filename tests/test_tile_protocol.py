"""The tile answers of server/protocol.py over real sockets: two uvicorn servers on one synthetic map,
one with :class:`TileHttpProtocol` (what ``navtiles serve`` runs) and one with uvicorn's own httptools
protocol, must answer byte for byte the same (but the ``date`` header), on keep-alive connections,
pipelined requests, HTTP/1.0, ``Connection: close``, CORS and errors; and the first answers tile
GETs without entering the ASGI app at all."""

from __future__ import annotations

import asyncio
import logging
import re
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.app import create_app
from server.db import ChangeWatch, Database
from server.protocol import TileHttpProtocol
from server.settings import Settings
from tests.conftest import BOOTSTRAP, LiveServer
from tests.test_tile_serving import MAP_ID, NEIGHBORS, _register, _write_map
from tiles.cells import load_cell_content

AUTH = f"Bearer {BOOTSTRAP}"
KEEP_ALIVE_S = 1.0  # uvicorn's keep-alive timeout in these servers
SLOW_S = 1.6
_LENGTH = re.compile(rb"\r\ncontent-length: (\d+)\r\n")


class _Counting:
    """The ASGI app with a count of the HTTP requests that reached it, and ``GET /slow``, which answers
    after ``SLOW_S``."""

    def __init__(self, app):
        self.app = app
        self.http = 0

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            self.http += 1
            if scope["path"] == "/slow":
                await asyncio.sleep(SLOW_S)
                await send({"type": "http.response.start", "status": 200, "headers": [(b"content-length", b"4")]})
                await send({"type": "http.response.body", "body": b"slow"})
                return
        await self.app(scope, receive, send)


class _Server(LiveServer):
    def __init__(self, app, http) -> None:
        self.app = _Counting(app)
        super().__init__(app=self.app, http=http, timeout_keep_alive=KEEP_ALIVE_S)

    def connect(self) -> socket.socket:
        return socket.create_connection(("127.0.0.1", self.port), timeout=10)


def _request(method: str, path: str, headers: dict[str, str] | None = None, version: str = "1.1") -> bytes:
    lines = [f"{method} {path} HTTP/{version}", "Host: 127.0.0.1"]
    lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _read_responses(sock: socket.socket, methods: list[str]) -> list[bytes]:
    """One raw response (head and body) per request method, in order; '' once the server closed."""
    buf, out = b"", []
    for method in methods:
        while b"\r\n\r\n" not in buf:
            chunk = sock.recv(1 << 16)
            if not chunk:
                out.append(b"")
                return out
            buf += chunk
        head, _, buf = buf.partition(b"\r\n\r\n")
        m = _LENGTH.search(head + b"\r\n")
        status = int(head[9:12])
        n = int(m[1]) if m and method != "HEAD" and status != 304 else 0
        while len(buf) < n:
            chunk = sock.recv(1 << 16)
            assert chunk, "the server closed in the middle of a body"
            buf += chunk
        out.append(head + b"\r\n\r\n" + buf[:n])
        buf = buf[n:]
    return out


def _without_date(response: bytes) -> bytes:
    return re.sub(rb"\r\ndate: [^\r]*", b"", response)


def _exchange(server: _Server, requests: list[tuple[str, bytes]]) -> list[bytes]:
    """Send every request on one connection in one write (pipelined); the responses without ``date``."""
    with server.connect() as sock:
        sock.sendall(b"".join(r for _, r in requests))
        return [_without_date(r) for r in _read_responses(sock, [m for m, _ in requests])]


@pytest.fixture
def servers(tmp_path, monkeypatch) -> Iterator[tuple[_Server, _Server, Settings, Database]]:
    """(fast, plain, settings, db): the synthetic map ready, served by both protocols, no access log
    (uvicorn logs a request when its access logger has handlers, as pytest's capture gives it)."""
    monkeypatch.setattr(logging.getLogger("uvicorn.access"), "hasHandlers", lambda: False)
    settings = Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=0)
    db = Database(settings.db_path)
    db.migrate()
    _write_map(settings.maps_dir / MAP_ID, seed=1)
    _register(db)
    fast = _Server(create_app(settings), TileHttpProtocol)
    plain = _Server(create_app(settings), "httptools")
    try:
        yield fast, plain, settings, db
    finally:
        fast.stop()
        plain.stop()


def _urls(settings: Settings) -> list[str]:
    index = load_cell_content(settings.maps_dir / MAP_ID / "navtiles")
    return ([f"/tiles/{MAP_ID}/cells/{i}.glb" for i in range(len(NEIGHBORS))]
            + [f"/tiles/{MAP_ID}/cells/{a}/to/{b}.glb" for a, b in index.deltas]
            + [f"/tiles/{MAP_ID}/cells/{a}/upgrade/{b}.glb" for a, b in index.upgrades])


def test_tile_gets_are_answered_in_the_protocol_exactly_as_uvicorn_and_the_routes_answer(servers):
    fast, plain, settings, _db = servers
    urls = _urls(settings)
    codings = ["gzip", "identity", "br;q=0, gzip;q=0.5", "*"]
    requests = [("GET", _request("GET", u, {"Authorization": AUTH, "Accept-Encoding": c}))
                for u in urls for c in codings]
    warm = _exchange(fast, requests)  # the first of each: through the app, which reads and caches the bytes
    assert all(r.startswith(b"HTTP/1.1 200 OK\r\n") for r in warm)
    tags = {u: re.search(rb"\r\netag: ([^\r]*)", r)[1].decode()
            for u, r in zip(urls, warm[::len(codings)], strict=True)}
    checks = []
    for u in urls:
        for c in codings:
            for inm in (None, tags[u], f"W/{tags[u]}", '"other"'):
                for method in ("GET", "HEAD"):
                    h = {"Authorization": AUTH, "Accept-Encoding": c}
                    if inm is not None:
                        h["If-None-Match"] = inm
                    checks.append((method, _request(method, u, h)))
    for batch in range(0, len(checks), 40):  # 40 requests per connection, each batch in one write
        before = fast.app.http
        got = _exchange(fast, checks[batch:batch + 40])
        assert fast.app.http == before  # none reached the ASGI app
        assert got == _exchange(plain, checks[batch:batch + 40])
    statuses = [int(r[9:12]) for r in _exchange(fast, checks[:16])]
    # the tags are the gzip coding's: they match a gzip answer (strong or weak) and not an identity one
    assert statuses == [200, 200, 304, 304, 304, 304, 200, 200] + [200] * 8
    one = _exchange(fast, [("GET", _request("GET", urls[0], {"Authorization": AUTH, "Accept-Encoding": "gzip"}))])[0]
    index = load_cell_content(settings.maps_dir / MAP_ID / "navtiles")
    assert one.endswith(b"\r\n\r\n" + index.read(index.cells[0], "gzip"))
    assert b"\r\nserver: uvicorn\r\n" in one and b"\r\ncontent-encoding: gzip\r\n" in one


def test_what_the_protocol_does_not_answer_goes_to_the_app_unchanged(servers):
    fast, plain, settings, _db = servers
    url = _urls(settings)[1]
    h = {"Authorization": AUTH, "Accept-Encoding": "gzip"}
    assert _exchange(fast, [("GET", _request("GET", url, h))])[0].startswith(b"HTTP/1.1 200")  # cached now
    cases = [
        [("GET", _request("GET", url, h, version="1.0"))],  # HTTP/1.0: uvicorn closes after
        [("GET", _request("GET", url, {**h, "Connection": "close"}))],
        [("GET", _request("GET", url, {**h, "Origin": "http://example.org"}))],  # CORS is the app's
        [("GET", _request("GET", url + "?v=1", h))],
        [("GET", _request("GET", url.replace("cells", "c%65lls"), h))],
        [("GET", _request("GET", f"/tiles/{MAP_ID}/cells/99.glb", h))],  # the route's 404
        [("GET", _request("GET", url, {"Accept-Encoding": "gzip"}))],  # no key: the route's 401
        [("POST", _request("POST", url, {**h, "Content-Length": "0"}))],
        [("GET", _request("GET", "/api/health"))],
    ]
    for requests in cases:
        before = fast.app.http
        got = _exchange(fast, requests)
        assert fast.app.http == before + 1, requests
        assert got == _exchange(plain, requests), requests
    # pipelined behind a request the app answers: queued by uvicorn, answered in order
    mixed = [("GET", _request("GET", f"/tiles/{MAP_ID}/cells/99.glb", h)), ("GET", _request("GET", url, h)),
             ("HEAD", _request("HEAD", url, h)), ("GET", _request("GET", "/api/health")), ("GET", _request("GET", url, h))]
    got = _exchange(fast, mixed)
    assert [int(r[9:12]) for r in got] == [404, 200, 200, 200, 200]
    assert got == _exchange(plain, mixed)


def test_a_request_pipelined_behind_a_tile_answer_outlives_the_keep_alive_timeout(servers):
    """The answer written in the parser callback arms uvicorn's keep-alive timer; a request parsed
    after it from the same bytes must not be cut off by that timer while the app works on it."""
    fast, plain, settings, _db = servers
    url = _urls(settings)[0]
    h = {"Authorization": AUTH, "Accept-Encoding": "gzip"}
    assert _exchange(fast, [("GET", _request("GET", url, h))])[0].startswith(b"HTTP/1.1 200")  # cached now
    pipelined = [("GET", _request("GET", url, h)), ("GET", _request("GET", "/slow"))]
    t0 = time.monotonic()
    got = _exchange(fast, pipelined)
    assert time.monotonic() - t0 >= SLOW_S > KEEP_ALIVE_S
    assert [r[9:12] for r in got] == [b"200", b"200"] and got[1].endswith(b"\r\n\r\nslow"), got[1][:200]
    assert got == _exchange(plain, pipelined)


def test_with_an_access_log_every_request_goes_through_uvicorn_and_is_logged(servers, monkeypatch, caplog):
    fast, _plain, settings, _db = servers
    url = _urls(settings)[0]
    h = {"Authorization": AUTH, "Accept-Encoding": "gzip"}
    assert _exchange(fast, [("GET", _request("GET", url, h))])[0].startswith(b"HTTP/1.1 200")
    monkeypatch.setattr(logging.getLogger("uvicorn.access"), "hasHandlers", lambda: True)
    monkeypatch.setattr(logging.getLogger("uvicorn.access"), "propagate", True)
    before = fast.app.http
    with caplog.at_level(logging.INFO, logger="uvicorn.access"):
        got = _exchange(fast, [("GET", _request("GET", url, h))] * 3)
    assert [r[9:12] for r in got] == [b"200"] * 3 and fast.app.http == before + 3
    logged = {(r.created, r.getMessage()) for r in caplog.records if r.name == "uvicorn.access"}
    assert len(logged) == 3 and all(url in message for _, message in logged)


def test_a_change_in_the_database_takes_effect_on_the_next_request_of_the_same_connection(servers):
    fast, _plain, settings, db = servers
    url = _urls(settings)[0]
    h = {"Authorization": AUTH, "Accept-Encoding": "gzip"}
    with fast.connect() as sock:
        for _ in range(3):
            sock.sendall(_request("GET", url, h))
            assert _read_responses(sock, ["GET"])[0].startswith(b"HTTP/1.1 200")
        before = fast.app.http
        for _ in range(50):  # keep-alive: all answered in the protocol
            sock.sendall(_request("GET", url, h))
            assert _read_responses(sock, ["GET"])[0].startswith(b"HTTP/1.1 200")
        assert fast.app.http == before
        with db.transaction() as conn:  # from another connection, as another process would
            conn.execute("UPDATE maps SET state = 'failed' WHERE id = ?", (MAP_ID,))
        sock.sendall(_request("GET", url, h))
        assert _read_responses(sock, ["GET"])[0].startswith(b"HTTP/1.1 409")
        assert fast.app.http == before + 1
        with db.transaction() as conn:
            conn.execute("DELETE FROM maps WHERE id = ?", (MAP_ID,))
        sock.sendall(_request("GET", url, h))
        assert _read_responses(sock, ["GET"])[0].startswith(b"HTTP/1.1 404")


def test_the_change_watch_sees_every_commit_from_this_and_other_processes(tmp_path):
    db = Database(tmp_path / "navtiles.db")
    db.migrate()
    reader = db.open()
    watch = ChangeWatch(reader, db.path)
    assert watch.shared_memory  # WAL: the WAL-index header
    seen = {watch.token()}
    for i in range(5):
        with db.transaction() as conn:
            conn.execute("INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, "
                         "unit_scale, origin, bounds, points, cells, params) VALUES (?, 'x', 'ready', '', 'npy', 0, "
                         "'m', 1.0, '[0, 0, 0]', '{}', 0, 0, '{}')", (f"map_{i}",))
        token = watch.token()
        assert token not in seen
        seen.add(token)
        assert watch.token() == token  # no commit, no change
    code = ("import sqlite3, sys; c = sqlite3.connect(sys.argv[1], isolation_level=None); "
            "c.execute(\"UPDATE maps SET name = 'y'\"); c.execute('PRAGMA wal_checkpoint(TRUNCATE)')")
    subprocess.run([sys.executable, "-c", code, str(db.path)], check=True)
    assert watch.token() not in seen
    # a database not in WAL mode: PRAGMA data_version
    other = tmp_path / "rollback.db"
    conn = sqlite3.connect(other, isolation_level=None)
    conn.execute("CREATE TABLE t (x)")
    watch2 = ChangeWatch(sqlite3.connect(other, isolation_level=None), Path(other))
    assert not watch2.shared_memory
    first = watch2.token()
    conn.execute("INSERT INTO t VALUES (1)")
    assert watch2.token() != first


#: a process that may take an exclusive POSIX lock on the -shm file's DMS byte, which sqlite's unix VFS
#: holds shared while any connection of a process is open (offset 128: UNIX_SHM_BASE 120 + 8 locks)
_DMS_FREE = ("import fcntl, sys\nf = open(sys.argv[1], 'r+b')\ntry:\n    fcntl.lockf(f, fcntl.LOCK_EX | fcntl.LOCK_NB, 1, 128)\n"
             "except OSError:\n    sys.exit(1)\nsys.exit(0)\n")


def test_a_change_watch_leaves_this_processes_sqlite_locks_in_place(tmp_path):
    """Opening and closing a descriptor of the -shm file releases every POSIX lock this process holds on
    it, the shared locks of its sqlite connections too; another process's first connection would then
    truncate the file under the watch's map (SIGBUS). The watch keeps its descriptors open."""
    import gc

    db = Database(tmp_path / "navtiles.db")
    db.migrate()
    shm = f"{db.path}-shm"

    def dms_free() -> bool:
        return subprocess.run([sys.executable, "-c", _DMS_FREE, shm]).returncode == 0

    reader = db.open()
    reader.execute("SELECT 1 FROM maps").fetchall()
    assert not dms_free()  # the open connection holds it
    for _ in range(3):  # watches made and dropped, as apps are
        watch = ChangeWatch(reader, db.path)
        assert watch.shared_memory
        watch.token()
        del watch
        gc.collect()
    assert not dms_free(), "the watch released this process's sqlite locks on the -shm file"
    watch = ChangeWatch(reader, db.path)  # and it still sees commits
    before = watch.token()
    with db.transaction() as conn:
        conn.execute("INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, "
                     "origin, bounds, points, cells, params) VALUES ('map_1', 'x', 'ready', '', 'npy', 0, 'm', 1.0, "
                     "'[0, 0, 0]', '{}', 0, 0, '{}')")
    assert watch.token() != before
    reader.close()
