"""Events as Cursor-on-Target: how fast pages of events become CoT XML, and what the push to a TAK
receiver costs report ingest.

Prints one JSON object: CoT events per second for a page of 1000 WGS 84 events and for 1000
map-local events of an EPSG:28992 map (placed through pyproj), the mean size of one event; and the
latency of ``POST /api/reports`` batches of 100 (in-process app, sqlite synchronous=FULL) with no
push, with a UDP push to a live receiver (which also counts what arrived), and with a TCP push to
a receiver that is not there.

    python bench/tak.py [--json] [--repeat 5] [--batches 40]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fastapi.testclient import TestClient  # noqa: E402

from server.app import create_app  # noqa: E402
from server.db import Database, utcnow  # noqa: E402
from server.events import EventFilter, query_events  # noqa: E402
from server.events.cot import CotConfig, cot_frames  # noqa: E402
from server.settings import Settings  # noqa: E402
from workers.geo import georef_for  # noqa: E402

KEY = "nt_bench_bootstrap_key_000000000000"
H = {"Authorization": f"Bearer {KEY}"}
T0 = datetime(2024, 5, 1, 12, tzinfo=UTC)


def app_settings(data_dir: Path, **kw) -> Settings:
    return Settings(data_dir=data_dir, bootstrap_key=KEY, workers=0, rate_reports_per_s=0, **kw)


def world(c: TestClient, settings: Settings) -> None:
    db = Database(settings.db_path)
    with db.transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points, georef) VALUES ('map_geo', 'm', 'ready', ?, 'las', 1, 'm', 1.0, '[0,0,0]', "
            "'{\"min\":[0,0,0],\"max\":[100,100,30]}', 1, ?)",
            (utcnow(), json.dumps(georef_for("EPSG:28992", (84_000.0, 447_000.0, 0.0), 1.0).to_json())))
    c.post("/api/sensors", headers=H, json={"id": "g1", "kind": "acoustic+radiation",
                                            "position": {"lat": 52.01, "lon": 4.357, "alt": 45.0}})
    c.post("/api/sensors", headers=H, json={"id": "d1", "kind": "acoustic+radiation", "map_id": "map_geo",
                                            "position": {"x": 10.0, "y": -5.0, "z": 2.0}})


def batch(prefix: str, k: int, sensor: str, n: int = 100, local: bool = False) -> dict:
    reports = []
    for i in range(n):
        r = {"id": f"{prefix}-{k}-{i}", "sensor_id": sensor, "time": (T0 + timedelta(seconds=k, milliseconds=i))
             .isoformat().replace("+00:00", "Z"), "type": "acoustic_event", "label": "siren", "confidence": 0.9}
        if local:
            r["position"] = {"x": float(i), "y": float(k % 50), "z": 1.5}
        reports.append(r)
    return {"reports": reports}


def conversion(repeat: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        settings = app_settings(Path(tmp))
        with TestClient(create_app(settings)) as c:
            world(c, settings)
            for k in range(10):
                assert c.post("/api/reports", headers=H, json=batch("g", k, "g1")).status_code == 200
                assert c.post("/api/reports", headers=H, json=batch("d", k, "d1", local=True)).status_code == 200
            out = {}
            with Database(settings.db_path).connect() as conn:
                for name, sensor in (("wgs84", "g1"), ("map_local", "d1")):
                    events, _ = query_events(conn, EventFilter(sensor_ids=(sensor,)), limit=1000)
                    best = float("inf")
                    for _ in range(repeat):
                        t0 = time.perf_counter()
                        frames, left_out = cot_frames(conn, events, CotConfig())
                        best = min(best, time.perf_counter() - t0)
                    assert len(frames) == 1000 and left_out == 0
                    out[f"cot_events_per_s_{name}"] = round(len(frames) / best)
                    out[f"event_bytes_{name}"] = round(statistics.mean(len(f.xml.encode()) for f in frames))
            return out


def ingest(batches: int, **kw) -> tuple[dict, Settings]:
    with tempfile.TemporaryDirectory() as tmp:
        settings = app_settings(Path(tmp), **kw)
        app = create_app(settings)
        with TestClient(app) as c:
            world(c, settings)
            lat = []
            for k in range(batches):
                body = batch("x", k, "g1")
                t0 = time.perf_counter()
                assert c.post("/api/reports", headers=H, json=body).status_code == 200
                lat.append(time.perf_counter() - t0)
            stats = getattr(app.state, "tak_pusher", None)
            stats = stats.stats if stats is not None else None
            if stats is not None:  # let the pusher drain before the app stops
                deadline = time.monotonic() + 10
                while stats.events < batches * 100 and time.monotonic() < deadline:
                    time.sleep(0.02)
        lat.sort()
        return {"batch_ms_p50": round(1000 * lat[len(lat) // 2], 2), "batch_ms_max": round(1000 * lat[-1], 2),
                **({"pushed": stats.events, "sent": stats.sent} if stats is not None else {})}, settings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--batches", type=int, default=40)
    args = ap.parse_args()
    doc: dict = {"conversion": conversion(args.repeat)}
    doc["ingest_no_push"], _ = ingest(args.batches)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    received = [0]

    def drain() -> None:
        rx.settimeout(3.0)
        try:
            while True:
                rx.recv(65536)
                received[0] += 1
        except OSError:
            return

    t = threading.Thread(target=drain, daemon=True)
    t.start()
    doc["ingest_udp_push"], _ = ingest(args.batches, tak_url=f"udp://127.0.0.1:{rx.getsockname()[1]}")
    t.join()
    rx.close()
    doc["ingest_udp_push"]["received"] = received[0]
    doc["ingest_tcp_push_absent_receiver"], _ = ingest(args.batches, tak_url=f"tcp://127.0.0.1:{free_port()}")
    if args.json:
        print(json.dumps(doc))
    else:
        print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
