"""Report ingest: sustained ``POST /api/reports`` in batches of 100 against a real ``navtiles serve``
process over loopback, from a few concurrent client threads (which share the machine's cores).

Prints one JSON object: reports/s (each batch committed with synchronous=FULL before its answer),
batch latency p50/p99/max, the server's and the clients' CPU time per batch (so a run on a busy
machine can still be read), the same for re-sent batches (all duplicates), and whether every
acknowledged report was stored.

    python bench/reports.py [--seconds 10] [--threads 4] [--batch 100] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import os
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

NAVTILES = str(Path(sys.executable).parent / "navtiles")
KEY = "nt_bench_bootstrap_key_000000000000"
SENSORS = [(f"aaus-{i:02d}", "acoustic+radiation") for i in range(8)]
LABELS = ["siren", "car_horn", "dog_bark", "gun_shot", "drilling", "engine_idling"]
TARGET_REPORTS_PER_S = 5000


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path, port: int) -> subprocess.Popen:
    # one key sends every batch, as fast as the server takes them: no per-key rate limit (server/ratelimit.py)
    env = {**os.environ, "NAVTILES_BOOTSTRAP_KEY": KEY, "NAVTILES_RATE_REPORTS_PER_S": "0"}
    proc = subprocess.Popen([NAVTILES, "serve", "--host", "127.0.0.1", "--port", str(port), "--data-dir",
                             str(data_dir), "--workers", "0"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"navtiles serve exited with {proc.returncode}")
        try:
            status, _ = request(port, "GET", "/api/health")
            if status == 200:
                return proc
        except OSError:
            time.sleep(0.05)
    proc.kill()
    raise RuntimeError("navtiles serve did not answer within 60 s")


def request(port: int, method: str, path: str, body: bytes | None = None,
            conn: http.client.HTTPConnection | None = None) -> tuple[int, bytes]:
    own = conn is None
    c = conn or http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    try:
        c.request(method, path, body=body, headers={"Authorization": f"Bearer {KEY}",
                                                      "Content-Type": "application/json"})
        r = c.getresponse()
        return r.status, r.read()
    finally:
        if own:
            c.close()


def make_batch(thread: int, k: int, size: int) -> bytes:
    """One batch of ``size`` reports (acoustic events and radiation readings), as the request body."""
    base = 1_714_564_800 + k
    reports = []
    for i in range(size):
        sid = SENSORS[(k + i) % len(SENSORS)][0]
        t = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(base)) + f".{i * 7 % 1000:03d}Z"
        rid = f"t{thread}-b{k}-{i}"
        if i % 4 == 3:
            reports.append({"id": rid, "sensor_id": sid, "time": t, "type": "radiation", "cpm": 20.0 + i % 30,
                            "battery_pct": 80.0})
        else:
            reports.append({"id": rid, "sensor_id": sid, "time": t, "type": "acoustic_event",
                            "label": LABELS[i % len(LABELS)], "confidence": (i % 100) / 100})
    return json.dumps({"reports": reports}).encode()


def cpu_s(pid: int) -> float:
    """User + system CPU seconds used so far by process ``pid`` (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return float("nan")
    i = min(len(sorted_values) - 1, max(0, int(round(q * (len(sorted_values) - 1)))))
    return sorted_values[i]


def run_phase(port: int, pid: int, bodies: list[list[bytes]], seconds: float, size: int, expect_new: bool) -> dict:
    """Each thread posts its bodies in turn for ``seconds``; returns throughput and latency figures."""
    latencies: list[list[float]] = [[] for _ in bodies]
    errors: list[str] = []
    stop_at = time.perf_counter() + seconds
    barrier = threading.Barrier(len(bodies) + 1)

    def worker(t: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        barrier.wait()
        try:
            for body in bodies[t]:
                if time.perf_counter() >= stop_at:
                    return
                t0 = time.perf_counter()
                status, raw = request(port, "POST", "/api/reports", body, conn)
                latencies[t].append(time.perf_counter() - t0)
                want = {"accepted": size, "duplicates": 0} if expect_new else {"accepted": 0, "duplicates": size}
                if status != 200 or json.loads(raw) != want:
                    errors.append(f"{status}: {raw[:200]!r}")
                    return
        finally:
            conn.close()

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(len(bodies))]
    for th in threads:
        th.start()
    barrier.wait()
    t0, server0, client0 = time.perf_counter(), cpu_s(pid), time.process_time()
    for th in threads:
        th.join()
    elapsed = time.perf_counter() - t0
    server_cpu, client_cpu = cpu_s(pid) - server0, time.process_time() - client0
    if errors:
        raise RuntimeError(f"a batch failed: {errors[0]}")
    flat = sorted(x for lat in latencies for x in lat)
    return {
        "batches": len(flat), "reports": len(flat) * size, "seconds": round(elapsed, 3),
        "reports_per_s": round(len(flat) * size / elapsed),
        "batch_latency_ms": {"p50": round(1000 * percentile(flat, 0.50), 2),
                             "p99": round(1000 * percentile(flat, 0.99), 2),
                             "max": round(1000 * flat[-1], 2) if flat else None},
        "server_cpu_ms_per_batch": round(1000 * server_cpu / max(1, len(flat)), 2),
        "client_cpu_ms_per_batch": round(1000 * client_cpu / max(1, len(flat)), 2),
        "sent": [len(lat) for lat in latencies],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--threads", type=int, default=4)
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--max-rate", type=float, default=20_000, help="reports/s the pre-built bodies can sustain")
    ap.add_argument("--database", choices=["sqlite", "postgres"], default="sqlite",
                    help="the metadata database: sqlite in the data directory, or PostgreSQL in a temporary "
                         "cluster of its own (Debian's postgresql, fsync on; tests/pg.py)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with temp_database(args.database):
        return run(args)


@contextlib.contextmanager
def temp_database(kind: str) -> Iterator[None]:
    """For ``postgres``: a temporary cluster whose database NAVTILES_DATABASE_URL names while the block runs
    (the servers started meanwhile inherit it)."""
    if kind == "sqlite":
        yield
        return
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from tests.pg import TempCluster

    cluster = TempCluster()
    os.environ["NAVTILES_DATABASE_URL"] = cluster.database()
    try:
        yield
    finally:
        del os.environ["NAVTILES_DATABASE_URL"]
        cluster.stop()


def run(args: argparse.Namespace) -> int:
    per_thread = int(args.max_rate * args.seconds / args.threads / args.batch) + 1
    bodies = [[make_batch(t, k, args.batch) for k in range(per_thread)] for t in range(args.threads)]
    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        proc = start_server(Path(tmp) / "data", port)
        try:
            for sid, kind in SENSORS:
                body = json.dumps({"id": sid, "kind": kind, "position": {"lat": 35.0, "lon": 139.0, "alt": 5.0}})
                status, raw = request(port, "POST", "/api/sensors", body.encode())
                if status != 201:
                    raise RuntimeError(f"sensor registration failed: {status} {raw!r}")
            warm = run_phase(port, proc.pid, [b[:5] for b in bodies], 60.0, args.batch, expect_new=True)
            fresh = run_phase(port, proc.pid, [b[5:] for b in bodies], args.seconds, args.batch, expect_new=True)
            sent = [b[:5 + n] for b, n in zip(bodies, fresh["sent"], strict=True)]
            dups = run_phase(port, proc.pid, sent, min(3.0, args.seconds), args.batch, expect_new=False)
            status, raw = request(port, "GET", "/api/sensors")
            stored = sum(s["status"]["reports"] for s in json.loads(raw)["sensors"])
        finally:
            proc.terminate()
            proc.wait(30)
    acked = warm["reports"] + fresh["reports"]
    out = {
        "bench": "reports",
        "batch": args.batch,
        "client_threads": args.threads,
        "cpus": os.cpu_count(),
        "database": args.database,
        "sqlite": sqlite3.sqlite_version if args.database == "sqlite" else None,
        "synchronous": "FULL" if args.database == "sqlite" else "synchronous_commit on, fsync on",
        "seconds": fresh["seconds"],
        "reports": fresh["reports"],
        "reports_per_s": fresh["reports_per_s"],
        "batch_latency_ms": fresh["batch_latency_ms"],
        "server_cpu_ms_per_batch": fresh["server_cpu_ms_per_batch"],
        "client_cpu_ms_per_batch": fresh["client_cpu_ms_per_batch"],
        "reports_per_server_cpu_s": round(args.batch * 1000 / fresh["server_cpu_ms_per_batch"]),
        "duplicate_reports_per_s": dups["reports_per_s"],
        "duplicate_batch_latency_ms": dups["batch_latency_ms"],
        "acknowledged_reports": acked,
        "stored_reports": stored,
        "all_acknowledged_stored": stored == acked,
        "target_reports_per_s": TARGET_REPORTS_PER_S,
        "meets_target": fresh["reports_per_s"] >= TARGET_REPORTS_PER_S and stored == acked,
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
