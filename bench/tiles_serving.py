"""Tile serving speed: cell and delta GETs from ``navtiles serve`` against nginx on the same files.

1. A small nav map: a 100 m x 80 m demo city (120 k points, seed 5) built with every stage and cheap
   navigation parameters (about 1.5 min on 2 cores), unless ``--map-dir`` names a built map
   (``navtiles build --out DIR``; one without cell tiles is built there).
2. The map is registered, as a symbolic link, in a fresh data directory with an operator key.
   ``--sample`` cell URLs and as many delta URLs are drawn (seeded) from the map's index.
3. The servers run as subprocesses on loopback: nginx (``worker_processes 2``, ``gzip_static always``
   serving the stored ``.glb.gz`` files, ``gunzip on``, ``open_file_cache``, no auth: the practical ceiling)
   and ``navtiles serve --workers 0 --processes P`` for each ``--processes`` value (and, unless ``--no-plain``,
   one process with uvicorn's own protocol, ``serve --http httptools``: the baseline of
   ``protocol_speedup``, in the same run). Every URL is
   fetched once from each (one client, one at a time: ``first_requests_per_s``, the cold cache) and
   the first 50 bodies of each target compared with nginx's.
4. The load: ``--clients`` keep-alive HTTP/1.1 connections from one generator, the same for every
   server: wrk (``--threads`` threads, a Lua script picking a random URL of the sample per request,
   seeded) or, without wrk, an asyncio generator in ``--threads`` processes cycling through the
   URLs. Each request sends ``Authorization`` (the operator key; nginx ignores it) and
   ``Accept-Encoding: gzip``. In each of ``--rounds`` rounds, cell GETs for ``--seconds`` on each
   server in turn, then delta GETs: drifts in the machine's other load fall on every server alike,
   and per server and target the round of median requests/s is reported (with every round's
   figures). Only the loaded server works; the generator shares the machine's cores with it.

Printed: per server and target requests/s, MB/s, p50/p90/p99 latency, errors, the server's CPU time
per request (all its processes, from /proc: steadier than requests/s on a shared machine); navtiles' requests/s
over nginx's; the goals (at least 0.3x nginx's requests/s and p99 at most 20 ms) for each navtiles
setting; the load average before and after, and this process's nice value.

    python bench/tiles_serving.py [--map-dir DIR] [--seconds 5] [--rounds 3] [--clients 64] [--processes 1 2] [--no-plain] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import re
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

from bench._common import map_dir_or_scratch  # noqa: E402
from tiles.layout import MapLayout  # noqa: E402
from workers.celltiles import content_dir, has_cell_tiles, load_cell_content  # noqa: E402

GOAL_RATIO = 0.3
GOAL_P99_MS = 20.0
#: cheap navigation parameters (those of tests/test_nav_api.py): about a thousand cells in a minute
NAV_PARAMS = {"cells": {"voxel_m": 1.0, "clearance_m": 1.0, "max_aerial_cell_m": [12.0, 12.0, 12.0]},
              "pvs": {"uniform_rays": 1024, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 2,
                      "coherence_passes": 1, "sample_edge_m": 8.0}}


def build_small_map(map_dir: Path) -> dict:
    """A 100 m x 80 m demo city with every stage into ``map_dir``; returns timings."""
    from workers.democity import CityParams, generate_city
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.io.writers import write_point_cloud
    from workers.navmap import NavParams
    from workers.pipeline import BuildParams, build_map, build_nav_stage, save_cloud

    t0 = time.perf_counter()
    city = generate_city(CityParams(seed=5, points=120_000, size_m=(100.0, 80.0)))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "city.npy"
        write_point_cloud(path, city.xyz, city.rgb)
        save_cloud(prepare_cloud(read_point_cloud(path), None), map_dir)
    params = BuildParams(sigma_m=city.truth["sigma_m"], nav_params=NavParams.from_json(NAV_PARAMS))
    t1 = time.perf_counter()
    build_map(map_dir, params=params)
    t2 = time.perf_counter()
    build_nav_stage(map_dir, params=params)
    t3 = time.perf_counter()
    return {"generate_s": round(t1 - t0, 1), "map_s": round(t2 - t1, 1), "nav_s": round(t3 - t2, 1)}


def register_map(data_dir: Path, map_dir: Path) -> tuple[str, str]:
    """(map id, operator key): a ready map in a fresh data directory whose files are ``map_dir`` (linked)."""
    from server.auth import create_key
    from server.db import database_for, utcnow
    from server.jobs import new_id

    meta = json.loads((map_dir / "cloud" / "meta.json").read_text())
    db = database_for(os.environ.get("NAVTILES_DATABASE_URL"), data_dir)  # bench/reports.py's temp_database
    db.migrate()
    map_id = new_id("map")
    (data_dir / "maps").mkdir(parents=True, exist_ok=True)
    (data_dir / "maps" / map_id).symlink_to(map_dir.resolve())
    cells = len(json.loads(MapLayout(map_dir).nav_cells.read_text())["cells"])
    with db.transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points, dropped_points, cells, params) VALUES (?, 'bench', 'ready', ?, ?, 0, ?, ?, ?, ?, ?, 0, ?, '{}')",
            (map_id, utcnow(), meta["source_format"], meta["units"], meta["unit_scale"], json.dumps(meta["origin"]),
             json.dumps({"min": meta["bounds_min"], "max": meta["bounds_max"]}), meta["points"], cells))
        key, _ = create_key(conn, "operator", label="tiles_serving bench")
    return map_id, key


def sample_urls(map_id: str, map_dir: Path, n: int, seed: int = 0) -> dict[str, list[str]]:
    index = load_cell_content(content_dir(map_dir))
    rng = np.random.default_rng(seed)
    cells = rng.permutation(len(index.cells))[:n]
    pairs = list(index.deltas)
    deltas = [pairs[i] for i in rng.permutation(len(pairs))[:n]]
    return {"cells": [f"/tiles/{map_id}/cells/{c}.glb" for c in cells],
            "deltas": [f"/tiles/{map_id}/cells/{a}/to/{b}.glb" for a, b in deltas]}


# --------------------------------------------------------------------------- load generators

WRK_SCRIPT = r"""
local next_id = 1
function setup(thread)
  thread:set("id", next_id)
  next_id = next_id + 1
