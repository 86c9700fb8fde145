"""Streaming cell content: bytes and bandwidth along the report's two paths, and tile serving speed.

1. The demo city (default ``CityParams``: 170 m x 120 m, 1 M points) is built with every stage and
   the navigation stages' default parameters (several minutes on 2 cores), unless ``--map-dir``
   names a built map (``navtiles build --out DIR``); a ``--map-dir`` without cell tiles is built there.
2. ``workers.stream_report.stream_report`` prices the roof-top and ground paths at 20 m/s (gzip
   bytes as served): whole map up front, full PVS per cell, deltas at fine, coarse and automatic
   LOD. Reported: the reductions delta vs full PVS per cell and automatic vs fine LOD, and the mean
   bandwidths next to the dissertation's 51 kB/s and 24 kB/s.
3. Serving: ``navtiles serve`` (uvicorn, one process) on loopback with the map registered in a fresh
   data directory, and nginx on the same files when it is installed (``make system`` installs it),
   each loaded by ``--clients`` keep-alive HTTP/1.1 connections (an asyncio load generator in
   ``--procs`` processes on the same machine) with cell GETs, then delta GETs, ``Accept-Encoding:
   gzip``: requests/s, p50 and p99 latency, and the response bytes/s. Every URL is fetched once
   before (one client, sequentially: ``uvicorn_first_requests_per_s``), so the load runs measure
   the warm state.

    python bench/stream.py [--map-dir DIR] [--points 1000000] [--seconds 8] [--clients 64] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import re
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from workers.celltiles import content_dir, has_cell_tiles, load_cell_content  # noqa: E402
from workers.stream_report import stream_report  # noqa: E402

DISSERTATION_KBPS = (51.0, 24.0)
KEY = "nt_bench_stream_key_0123456789abcdef"


def build_demo(map_dir: Path, points: int) -> dict:
    """Generate the demo city and run every stage into ``map_dir``; returns timings."""
    from workers.democity import CityParams, generate_city
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.io.writers import write_point_cloud
    from workers.pipeline import BuildParams, build_map, build_nav_stage, save_cloud

    t0 = time.perf_counter()
    city = generate_city(CityParams(points=points))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demo.npy"
        write_point_cloud(path, city.xyz, city.rgb)
        save_cloud(prepare_cloud(read_point_cloud(path), None), map_dir)
    params = BuildParams(sigma_m=city.truth["sigma_m"])
    t1 = time.perf_counter()
    build_map(map_dir, params=params)
    t2 = time.perf_counter()
    nav = build_nav_stage(map_dir, params=params)
    t3 = time.perf_counter()
    return {"generate_s": round(t1 - t0, 1), "map_s": round(t2 - t1, 1), "nav_s": round(t3 - t2, 1), "nav": nav}


# --------------------------------------------------------------------------- load generator


async def _client(host: str, port: int, paths: list[bytes], headers: bytes, start: int, warm_until: float,
                  stop_at: float, out: dict) -> None:
    reader, writer = await asyncio.open_connection(host, port)
    i = start
    length = re.compile(rb"\r\ncontent-length:[ \t]*(\d+)", re.IGNORECASE)
    try:
        while True:
            now = time.perf_counter()
            if now >= stop_at:
                break
            path = paths[i % len(paths)]
            i += 1
            writer.write(b"GET " + path + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n" + headers + b"\r\n")
            head = await reader.readuntil(b"\r\n\r\n")
            m = length.search(head)
            n = int(m.group(1)) if m else 0
            if n:
                await reader.readexactly(n)
            done = time.perf_counter()
            if now >= warm_until:
                out["lat"].append(done - now)
                out["bytes"] += n
                if head[9:12] != b"200":
                    out["errors"] += 1
    finally:
        writer.close()


def _load_proc(args: tuple) -> dict:
    host, port, paths, headers, clients, seed, warm_s, seconds = args
    out = {"lat": [], "bytes": 0, "errors": 0}
    rng = np.random.default_rng(seed)

    async def run() -> None:
        t0 = time.perf_counter()
        await asyncio.gather(*[_client(host, port, paths, headers, int(rng.integers(len(paths))), t0 + warm_s,
                                       t0 + warm_s + seconds, out) for _ in range(clients)])

    asyncio.run(run())
    return out


def warm(port: int, paths: list[str], headers: dict[str, str]) -> None:
    """Request every path once (the server's memory cache then holds them all)."""
    for p in paths:
        with urllib.request.urlopen(urllib.request.Request(f"http://127.0.0.1:{port}{p}", headers=headers)) as r:
            r.read()


def load_test(port: int, paths: list[str], headers: dict[str, str], clients: int, procs: int,
              seconds: float, warm_s: float = 1.0) -> dict:
    """``clients`` connections spread over ``procs`` processes, each cycling through ``paths``, measured
    for ``seconds`` after ``warm_s``."""
    head = b"".join(f"{k}: {v}\r\n".encode() for k, v in headers.items())
    encoded = [p.encode() for p in paths]
    per = [clients // procs + (1 if i < clients % procs else 0) for i in range(procs)]
    jobs = [("127.0.0.1", port, encoded, head, n, i, warm_s, seconds) for i, n in enumerate(per) if n]
    with multiprocessing.get_context("spawn").Pool(len(jobs)) as pool:
        parts = pool.map(_load_proc, jobs)
    lat = np.concatenate([np.asarray(p["lat"]) for p in parts]) if parts else np.zeros(0)
    total = int(sum(p["bytes"] for p in parts))
    return {"requests": int(len(lat)), "errors": int(sum(p["errors"] for p in parts)),
            "requests_per_s": round(len(lat) / seconds, 1), "mb_per_s": round(total / seconds / 1e6, 2),
            "p50_ms": round(float(np.percentile(lat, 50)) * 1e3, 2) if len(lat) else None,
            "p99_ms": round(float(np.percentile(lat, 99)) * 1e3, 2) if len(lat) else None,
            "mean_response_bytes": round(total / max(len(lat), 1))}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout: float = 60.0, headers: dict | None = None) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=2):
                return
        except Exception:
            time.sleep(0.2)
    raise RuntimeError(f"{url} did not answer within {timeout} s")


