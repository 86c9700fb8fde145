"""A real ``navtiles serve`` process: SIGKILL in the middle of acknowledged report batches loses nothing,
and an open event stream does not hold up a graceful shutdown (SIGTERM)."""

from __future__ import annotations

import collections
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest

NAVTILES = str(Path(sys.executable).parent / "navtiles")
KEY = "nt_durability_bootstrap_key_0123456789"
HEADERS = {"Authorization": f"Bearer {KEY}"}
T0 = datetime(2024, 5, 1, tzinfo=UTC)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``navtiles serve`` on a free port with its own data directory (log in ``data_dir/../serve-N.log``)."""

    def __init__(self, data_dir: Path, workers: int = 0, env: dict[str, str] | None = None):
        self.data_dir = data_dir
        self.workers = workers
        self.env = env or {}
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    def start(self) -> str:
        port = free_port()
        self.starts += 1
        log = open(self.data_dir.parent / f"serve-{self.starts}.log", "wb")
        env = {**os.environ, "NAVTILES_BOOTSTRAP_KEY": KEY, **self.env}
        self.proc = subprocess.Popen(
            [NAVTILES, "serve", "--host", "127.0.0.1", "--port", str(port), "--data-dir", str(self.data_dir),
             "--workers", str(self.workers)], env=env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        self.base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"navtiles serve exited with {self.proc.returncode}: {self.log()}")
            try:
                if httpx.get(self.base + "/api/health", timeout=1).status_code == 200:
                    return self.base
            except httpx.HTTPError:
                pass
            time.sleep(0.05)
        pytest.fail(f"navtiles serve did not answer within 60 s: {self.log()}")

    def log(self) -> str:
        return (self.data_dir.parent / f"serve-{self.starts}.log").read_text(errors="replace")[-3000:]

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture
def server(tmp_path, database_url):
    """``navtiles serve`` on sqlite (its data directory) and on PostgreSQL (NAVTILES_DATABASE_URL)."""
    s = Server(tmp_path / "data", env={"NAVTILES_DATABASE_URL": database_url} if database_url else None)
    yield s
    s.stop()


def batch(k: int, n: int) -> list[dict]:
    return [{"id": f"b{k:04d}-{i:03d}", "sensor_id": ("aaus-1", "bg-1")[i % 2],
             "time": (T0 + timedelta(seconds=k, milliseconds=i)).isoformat().replace("+00:00", "Z"),
             **({"type": "acoustic_event", "label": "siren", "confidence": 0.5} if i % 2 == 0
                else {"type": "radiation", "cpm": 20.0 + i, "battery_pct": 50.0})}
            for i in range(n)]


def stored_report_ids(base: str) -> collections.Counter:
    found: collections.Counter = collections.Counter()
    cursor = None
    with httpx.Client(base_url=base, headers=HEADERS, timeout=30) as c:
        while True:
            page = c.get("/api/events", params={"limit": 1000, **({"cursor": cursor} if cursor else {})}).json()
            found.update(e["report_id"] for e in page["events"])
            cursor = page["next_cursor"]
            if cursor is None:
                return found


@pytest.mark.slow
def test_sigkill_mid_stream_loses_no_acknowledged_report(server):
    base = server.start()
    with httpx.Client(base_url=base, headers=HEADERS, timeout=10) as c:
        for sid, kind in (("aaus-1", "acoustic"), ("bg-1", "radiation")):
            r = c.post("/api/sensors", json={"id": sid, "kind": kind, "position": {"lat": 1.0, "lon": 2.0, "alt": 3.0}})
            assert r.status_code == 201, r.text
    n_threads, per_thread, size = 3, 80, 40
    batches = {k: batch(k, size) for k in range(n_threads * per_thread)}
    acked: set[int] = set()
    unacked: set[int] = set()
    lock = threading.Lock()
    killed = threading.Event()

    def sender(ks: list[int]) -> None:
        with httpx.Client(base_url=base, headers=HEADERS, timeout=10) as c:
            for k in ks:
                try:
                    r = c.post("/api/reports", json={"reports": batches[k]})
                except httpx.TransportError:
                    with lock:
                        unacked.add(k)
                    if killed.is_set():
                        with lock:
                            unacked.update(ks[ks.index(k):])
                        return
                    continue
                assert r.status_code == 200, r.text
                assert r.json() == {"accepted": size, "duplicates": 0}
                with lock:
                    acked.add(k)

    threads = [threading.Thread(target=sender, args=(list(range(t, n_threads * per_thread, n_threads)),))
               for t in range(n_threads)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 60
    while len(acked) < 40 and time.monotonic() < deadline:
        time.sleep(0.005)
    server.proc.send_signal(signal.SIGKILL)
    killed.set()
    server.proc.wait(10)
    for t in threads:
        t.join(30)
    assert len(acked) >= 40, server.log()
    assert acked.isdisjoint(unacked) and acked | unacked == set(batches), "every batch was either acked or not"
    assert unacked, "the kill came after the last batch; nothing was in flight"

    base = server.start()  # same data directory
    found = stored_report_ids(base)
    acked_ids = {r["id"] for k in acked for r in batches[k]}
    all_ids = {r["id"] for b in batches.values() for r in b}
    assert all(found[i] == 1 for i in acked_ids), "an acknowledged report is missing or stored twice"
    assert set(found) <= all_ids and max(found.values()) == 1
    in_flight = len(found) - len(acked_ids)  # committed when the kill came, but never answered
    assert 0 <= in_flight <= n_threads * size

    with httpx.Client(base_url=base, headers=HEADERS, timeout=30) as c:
        for k in sorted(batches):
            r = c.post("/api/reports", json={"reports": batches[k]})
            assert r.status_code == 200, r.text
            got = r.json()
            if k in acked:
                assert got == {"accepted": 0, "duplicates": size}, (k, got)
            else:
                assert got["accepted"] + got["duplicates"] == size, (k, got)
        sensors = {s["id"]: s["status"] for s in c.get("/api/sensors").json()["sensors"]}
    found = stored_report_ids(base)
    assert set(found) == all_ids and set(found.values()) == {1}
    assert sensors["aaus-1"]["reports"] + sensors["bg-1"]["reports"] == len(all_ids)
    assert sensors["bg-1"]["battery_pct"] == 50.0


@pytest.mark.slow
def test_open_stream_does_not_block_shutdown(server):
    base = server.start()
    lines: list[str] = []
    opened = threading.Event()
    got_event = threading.Event()
    ended = threading.Event()

    def listen() -> None:
        try:
            with httpx.Client(headers=HEADERS, timeout=httpx.Timeout(30, read=60)) as c:
                with c.stream("GET", base + "/api/events/stream") as r:
                    for line in r.iter_lines():
                        lines.append(line)
                        if line.startswith(": stream open"):
                            opened.set()
                        if line.startswith("event: event"):
                            got_event.set()
        except httpx.HTTPError:
            pass
        ended.set()

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    assert opened.wait(20), lines
    with httpx.Client(base_url=base, headers=HEADERS, timeout=10) as c:
        assert c.post("/api/sensors", json={"id": "s1", "kind": "acoustic",
                                            "position": {"x": 0, "y": 0, "z": 0}}).status_code == 201
        report = {"id": "r1", "sensor_id": "s1", "time": "2024-05-01T00:00:00Z", "type": "acoustic_event", "label": "x"}
        assert c.post("/api/reports", json={"reports": [report]}).json() == {"accepted": 1, "duplicates": 0}
    assert got_event.wait(10), lines
    t0 = time.monotonic()
    server.proc.send_signal(signal.SIGTERM)
    rc = server.proc.wait(15)  # uvicorn re-raises the SIGTERM it handled after a graceful shutdown
    took = time.monotonic() - t0
    assert rc in (0, -signal.SIGTERM) and took < 5.0, (rc, took, server.log())
    assert ended.wait(5), "the stream did not end when the server stopped"