end

function init(args)
  math.randomseed(tonumber(args[2]) * 1000 + id)
  wrk.headers["Accept-Encoding"] = args[3]
  wrk.headers["Authorization"] = args[4]
  reqs = {}
  for line in io.lines(args[1]) do reqs[#reqs + 1] = wrk.format("GET", line) end
end

function request()
  return reqs[math.random(#reqs)]
end

function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    'RESULT {"requests": %d, "duration_us": %d, "bytes": %d, "errors": {"connect": %d, "read": %d, ' ..
    '"write": %d, "status": %d, "timeout": %d}, "latency_us": {"mean": %.1f, "p50": %d, "p90": %d, ' ..
    '"p99": %d, "max": %d}}\n',
    summary.requests, summary.duration, summary.bytes, e.connect, e.read, e.write, e.status, e.timeout,
    latency.mean, latency:percentile(50), latency:percentile(90), latency:percentile(99), latency.max))
end
"""


def wrk_load(wrk: str, tmp: Path, port: int, paths: list[str], headers: dict[str, str], clients: int,
             threads: int, seconds: int, seed: int) -> dict:
    script, urls = tmp / "load.lua", tmp / f"urls-{seed}.txt"
    script.write_text(WRK_SCRIPT)
    urls.write_text("\n".join(paths) + "\n")
    out = subprocess.run([wrk, f"-t{threads}", f"-c{clients}", f"-d{seconds}s", "--timeout", "5s", "-s", str(script),
                          f"http://127.0.0.1:{port}", "--", str(urls), str(seed), headers["Accept-Encoding"],
                          headers["Authorization"]], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"wrk failed ({out.returncode}): {out.stderr.strip() or out.stdout.strip()}")
    line = next(x for x in out.stdout.splitlines() if x.startswith("RESULT "))
    r = json.loads(line[len("RESULT "):])
    s = r["duration_us"] / 1e6
    lat = r["latency_us"]
    return {"requests": r["requests"], "errors": sum(r["errors"].values()), "error_kinds": r["errors"],
            "requests_per_s": round(r["requests"] / s, 1), "mb_per_s": round(r["bytes"] / s / 1e6, 2),
            "p50_ms": round(lat["p50"] / 1e3, 2), "p90_ms": round(lat["p90"] / 1e3, 2),
            "p99_ms": round(lat["p99"] / 1e3, 2), "max_ms": round(lat["max"] / 1e3, 2),
            "mean_response_bytes": round(r["bytes"] / max(r["requests"], 1))}


async def _client(port: int, paths: list[bytes], headers: bytes, start: int, warm_until: float, stop_at: float,
                  out: dict) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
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
            if now >= warm_until:
                out["lat"].append(time.perf_counter() - now)
                out["bytes"] += n + len(head)
                if head[9:12] != b"200":
                    out["errors"] += 1
    finally:
        writer.close()


def _python_proc(args: tuple) -> dict:
    port, paths, headers, clients, seed, warm_s, seconds = args
    out = {"lat": [], "bytes": 0, "errors": 0}
    rng = np.random.default_rng(seed)

    async def run() -> None:
        t0 = time.perf_counter()
        await asyncio.gather(*[_client(port, paths, headers, int(rng.integers(len(paths))), t0 + warm_s,
                                       t0 + warm_s + seconds, out) for _ in range(clients)])

    asyncio.run(run())
    return out


def python_load(port: int, paths: list[str], headers: dict[str, str], clients: int, procs: int, seconds: float,
                seed: int, warm_s: float = 1.0) -> dict:
    head = b"".join(f"{k}: {v}\r\n".encode() for k, v in headers.items())
    encoded = [p.encode() for p in paths]
    per = [clients // procs + (1 if i < clients % procs else 0) for i in range(procs)]
    jobs = [(port, encoded, head, n, seed * 1000 + i, warm_s, seconds) for i, n in enumerate(per) if n]
    with multiprocessing.get_context("spawn").Pool(len(jobs)) as pool:
        parts = pool.map(_python_proc, jobs)
    lat = np.concatenate([np.asarray(p["lat"]) for p in parts])
    total = int(sum(p["bytes"] for p in parts))
    ms = (lambda q: round(float(np.percentile(lat, q)) * 1e3, 2)) if len(lat) else (lambda q: None)
    return {"requests": int(len(lat)), "errors": int(sum(p["errors"] for p in parts)),
            "requests_per_s": round(len(lat) / seconds, 1), "mb_per_s": round(total / seconds / 1e6, 2),
            "p50_ms": ms(50), "p90_ms": ms(90), "p99_ms": ms(99), "max_ms": ms(100),
            "mean_response_bytes": round(total / max(len(lat), 1))}


# --------------------------------------------------------------------------- servers


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(port: int, path: str, headers: dict[str, str]) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", headers=headers)
    with urllib.request.urlopen(req, timeout=10) as r:
        return r.status, {k.lower(): v for k, v in r.headers.items()}, r.read()


def _wait_http(port: int, path: str, headers: dict[str, str], proc: subprocess.Popen, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with {proc.returncode} before answering")
        try:
            _get(port, path, headers)
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"http://127.0.0.1:{port}{path} did not answer within {timeout} s")


NGINX_CONF = """
{user}worker_processes 2;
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
            gzip_static always;
            gunzip on;
            gzip_vary on;
            etag on;
            add_header Cache-Control "public, max-age=31536000, immutable" always;
        }}
    }}
}}
"""


class Server:
    """One server subprocess on a free port of loopback (``port``); ``stop`` ends it."""

    def __init__(self, cmd: list[str], probe: str, headers: dict[str, str], env: dict[str, str] | None = None):
        self.port = _free_port()
        self.proc = subprocess.Popen([c.replace("{port}", str(self.port)) for c in cmd], env=env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            _wait_http(self.port, probe, headers, self.proc)
        except BaseException:
            self.stop()
            raise

    @classmethod
    def navtiles(cls, data: Path, processes: int, probe: str, headers: dict[str, str], http: str = "tiles") -> Server:
        cmd = [str(Path(sys.executable).parent / "navtiles"), "serve", "--host", "127.0.0.1", "--port", "{port}",
               "--data-dir", str(data), "--workers", "0", "--processes", str(processes), "--http", http]
        return cls(cmd, probe, headers, env={**os.environ, "NAVTILES_NAV": "false"})

    @classmethod
    def nginx(cls, nginx: str, tmp: Path, maps: Path, probe: str) -> Server:
        port = _free_port()
        conf = tmp / "nginx.conf"
        # started by root, nginx's workers would run as nobody, who cannot read the (0700) temporary folders
        user = "user root root;\n" if os.geteuid() == 0 else ""
        conf.write_text(NGINX_CONF.format(user=user, tmp=tmp, port=port, maps=maps))
        server = cls.__new__(cls)
        server.port = port
        server.proc = subprocess.Popen([nginx, "-p", str(tmp), "-e", str(tmp / "nginx-error.log"), "-c", str(conf),
                                        "-g", "daemon off;"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            _wait_http(port, probe, {}, server.proc)
        except BaseException:
            server.stop()
            raise
        return server

    def cpu_s(self) -> float:
        """CPU seconds (user + system) used so far by the server's processes (Linux /proc)."""
        total, pending = 0, [self.proc.pid]
        while pending:
            pid = pending.pop()
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                total += int(fields[11]) + int(fields[12])
                for task in os.listdir(f"/proc/{pid}/task"):
                    pending += [int(c) for c in Path(f"/proc/{pid}/task/{task}/children").read_text().split()]
            except FileNotFoundError:
                continue
        return total / os.sysconf("SC_CLK_TCK")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 3) if b else None


