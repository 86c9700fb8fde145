"""``navtiles serve`` (the HTTP API, the viewer and an embedded worker pool) and ``navtiles worker``
(a worker pool on its own)."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import tempfile
from pathlib import Path

from server.cli.base import Bar, settings_from
from server.settings import Settings
from server.version import VERSION

DEMO_NAME = "Demo city"
#: seconds an HTTP process of ``--processes N`` may take to answer the supervisor's health ping
#: before it is killed and replaced. uvicorn's default (5 s) kills a process that is only starved of
#: CPU on a busy machine, and with it every connection it holds: its clients see the connection
#: closed without an answer. A process that is really hung is still replaced, later.
HEALTHCHECK_TIMEOUT_S = 60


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
    from workers.democity import CRS, CityParams, generate_city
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
        created = create_map_from_file(settings, db, path, path.name, DEMO_NAME, "m", sigma_m=city.truth["sigma_m"],
                                       crs=CRS)  # the city's absolute frame: UTM 18N, Pennsylvania
    print(f"demo city queued: map {created.map_id}, job {created.job_id}", flush=True)
    return created.map_id


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app
    from server.db import open_database
    from server.protocol import PROTOCOL

    settings = settings_from(args)
    http = PROTOCOL if args.http == "tiles" else "httptools"
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    db = open_database(settings)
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
        if settings.demo_update and settings.nav:
            import threading

            from server.demo import run_demo_updater

            threading.Thread(target=run_demo_updater, args=(settings, db, map_id, threading.Event()),
                             name="demo-updater", daemon=True).start()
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
                    http=http, timeout_worker_healthcheck=HEALTHCHECK_TIMEOUT_S)
    finally:
        pool.stop()
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    from server.db import open_database
    from server.jobs import WorkerPool

    settings = settings_from(args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    db = open_database(settings)
    db.migrate()
    pool = WorkerPool(settings, db, max(1, settings.workers))
    signal.signal(signal.SIGTERM, lambda *_: pool.request_stop())
    print(f"navtiles worker on {db.path} with {len(pool.runners)} thread(s)", flush=True)
    try:
        pool.run_forever()
    except KeyboardInterrupt:
        pass
    return 0


def add_parsers(sub) -> None:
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
