"""Tile GETs through nginx with signed URLs (deploy/nginx.conf's secure_link) against the API.

1. The map: as bench/tiles_serving.py (a small demo city built with every stage, unless ``--map-dir``
   names a built map), registered in a fresh data directory with an operator key.
2. ``navtiles serve --workers 0 --processes P`` with ``NAVTILES_TILE_URL_SECRET`` set, and nginx running
   deploy/nginx.conf itself (bench/_nginx.py: the secret written in, loopback ports, ``worker_processes 2``,
   no access log) in front of it. A token is asked from ``POST /api/maps/{id}/tile-token``.
3. ``--sample`` cell URLs (seeded) are fetched, each once, from every target and the bodies compared; then
   loaded with the same generator as bench/tiles_serving.py (wrk, else its Python asyncio fallback),
   ``--clients`` keep-alive connections, ``Accept-Encoding: gzip``, in ``--rounds`` rounds over the targets:

   - ``nginx_signed``: nginx, URLs with the token: secure_link, then the file (gzip_static), no API call;
   - ``nginx_key``: nginx, the key: the auth subrequest to the API (cached 60 s per key and map), then the file;
   - ``api_signed``: the API, URLs with the token (the middleware's fast path; a query is not answered
     in the protocol's parser callback);
   - ``api_key``: the API, the key (answered in the parser callback: server/protocol.py).

Printed: per target the round of median requests/s with p50/p90/p99 latency and errors, the server's CPU
time per request, and ``nginx_signed`` over each other target.

    python bench/signed_tiles.py [--map-dir DIR] [--seconds 5] [--rounds 3] [--clients 64] [--processes 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import map_dir_or_scratch  # noqa: E402
from bench._nginx import deploy_conf, nginx_binary, start_nginx  # noqa: E402
from bench.tiles_serving import (  # noqa: E402
    Server,
    _free_port,
    _get,
    _median_run,
    _ratio,
    _wait_http,
    build_small_map,
    python_load,
    register_map,
    sample_urls,
    wrk_load,
)
from workers.celltiles import content_dir, has_cell_tiles, load_cell_content  # noqa: E402

SECRET = "bench-signed-tiles-secret-0123456789"


class _Nginx(Server):
    """nginx on deploy/nginx.conf (the ``Server`` interface of bench/tiles_serving.py: port, cpu_s, stop)."""

    def __init__(self, nginx: str, tmp: Path, maps: Path, api_port: int, probe: str, headers: dict[str, str]):
        self.port = _free_port()
        self.proc = start_nginx(nginx, tmp, deploy_conf(tmp, port=self.port, api_port=api_port, maps=maps,
                                                        secret=SECRET, workers=2, access_log=False))
        try:
            _wait_http(self.port, probe, headers, self.proc)
        except BaseException:
            self.stop()
            raise


def _token(port: int, map_id: str, key: str) -> dict:
    req = urllib.request.Request(f"http://127.0.0.1:{port}/api/maps/{map_id}/tile-token", method="POST",
                                 data=b'{"ttl_s": 86400}', headers={"Authorization": f"Bearer {key}",
                                                                    "Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=10) as r:
        return json.loads(r.read())


def measure(map_dir: Path, args: argparse.Namespace) -> dict:
    nginx = nginx_binary()
    if nginx is None:
        raise SystemExit("nginx is not installed (make system installs it)")
    wrk = None if args.generator == "python" else shutil.which("wrk")
    if args.generator == "wrk" and wrk is None:
        raise SystemExit("wrk is not installed (make bench installs it; or --generator python)")
    out: dict = {"clients": args.clients, "seconds": args.seconds, "rounds": args.rounds, "sample": args.sample,
                 "processes": args.processes, "accept_encoding": "gzip",
                 "generator": (f"wrk ({args.threads} threads, random URL per request)" if wrk else
                               f"python asyncio ({args.threads} processes, cycling through the URLs)")}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        data = tmp / "data"
        map_id, key = register_map(data, map_dir)
        cells = sample_urls(map_id, map_dir, args.sample)["cells"]
        keyed = {"Authorization": f"Bearer {key}", "Accept-Encoding": "gzip"}
        env = {**os.environ, "NAVTILES_NAV": "false", "NAVTILES_TILE_URL_SECRET": SECRET}
        cmd = [str(Path(sys.executable).parent / "navtiles"), "serve", "--host", "127.0.0.1", "--port", "{port}",
               "--data-dir", str(data), "--workers", "0", "--processes", str(args.processes)]
        api = Server(cmd, cells[0], keyed, env=env)
        servers: dict[str, Server] = {"api": api}
        try:
            token = _token(api.port, map_id, key)
            signed_urls = [f"{u}?{token['query']}" for u in cells]
            # no key with a token: the Authorization header is sent empty (the load generators always send one)
            signed = {"Authorization": "", "Accept-Encoding": "gzip"}
            servers["nginx"] = _Nginx(nginx, tmp / "nginx", data / "maps", api.port, signed_urls[0], signed)
            targets = {"nginx_signed": ("nginx", signed_urls, signed), "nginx_key": ("nginx", cells, keyed),
                       "api_signed": ("api", signed_urls, signed), "api_key": ("api", cells, keyed)}
            bodies = {}
            for name, (srv, paths, headers) in targets.items():
                t0 = time.perf_counter()
                first = [_get(servers[srv].port, p, headers) for p in paths]
                out[name] = {"first_requests_per_s": round(len(paths) / (time.perf_counter() - t0), 1)}
                bad = [(i, r[0]) for i, r in enumerate(first) if r[0] != 200 or r[1].get("content-encoding") != "gzip"]
                if bad:
                    raise RuntimeError(f"{name}: not 200 gzip: {bad[:5]}")
                bodies[name] = [r[2] for r in first[:50]]
            out["same_bytes"] = all(b == bodies["api_key"] for b in bodies.values())
            runs: dict[str, list[dict]] = {}
            for rnd in range(args.rounds):
                for name, (srv, paths, headers) in targets.items():
                    server = servers[srv]
                    # both processes count: the API answers nginx's auth subrequests
                    cpu0 = sum(s.cpu_s() for s in servers.values())
                    if wrk:
                        r = wrk_load(wrk, tmp, server.port, paths, headers, args.clients, args.threads,
                                     args.seconds, rnd)
                    else:
                        r = python_load(server.port, paths, headers, args.clients, args.threads, args.seconds, rnd)
                    cpu = sum(s.cpu_s() for s in servers.values()) - cpu0
                    r["server_cpu_us_per_request"] = round(cpu / max(r["requests"], 1) * 1e6, 1)
                    runs.setdefault(name, []).append(r)
            for name, rs in runs.items():
                out[name].update(_median_run(rs))
        finally:
            for server in servers.values():
                server.stop()
    rps = {name: out[name]["requests_per_s"] for name in targets}
    out["nginx_signed_over"] = {name: _ratio(rps["nginx_signed"], v) for name, v in rps.items() if name != "nginx_signed"}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map-dir", type=Path, help="a built map (reused), or where to build the small city")
    ap.add_argument("--seconds", type=int, default=5, help="measured seconds per target and round")
    ap.add_argument("--rounds", type=int, default=3, help="rounds over every target (medians reported)")
    ap.add_argument("--clients", type=int, default=64, help="keep-alive connections")
    ap.add_argument("--threads", type=int, default=2, help="load generator threads (wrk) or processes (python)")
    ap.add_argument("--generator", choices=["auto", "wrk", "python"], default="auto")
    ap.add_argument("--processes", type=int, default=1, help="navtiles serve --processes")
    ap.add_argument("--sample", type=int, default=1000, help="distinct cells requested")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result: dict = {"bench": "signed_tiles", "cpus": os.cpu_count(), "nice": os.nice(0),
                    "load_average_before": [round(x, 2) for x in os.getloadavg()]}
    with map_dir_or_scratch(args.map_dir, "city") as map_dir:
        result["build"] = {"reused": str(map_dir)} if has_cell_tiles(map_dir) else build_small_map(map_dir)
        index = load_cell_content(content_dir(map_dir))
        result["map"] = {"cells": len(index.cells), "cell_gzip_bytes_mean": index.totals.get("cell_gzip_bytes_mean")}
        result["serving"] = measure(map_dir, args)
    result["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