def _median_run(runs: list[dict]) -> dict:
    """The run of median requests/s (of an odd count; the lower middle one otherwise), with every run's figures."""
    order = sorted(runs, key=lambda r: r["requests_per_s"])
    return {**order[(len(order) - 1) // 2],
            "rounds": [{k: r[k] for k in ("requests_per_s", "p50_ms", "p99_ms", "server_cpu_us_per_request")}
                       for r in runs]}


def serving(map_dir: Path, args: argparse.Namespace) -> dict:
    wrk = None if args.generator == "python" else shutil.which("wrk")
    if args.generator == "wrk" and wrk is None:
        raise SystemExit("wrk is not installed (make bench installs it; or --generator python)")
    nginx = shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").is_file() else None)
    out: dict = {"clients": args.clients, "seconds": args.seconds, "rounds": args.rounds, "accept_encoding": "gzip",
                 "sample": args.sample,
                 "generator": (f"wrk ({args.threads} threads, random URL per request)" if wrk else
                               f"python asyncio ({args.threads} processes, cycling through the URLs)"),
                 "nginx": "gzip_static always (the stored .glb.gz), gunzip, open_file_cache, no auth" if nginx else None}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        data = tmp / "data"
        map_id, key = register_map(data, map_dir)
        urls = sample_urls(map_id, map_dir, args.sample)
        headers = {"Authorization": f"Bearer {key}", "Accept-Encoding": "gzip"}
        servers: dict[str, Server] = {}
        try:
            if nginx:
                servers["nginx"] = Server.nginx(nginx, tmp, data / "maps", urls["cells"][0])
            if args.plain:
                servers["navtiles_1_httptools"] = Server.navtiles(data, 1, urls["cells"][0], headers, "httptools")
            for p in args.processes:
                servers[f"navtiles_{p}"] = Server.navtiles(data, p, urls["cells"][0], headers)
            bodies: dict[str, dict] = {}
            for name, server in servers.items():  # every URL once: the cold cache, and the bytes to compare
                t0 = time.perf_counter()
                first = {kind: [_get(server.port, p, headers) for p in paths] for kind, paths in urls.items()}
                out[name] = {"first_requests_per_s": round(sum(map(len, urls.values())) / (time.perf_counter() - t0), 1)}
                bad = [(kind, i, r[0]) for kind, rs in first.items() for i, r in enumerate(rs)
                       if r[0] != 200 or r[1].get("content-encoding") != "gzip"]
                if bad:
                    raise RuntimeError(f"{name}: not 200 gzip: {bad[:5]}")
                bodies[name] = {kind: [r[2] for r in rs[:50]] for kind, rs in first.items()}
            runs: dict[tuple[str, str], list[dict]] = {}
            # rounds, each loading every server in turn: a change in the machine's other load falls on all
            for rnd in range(args.rounds):
                for seed, (kind, paths) in enumerate(urls.items()):
                    for name, server in servers.items():
                        cpu0 = server.cpu_s()
                        if wrk:
                            r = wrk_load(wrk, tmp, server.port, paths, headers, args.clients, args.threads,
                                         args.seconds, rnd * 10 + seed)
                        else:
                            r = python_load(server.port, paths, headers, args.clients, args.threads, args.seconds,
                                            rnd * 10 + seed)
                        r["server_cpu_us_per_request"] = round((server.cpu_s() - cpu0) / max(r["requests"], 1) * 1e6, 1)
                        runs.setdefault((name, kind), []).append(r)
            for (name, kind), rs in runs.items():
                out[name][kind] = _median_run(rs)
        finally:
            for server in servers.values():
                server.stop()
    if nginx:
        out["same_bytes_as_nginx"] = all(bodies[name] == bodies["nginx"] for name in bodies)
        out["ratio"], out["goals"] = {}, {}
        for p in args.processes:
            name = f"navtiles_{p}"
            out["ratio"][name] = {kind: _ratio(out[name][kind]["requests_per_s"], out["nginx"][kind]["requests_per_s"])
                                  for kind in urls}
            out["goals"][name] = {
                **{f"{kind}_throughput_{GOAL_RATIO}x_nginx": out["ratio"][name][kind] >= GOAL_RATIO for kind in urls},
                **{f"{kind}_p99_le_{GOAL_P99_MS:g}ms": out[name][kind]["p99_ms"] <= GOAL_P99_MS for kind in urls}}
        if args.plain:  # what answering in the parser callback gains, in the same run
            out["protocol_speedup"] = {kind: _ratio(out["navtiles_1"][kind]["requests_per_s"],
                                                    out["navtiles_1_httptools"][kind]["requests_per_s"])
                                       for kind in urls if 1 in args.processes}
    return out


# --------------------------------------------------------------------------- main


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map-dir", type=Path, help="a built map (reused), or where to build the small city")
    ap.add_argument("--seconds", type=int, default=5, help="measured seconds per server, target and round")
    ap.add_argument("--rounds", type=int, default=3, help="rounds over every server and target (medians reported)")
    ap.add_argument("--clients", type=int, default=64, help="keep-alive connections")
    ap.add_argument("--threads", type=int, default=2, help="load generator threads (wrk) or processes (python)")
    ap.add_argument("--generator", choices=["auto", "wrk", "python"], default="auto")
    ap.add_argument("--processes", type=int, nargs="+", default=[1, 2],
                    help="navtiles serve --processes values to measure")
    ap.add_argument("--no-plain", dest="plain", action="store_false",
                    help="skip the baseline: one process with uvicorn's own httptools protocol (serve --http httptools)")
    ap.add_argument("--sample", type=int, default=2000, help="distinct cells (and deltas) requested")
    ap.add_argument("--database", choices=["sqlite", "postgres"], default="sqlite",
                    help="the metadata database: sqlite in the data directory, or PostgreSQL in a temporary "
                         "cluster of its own (Debian's postgresql, fsync on; tests/pg.py)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result: dict = {"bench": "tiles_serving", "cpus": os.cpu_count(), "nice": os.nice(0),
                    "load_average_before": [round(x, 2) for x in os.getloadavg()]}
    with map_dir_or_scratch(args.map_dir, "city") as map_dir:
        result["build"] = {"reused": str(map_dir)} if has_cell_tiles(map_dir) else build_small_map(map_dir)
        index = load_cell_content(content_dir(map_dir))
        t = index.totals
        result["map"] = {"cells": len(index.cells), "deltas": len(index.deltas),
                         "cell_gzip_bytes_mean": t.get("cell_gzip_bytes_mean"),
                         "delta_gzip_bytes_mean": t.get("delta_gzip_bytes_mean")}
        from bench.reports import temp_database

        result["database"] = args.database
        with temp_database(args.database):
            result["serving"] = serving(map_dir, args)
    result["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
