"""Streaming cell content: bytes and bandwidth along the report's two paths.

1. The demo city (default ``CityParams``: 170 m x 120 m, 1 M points) is built with every stage and
   the navigation stages' default parameters (several minutes on 2 cores), unless ``--map-dir``
   names a built map (``navtiles build --out DIR``); a ``--map-dir`` without cell tiles is built there.
2. ``workers.stream_report.stream_report`` prices the roof-top and ground paths at 20 m/s (gzip
   bytes as served): whole map up front, full PVS per cell, deltas at fine, coarse and automatic
   LOD, upgrade deltas at automatic LOD, and a client cache at fine and automatic LOD, also with a 2 s
   lookahead. Reported per way of sending deltas at automatic LOD (exact, upgrade, cached, lookahead): the reductions against full PVS
   per cell (goal 5x) and against deltas at fine LOD (goal 3x), and the mean bandwidths next to the
   dissertation's 51 kB/s and 24 kB/s.

Tile serving speed (navtiles against nginx on the same files) is bench/tiles_serving.py.

    python bench/stream.py [--map-dir DIR] [--points 1000000] [--size 170 120] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import map_dir_or_scratch  # noqa: E402
from workers.celltiles import content_dir, has_cell_tiles, load_cell_content  # noqa: E402
from workers.stream_report import stream_report  # noqa: E402

DISSERTATION_KBPS = (51.0, 24.0)


def build_demo(map_dir: Path, points: int, size_m: tuple[float, float] | None = None) -> dict:
    """Generate the demo city (default size, or ``size_m``) and run every stage into ``map_dir``; returns timings."""
    from workers.democity import CityParams, generate_city
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.io.writers import write_point_cloud
    from workers.pipeline import BuildParams, build_map, build_nav_stage, save_cloud

    t0 = time.perf_counter()
    city = generate_city(CityParams(points=points) if size_m is None else CityParams(points=points, size_m=size_m))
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


# --------------------------------------------------------------------------- main


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 2) if b else None


AUTO_STRATEGIES = {"exact": "delta_auto", "upgrade": "upgrade_auto", "cached": "cached_auto",
                   "lookahead": "lookahead_auto"}


def summary(doc: dict) -> dict:
    """Per path: totals, bandwidths and the two goals for each way of sending deltas at automatic LOD
    (exact deltas, upgrade deltas, client cache): at least 5x fewer bytes than the full PVS per cell,
    and at least 3x fewer than the deltas at fine LOD (also given like for like: the cache at fine)."""
    rows = {(r["path"], r["strategy"]): r for r in doc["rows"]}
    out = {}
    for path in doc["paths"]:
        r = {s: rows[(path, s)] for s in doc["strategies"]}
        full, fine = r["full_pvs"]["total_bytes"], r["delta_fine"]["total_bytes"]
        ratios = {mode: {"full_pvs_over_auto": _ratio(full, r[s]["total_bytes"]),
                         "full_pvs_over_auto_in_flight": _ratio(r["full_pvs"]["in_flight_bytes"],
                                                                r[s]["in_flight_bytes"]),
                         "delta_fine_over_auto": _ratio(fine, r[s]["total_bytes"]),
                         "mean_kBps": round(r[s]["mean_bandwidth_bps"] / 1e3, 1)}
                  for mode, s in AUTO_STRATEGIES.items()}
        ratios["cached"]["cached_fine_over_cached_auto"] = _ratio(r["cached_fine"]["total_bytes"],
                                                                  r["cached_auto"]["total_bytes"])
        out[path] = {
            "length_m": doc["paths"][path]["length_m"], "cells": doc["paths"][path]["cells"],
            "outside_m": doc["paths"][path]["outside_m"],
            "total_bytes": {s: x["total_bytes"] for s, x in r.items()},
            "mean_kBps": {s: round(x["mean_bandwidth_bps"] / 1e3, 1) for s, x in r.items()},
            "peak_kBps_1s": {s: round(x["peak_bandwidth_1s_bps"] / 1e3, 1) for s, x in r.items()},
            "auto": ratios,
            "full_pvs_fine_over_delta_fine": _ratio(r["full_pvs_fine"]["total_bytes"], fine),
            "full_pvs_fine_over_full_pvs": _ratio(r["full_pvs_fine"]["total_bytes"], full),
            "delta_fine_over_delta_coarse": _ratio(fine, r["delta_coarse"]["total_bytes"]),
            "whole_map_fine_bytes": r["whole_map"]["total_bytes"],
            "goals": {mode: {"delta_vs_full_pvs_5x": x["full_pvs_over_auto"] >= 5,
                             "auto_vs_fine_3x": x["delta_fine_over_auto"] >= 3}
                      for mode, x in ratios.items()},
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map-dir", type=Path, help="a built map (reused), or where to build the demo city")
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--size", type=float, nargs=2, metavar=("X_M", "Y_M"),
                    help="site size of the generated city (default 170 120); scale --points with the area")
    ap.add_argument("--speed", type=float, default=20.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result: dict = {"bench": "stream", "speed_mps": args.speed, "dissertation_mean_kBps": list(DISSERTATION_KBPS)}
    with map_dir_or_scratch(args.map_dir, "demo") as map_dir:
        if not has_cell_tiles(map_dir):
            result["build"] = build_demo(map_dir, args.points, None if args.size is None else tuple(args.size))
        else:
            result["build"] = {"reused": str(map_dir)}
        t0 = time.perf_counter()
        doc = stream_report(map_dir, args.speed)
        result["report_s"] = round(time.perf_counter() - t0, 2)
        index = load_cell_content(content_dir(map_dir))
        result["content"] = index.totals
        result["paths"] = summary(doc)
        result["table"] = doc["rows"]
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