def register_map(data_dir: Path, map_dir: Path) -> str:
    """A ready map row in a fresh data directory whose files are ``map_dir`` (linked, not copied)."""
    from server.db import Database, utcnow
    from server.jobs import new_id

    meta = json.loads((map_dir / "cloud" / "meta.json").read_text())
    db = Database(data_dir / "navtiles.sqlite3")
    db.migrate()
    map_id = new_id("map")
    (data_dir / "maps").mkdir(parents=True, exist_ok=True)
    (data_dir / "maps" / map_id).symlink_to(map_dir.resolve())
    cells = len(json.loads((map_dir / "nav" / "cells.json").read_text())["cells"])
    with db.transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points, dropped_points, cells, params) VALUES (?, 'bench', 'ready', ?, ?, 0, ?, ?, ?, ?, ?, 0, ?, '{}')",
            (map_id, utcnow(), meta["source_format"], meta["units"], meta["unit_scale"], json.dumps(meta["origin"]),
             json.dumps({"min": meta["bounds_min"], "max": meta["bounds_max"]}), meta["points"], cells))
    return map_id


def _urls(map_id: str, map_dir: Path, n: int, seed: int = 0) -> dict[str, list[str]]:
    index = load_cell_content(content_dir(map_dir))
    rng = np.random.default_rng(seed)
    cells = rng.permutation(len(index.cells))[:n]
    pairs = list(index.deltas)
    deltas = [pairs[i] for i in rng.permutation(len(pairs))[:n]]
    return {"cells": [f"/tiles/{map_id}/cells/{c}.glb" for c in cells],
            "deltas": [f"/tiles/{map_id}/cells/{a}/to/{b}.glb" for a, b in deltas]}


NGINX_CONF = """
worker_processes 2;
pid {tmp}/nginx.pid;
events {{ worker_connections 1024; }}
http {{
    access_log off;
    client_body_temp_path {tmp}/body; proxy_temp_path {tmp}/proxy; fastcgi_temp_path {tmp}/fastcgi;
    uwsgi_temp_path {tmp}/uwsgi; scgi_temp_path {tmp}/scgi;
    sendfile on; tcp_nopush on; keepalive_requests 1000000; open_file_cache max=20000 inactive=60s;
    server {{
        listen 127.0.0.1:{port};
        location ~ "^/tiles/(?<tile_map>map_[0-9a-f]{{16}})/cells/(?<tile_rel>[0-9]+(/to/[0-9]+)?\\.glb)$" {{
            alias {maps}/$tile_map/navtiles/cells/$tile_rel;
            default_type model/gltf-binary;
            types {{ }}
            gzip_static on;
            gzip_vary on;
            etag on;
            add_header Cache-Control "public, max-age=31536000, immutable" always;
        }}
    }}
}}
"""


