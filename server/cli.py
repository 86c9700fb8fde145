"""The ``navtiles`` command: serve, worker, build, demo-city, keys, bench."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

from schemas.cells import LOD_LEVELS
from schemas.errors import NavtilesError
from server.settings import Settings
from server.version import VERSION

DEMO_NAME = "Demo city"
REPO = Path(__file__).resolve().parent.parent


class Bar:
    """A tqdm bar fed with ``progress(stage, fraction)`` calls; silent when ``enabled`` is False."""

    def __init__(self, desc: str, enabled: bool = True):
        self.bar = tqdm(total=1000, desc=desc, unit="‰", disable=not enabled, leave=True,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")
        self.done = 0

    def __call__(self, stage: str, fraction: float) -> None:
        target = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        self.bar.set_description_str(stage)
        if target > self.done:
            self.bar.update(target - self.done)
            self.done = target

    def fraction(self, stage: str):
        return lambda f: self(stage, f)

    def close(self) -> None:
        self.bar.close()


def _settings(args: argparse.Namespace) -> Settings:
    overrides = {}
    for name in ("data_dir", "host", "port", "workers"):
        value = getattr(args, name, None)
        if value is not None:
            overrides[name] = value
    if getattr(args, "demo", False):
        overrides["demo"] = True
    return Settings(**overrides)


def _demo_key(settings: Settings, db) -> str:
    from server.auth import create_key, hash_key

    if settings.bootstrap_key:
        return settings.bootstrap_key.get_secret_value()
    path = settings.data_dir / "demo.key"
    if path.exists():
        key = path.read_text().strip()
        with db.connect() as conn:
            if conn.execute("SELECT 1 FROM api_keys WHERE key_hash = ? AND revoked_at IS NULL",
                            (hash_key(key),)).fetchone():
                return key
    with db.transaction() as conn:
        key, _ = create_key(conn, "admin", label="demo viewer")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key + "\n")
    return key


def _ensure_demo_map(settings: Settings, db) -> str:
    from server.ingest import create_map_from_file
    from server.scratch import scratch_dir
    from workers.democity import CityParams, generate_city
    from workers.io.writers import write_point_cloud

    with db.connect() as conn:
        row = conn.execute("SELECT id FROM maps WHERE name = ? ORDER BY created_at LIMIT 1", (DEMO_NAME,)).fetchone()
        if row:
            return row["id"]
    bar = Bar("demo city")
    city = generate_city(CityParams(seed=settings.demo_seed, points=settings.demo_points), progress=bar.fraction("demo city"))
    bar.close()
    with tempfile.TemporaryDirectory(dir=scratch_dir(settings)) as tmp:
        path = Path(tmp) / "demo-city.npy"
        write_point_cloud(path, city.xyz, city.rgb)
        created = create_map_from_file(settings, db, path, path.name, DEMO_NAME, "m", sigma_m=city.truth["sigma_m"])
    print(f"demo city queued: map {created.map_id}, job {created.job_id}", flush=True)
    return created.map_id


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app
    from server.db import Database
    from server.protocol import PROTOCOL

    settings = _settings(args)
    http = PROTOCOL if args.http == "tiles" else "httptools"
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    db = Database(settings.db_path)
    db.migrate()
    base = f"http://{settings.host}:{settings.port}"
    if settings.demo:
        map_id = _ensure_demo_map(settings, db)
        if settings.demo_sensors:
            from server.demo import ensure_demo_sensors

            added = ensure_demo_sensors(db, map_id)
            if added:
                print(f"demo sensors registered on map {map_id}: {', '.join(added)} (plan a tour in the Tours panel)",
                      flush=True)
        key = _demo_key(settings, db)
        print(f"navtiles {VERSION}: open the viewer at {base}/?token={key}", flush=True)
    else:
        print(f"navtiles {VERSION}: serving on {base}/ (create a key with `navtiles keys create --role admin`)", flush=True)
    if args.processes <= 1:
        uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="warning",
                    access_log=False, timeout_graceful_shutdown=5, http=http)
        return 0
    # several HTTP processes (uvicorn workers, each building its app from the environment) on one
    # socket; the embedded job workers run once, here in the supervising process
    from server.jobs import WorkerPool

    os.environ.update({"NAVTILES_DATA_DIR": str(settings.data_dir.resolve()), "NAVTILES_WORKERS": "0"})
    settings.tmp_dir.mkdir(parents=True, exist_ok=True)
    pool = WorkerPool(settings, db, settings.workers)
    pool.start()
    try:
        uvicorn.run("server.app:create_app", factory=True, workers=args.processes, host=settings.host,
                    port=settings.port, log_level="warning", access_log=False, timeout_graceful_shutdown=5,
                    http=http)
    finally:
        pool.stop()
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    from server.db import Database
    from server.jobs import WorkerPool

    settings = _settings(args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    db = Database(settings.db_path)
    db.migrate()
    pool = WorkerPool(settings, db, max(1, settings.workers))
    signal.signal(signal.SIGTERM, lambda *_: pool.request_stop())
    print(f"navtiles worker on {settings.db_path} with {len(pool.runners)} thread(s)", flush=True)
    try:
        pool.run_forever()
    except KeyboardInterrupt:
        pass
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    from workers.ingest import Limits, prepare_cloud
    from workers.io import read_point_cloud
    from workers.pipeline import BuildParams, build_map, build_nav_stage, save_cloud

    out = Path(args.out)
    t0 = time.perf_counter()
    bar = Bar("read", enabled=not args.json)
    cloud = read_point_cloud(Path(args.input), max_points=Limits().max_points, progress=bar.fraction("read"))
    local = prepare_cloud(cloud, args.units)
    t_read = time.perf_counter() - t0
    save_cloud(local, out)
    params = BuildParams(sigma_m=args.sigma, processes=args.processes)
    result = build_map(out, bar, params)
    nav = None if args.no_cells else build_nav_stage(out, bar, params)
    bar.close()
    elapsed = time.perf_counter() - t0
    report = {
        "input": str(args.input), "out": str(out), "points": result.points, "dropped_points": local.dropped,
        "units": local.units, "origin": list(local.origin), "planes": result.planes,
        "points_on_planes": result.points_on_planes, "tiles": result.tiles,
        "tileset_bytes": result.tileset_bytes, "timings_s": result.timings, "faces": result.faces,
        "storage": result.storage, "cells": None if nav is None else nav["cells"], "nav": nav,
        "read_s": round(t_read, 3), "total_s": round(elapsed, 3),
        "points_per_s": round(result.points / elapsed),
        "tileset": str(out / "tiles" / "tileset.json"),
    }
    if args.json:
        print(json.dumps(report))
        return 0
    storage = report.pop("storage")
    for k, v in report.items():
        print(f"{k:>16}: {v}")
    if args.report:
        print(storage_table(storage))
    return 0


def storage_table(storage: dict) -> str:
    """The storage report as a table: the cloud against each LOD's meshes (the dissertation's Table 5.1)."""
    rows = [("", "points/vertices", "faces", "bytes", "gzip bytes", "reduction", "max Hausdorff m"),
            ("cloud", storage["cloud"]["points"], "", storage["cloud"]["bytes"], "", "", "")]
    for lod in LOD_LEVELS:
        x = storage["lods"][lod]
        rows.append((lod, x["vertices"], x["faces"], x["bytes"], x["gzip_bytes"], f"{x['reduction']}x",
                     x["max_hausdorff_m"]))
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(str(v).rjust(w) for v, w in zip(r, widths, strict=True)) for r in rows)


def cmd_demo_city(args: argparse.Namespace) -> int:
    from workers.democity import CityParams, write_demo_city

    bar = Bar("demo city", enabled=not args.json)
    summary = write_demo_city(Path(args.out), CityParams(seed=args.seed, points=args.points), progress=bar.fraction("demo city"))
    bar.close()
    print(json.dumps(summary, default=str) if args.json else "\n".join(f"{k:>10}: {v}" for k, v in summary.items()))
    return 0


def cmd_keys_create(args: argparse.Namespace) -> int:
    from server.auth import create_key
    from server.db import Database

    settings = _settings(args)
    db = Database(settings.db_path)
    db.migrate()
    with db.transaction() as conn:
        key, identity = create_key(conn, args.role, sensor_ids=args.sensor, label=args.label)
    if args.json:
        print(json.dumps({"key": key, **identity.model_dump()}))
    else:
        print(key)
    return 0


def cmd_keys_revoke(args: argparse.Namespace) -> int:
    from server.auth import revoke_key
    from server.db import Database

    db = Database(_settings(args).db_path)
    db.migrate()
    with db.transaction() as conn:
        key_id, was_active = revoke_key(conn, args.key)
    if args.json:
        print(json.dumps({"id": key_id, "revoked": True, "was_active": was_active}))
    else:
        print(f"{key_id} revoked" if was_active else f"{key_id} was already revoked")
    return 0


def cmd_keys_list(args: argparse.Namespace) -> int:
    from server.auth import list_keys
    from server.db import Database

    db = Database(_settings(args).db_path)
    db.migrate()
    with db.connect() as conn:
        keys = list_keys(conn)
    if args.json:
        print(json.dumps({"keys": keys}))
        return 0
    for k in keys:
        state = f"revoked {k['revoked_at']}" if k["revoked_at"] else "active"
        sensors = f" sensors={','.join(k['sensor_ids'])}" if k["sensor_ids"] else ""
        label = f" label={k['label']!r}" if k["label"] else ""
        print(f"{k['id']}  {k['role']:<8} {state}  created {k['created_at']}{sensors}{label}")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from server.inspector import resolve_map_dir, serve

    map_dir = resolve_map_dir(args.map, _settings(args).maps_dir)
    return serve(map_dir, args.host, args.port, announce=lambda line: print(line, flush=True))


def cmd_report_stream(args: argparse.Namespace) -> int:
    from workers.stream_report import write_stream_report

    bar = Bar("stream report", enabled=not args.json)
    summary = write_stream_report(Path(args.map_dir), Path(args.out), speed_mps=args.speed,
                                  progress=bar.fraction("stream report"), lookahead_s=args.lookahead)
    bar.close()
    if args.json:
        print(json.dumps(summary))
        return 0
    print((Path(args.out) / "table_5_2.md").read_text(), end="")
    for path in summary["figures"]:
        print(f"figure: {path}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    script = REPO / "bench" / f"{args.name}.py"
    if not script.is_file():
        names = sorted(p.stem for p in (REPO / "bench").glob("*.py") if not p.stem.startswith("_"))
        print(f"no benchmark {args.name!r}; choose one of: {', '.join(names) or '(none found)'}", file=sys.stderr)
        return 2
    cmd = [sys.executable, str(script)] + (["--json"] if args.json else []) + args.rest
    return subprocess.call(cmd, cwd=REPO)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navtiles", description=__doc__)
    p.add_argument("--version", action="version", version=f"navtiles {VERSION}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="run the HTTP API, the viewer and an embedded worker pool")
    s.add_argument("--host")
    s.add_argument("--port", type=int)
    s.add_argument("--data-dir", type=Path)
    s.add_argument("--workers", type=int, help="embedded worker threads (0: leave jobs to `navtiles worker`)")
    s.add_argument("--processes", type=int, default=1,
                   help="HTTP server processes sharing the port (the embedded worker threads run once, in the parent)")
    s.add_argument("--http", choices=["tiles", "httptools"], default="tiles",
                   help="HTTP/1.1 protocol: uvicorn's httptools answering tile GETs in its parser callback "
                        "(server/protocol.py; default), or uvicorn's httptools as it is")
    s.add_argument("--demo", action="store_true", help="ingest the demo city on first start and print a login URL")
    s.set_defaults(func=cmd_serve)

    w = sub.add_parser("worker", help="claim and run jobs from the data directory's database")
    w.add_argument("--data-dir", type=Path)
    w.add_argument("--workers", type=int, help="threads in this process")
    w.set_defaults(func=cmd_worker)

    b = sub.add_parser("build", help="build a map's artefacts from a point cloud file, without a server")
    b.add_argument("input")
    b.add_argument("--out", required=True)
    b.add_argument("--units", choices=["m", "ft", "us-ft"])
    b.add_argument("--sigma", type=float, default=0.05, help="sensor noise along normals, m (planes take 4 sigma)")
    b.add_argument("--report", action="store_true", help="print the storage report (default output)")
    b.add_argument("--no-cells", action="store_true", help="skip the navigation cells, PVS and LOD stages")
    b.add_argument("--processes", type=int, default=2, help="worker processes of the PVS stage")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_build)

    d = sub.add_parser("demo-city", help="write the procedural training village and its ground truth")
    d.add_argument("--out", required=True)
    d.add_argument("--seed", type=int, default=7)
    d.add_argument("--points", type=int, default=1_000_000)
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_demo_city)

    k = sub.add_parser("keys", help="manage API keys")
    ksub = k.add_subparsers(dest="keys_command", required=True)
    kc = ksub.add_parser("create", help="print a new API key")
    kc.add_argument("--role", required=True, choices=["admin", "operator", "ingest"])
    kc.add_argument("--sensor", action="append", default=[], help="sensor id an ingest key may report for (repeatable)")
    kc.add_argument("--label")
    kc.add_argument("--data-dir", type=Path)
    kc.add_argument("--json", action="store_true")
    kc.set_defaults(func=cmd_keys_create)
    kr = ksub.add_parser("revoke", help="revoke a key at once (every process refuses it on its next request)")
    kr.add_argument("key", metavar="KEY_ID_OR_KEY", help="the key's id (keys list, keys create --json) or the key")
    kr.add_argument("--data-dir", type=Path)
    kr.add_argument("--json", action="store_true")
    kr.set_defaults(func=cmd_keys_revoke)
    kl = ksub.add_parser("list", help="list the stored keys (ids, roles, sensors; never the keys)")
    kl.add_argument("--data-dir", type=Path)
    kl.add_argument("--json", action="store_true")
    kl.set_defaults(func=cmd_keys_list)

    from workers.acoustic.cli import add_parser as add_acoustic_parser

    add_acoustic_parser(sub)

    i = sub.add_parser("inspect", help="show a built map's cloud, meshes, cells, PVS and LOD in a viser scene")
    i.add_argument("map", metavar="MAP_OR_BUILD_DIR", help="a `navtiles build --out` directory, or a map id")
    i.add_argument("--data-dir", type=Path, help="where map ids are looked up (maps live in DATA_DIR/maps/ID)")
    i.add_argument("--host", default="127.0.0.1")
    i.add_argument("--port", type=int, default=8080, help="0: any free port")
    i.set_defaults(func=cmd_inspect)

    rp = sub.add_parser("report", help="write a built map's reports (figures and tables)")
    rsub = rp.add_subparsers(dest="report_command", required=True)
    rs = rsub.add_parser("stream", help="bytes and bandwidth of streaming cell content along two paths "
                                        "(Figure 5.9, Table 5.2)")
    rs.add_argument("map_dir", help="a map directory built with its navigation stages (navtiles build --out)")
    rs.add_argument("--out", required=True, help="folder for the PNG figures and the JSON/Markdown tables")
    rs.add_argument("--speed", type=float, default=20.0, help="flight speed, m/s")
    rs.add_argument("--lookahead", type=float, default=2.0,
                    help="seconds ahead the 'client cache with lookahead' strategy covers (default 2)")
    rs.add_argument("--json", action="store_true")
    rs.set_defaults(func=cmd_report_stream)

    be = sub.add_parser("bench", help="run a benchmark of bench/ and print its JSON")
    be.add_argument("name")
    be.add_argument("--json", action="store_true")
    be.add_argument("rest", nargs=argparse.REMAINDER)
    be.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except NavtilesError as exc:
        print(f"navtiles: {exc.code}: {exc.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