def serving(map_dir: Path, seconds: float, clients: int, procs: int, sample: int) -> dict:
    out: dict = {"clients": clients, "load_processes": procs, "seconds": seconds, "accept_encoding": "gzip"}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        data = tmp / "data"
        map_id = register_map(data, map_dir)
        urls = _urls(map_id, map_dir, sample)
        port = _free_port()
        env = {**os.environ, "NAVTILES_BOOTSTRAP_KEY": KEY, "NAVTILES_NAV": "false"}
        navtiles = Path(sys.executable).parent / "navtiles"
        proc = subprocess.Popen([str(navtiles), "serve", "--host", "127.0.0.1", "--port", str(port),
                                 "--data-dir", str(data), "--workers", "0"], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            _wait_http(f"http://127.0.0.1:{port}/api/health")
            headers = {"Authorization": f"Bearer {KEY}", "Accept-Encoding": "gzip"}
            _wait_http(f"http://127.0.0.1:{port}{urls['cells'][0]}", headers=headers)
            t0 = time.perf_counter()
            for paths in urls.values():
                warm(port, paths, headers)
            out["uvicorn_first_requests_per_s"] = round(sum(map(len, urls.values())) / (time.perf_counter() - t0), 1)
            out["uvicorn"] = {kind: load_test(port, paths, headers, clients, procs, seconds)
                              for kind, paths in urls.items()}
        finally:
            proc.terminate()
            proc.wait(10)
        nginx = shutil.which("nginx")
        if nginx is None:
            out["nginx"] = {"available": False, "reason": "nginx is not installed (make system installs it)"}
            return out
        port = _free_port()
        os.chmod(tmp, 0o755)  # nginx workers started by root run as nobody: they need to read the files
        os.chmod(data, 0o755)
        os.chmod(data / "maps", 0o755)
        conf = tmp / "nginx.conf"
        conf.write_text(NGINX_CONF.format(tmp=tmp, port=port, maps=data / "maps"))
        proc = subprocess.Popen([nginx, "-p", str(tmp), "-e", str(tmp / "error.log"), "-c", str(conf),
                                 "-g", "daemon off;"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            _wait_http(f"http://127.0.0.1:{port}{urls['cells'][0]}")
            headers = {"Accept-Encoding": "gzip"}
            for paths in urls.values():
                warm(port, paths, headers)
            out["nginx"] = {"available": True, "auth": "none (static files only)",
                            **{kind: load_test(port, paths, headers, clients, procs, seconds)
                               for kind, paths in urls.items()}}
        finally:
            proc.terminate()
            proc.wait(10)
    return out


# --------------------------------------------------------------------------- main


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 2) if b else None


def summary(doc: dict) -> dict:
    rows = {(r["path"], r["strategy"]): r for r in doc["rows"]}
    out = {}
    for path in doc["paths"]:
        r = {s: rows[(path, s)] for s in ("whole_map", "full_pvs", "full_pvs_fine", "delta_fine", "delta_coarse",
                                          "delta_auto")}
        out[path] = {
            "length_m": doc["paths"][path]["length_m"], "cells": doc["paths"][path]["cells"],
            "outside_m": doc["paths"][path]["outside_m"],
            "total_bytes": {s: x["total_bytes"] for s, x in r.items()},
            "mean_kBps": {s: round(x["mean_bandwidth_bps"] / 1e3, 1) for s, x in r.items()},
            "peak_kBps_1s": {s: round(x["peak_bandwidth_1s_bps"] / 1e3, 1) for s, x in r.items()},
            "full_pvs_over_delta_auto": _ratio(r["full_pvs"]["total_bytes"], r["delta_auto"]["total_bytes"]),
            "full_pvs_over_delta_auto_in_flight": _ratio(r["full_pvs"]["in_flight_bytes"],
                                                         r["delta_auto"]["in_flight_bytes"]),
            "full_pvs_fine_over_delta_fine": _ratio(r["full_pvs_fine"]["total_bytes"], r["delta_fine"]["total_bytes"]),
            "full_pvs_fine_over_delta_auto": _ratio(r["full_pvs_fine"]["total_bytes"], r["delta_auto"]["total_bytes"]),
            "full_pvs_fine_over_full_pvs": _ratio(r["full_pvs_fine"]["total_bytes"], r["full_pvs"]["total_bytes"]),
            "delta_fine_over_delta_auto": _ratio(r["delta_fine"]["total_bytes"], r["delta_auto"]["total_bytes"]),
            "delta_fine_over_delta_coarse": _ratio(r["delta_fine"]["total_bytes"], r["delta_coarse"]["total_bytes"]),
            "goals": {"delta_vs_full_pvs_5x": _ratio(r["full_pvs"]["total_bytes"], r["delta_auto"]["total_bytes"]) >= 5,
                      "auto_vs_fine_3x": _ratio(r["delta_fine"]["total_bytes"], r["delta_auto"]["total_bytes"]) >= 3},
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map-dir", type=Path, help="a built map (reused), or where to build the demo city")
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--speed", type=float, default=20.0)
    ap.add_argument("--seconds", type=float, default=8.0, help="measured seconds per load test")
    ap.add_argument("--clients", type=int, default=64)
    ap.add_argument("--procs", type=int, default=2, help="load generator processes")
    ap.add_argument("--sample", type=int, default=4000, help="distinct cells (and deltas) requested")
    ap.add_argument("--no-serving", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result: dict = {"bench": "stream", "speed_mps": args.speed, "dissertation_mean_kBps": list(DISSERTATION_KBPS)}
    tmp = None
    if args.map_dir is None:
        tmp = tempfile.TemporaryDirectory()
        map_dir = Path(tmp.name) / "demo"
    else:
        map_dir = args.map_dir
    try:
        if not has_cell_tiles(map_dir):
            result["build"] = build_demo(map_dir, args.points)
        else:
            result["build"] = {"reused": str(map_dir)}
        t0 = time.perf_counter()
        doc = stream_report(map_dir, args.speed)
        result["report_s"] = round(time.perf_counter() - t0, 2)
        index = load_cell_content(content_dir(map_dir))
        result["content"] = index.totals
        result["paths"] = summary(doc)
        result["table"] = doc["rows"]
        if not args.no_serving:
            result["serving"] = serving(map_dir, args.seconds, args.clients, args.procs, args.sample)
    finally:
        if tmp is not None:
            tmp.cleanup()
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
