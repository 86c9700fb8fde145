"""Mission routes on the cell graph: planning time and how each objective trades against shortest.

1. A demo city (``--size`` 100 x 80 m, ``--points`` 100,000, seed 5) is built with every stage and
   the fast navigation parameters of the tests (1 m voxels, few PVS rays), unless ``--map-dir``
   names a built map with cell tiles (``navtiles build --out DIR``).
2. The cell graph is loaded with every objective's cell figures (``workers.routes.load_graph``).
3. ``--pairs`` (200) seeded random start/goal pairs, points inside random cells, are planned by
   every objective with A* (the aerial band). Reported: planning time per route (search, string
   pulling and stream plan; p50 / p95, ms), and per objective against ``shortest`` over the pairs
   both reach: extra length (%), bytes streamed saved (%), worst localizability (smallest
   eigenvalue of the plane information along the route) gained, least cell-to-surface distance
   gained (m).

    python bench/routes.py [--map-dir DIR] [--pairs 200] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from workers.routes import OBJECTIVES, RouteError, load_graph, plan_route  # noqa: E402

FAST_NAV = {"cells": {"voxel_m": 1.0, "clearance_m": 1.0, "max_aerial_cell_m": [12.0, 12.0, 12.0]},
            "pvs": {"uniform_rays": 512, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 1,
                    "coherence_passes": 1, "sample_edge_m": 8.0}}


def build(map_dir: Path, points: int, size: tuple[float, float]) -> float:
    from workers.democity import CityParams, generate_city
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.io.writers import write_point_cloud
    from workers.navmap import NavParams
    from workers.pipeline import BuildParams, build_map, build_nav_stage, save_cloud

    t0 = time.perf_counter()
    city = generate_city(CityParams(seed=5, points=points, size_m=size))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demo.npy"
        write_point_cloud(path, city.xyz, city.rgb)
        save_cloud(prepare_cloud(read_point_cloud(path), None), map_dir)
    params = BuildParams(sigma_m=city.truth["sigma_m"], nav_params=NavParams.from_json(FAST_NAV))
    build_map(map_dir, params=params)
    build_nav_stage(map_dir, params=params)
    return time.perf_counter() - t0


def pct(a: float, b: float) -> float:
    return round(100.0 * (a - b) / b, 2) if b else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map-dir", type=Path)
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--size", type=float, nargs=2, default=(100.0, 80.0))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        map_dir = args.map_dir or Path(tmp) / "map"
        if args.map_dir is None:
            out["build_s"] = round(build(map_dir, args.points, tuple(args.size)), 1)
        t0 = time.perf_counter()
        g, nav = load_graph(map_dir)
        out["graph_s"] = round(time.perf_counter() - t0, 3)
        out["cells"] = len(g)
        out["edges"] = int(sum(len(e) for e in g.edges) // 2)
        rng = np.random.default_rng(args.seed)
        times: dict[str, list[float]] = {o: [] for o in OBJECTIVES}
        rows = []
        unreachable = 0
        for _ in range(args.pairs):
            a, b = rng.choice(len(g), 2, replace=False)
            pa = g.lo[a] + (0.1 + 0.8 * rng.random(3)) * (g.hi[a] - g.lo[a])
            pb = g.lo[b] + (0.1 + 0.8 * rng.random(3)) * (g.hi[b] - g.lo[b])
            row = {}
            try:
                for obj in OBJECTIVES:
                    t = time.perf_counter()
                    r = plan_route(g, nav.cells, pa, pb, obj)
                    times[obj].append(time.perf_counter() - t)
                    row[obj] = r
            except RouteError:
                unreachable += 1
                continue
            rows.append(row)
        allt = np.concatenate([np.array(v) for v in times.values()]) * 1000
        out["routes"] = int(len(allt))
        out["unreachable_pairs"] = unreachable
        out["plan_ms"] = {"p50": round(float(np.percentile(allt, 50)), 2), "p95": round(float(np.percentile(allt, 95)), 2),
                          "max": round(float(allt.max()), 2)}
        out["plan_ms_by_objective"] = {o: {"p50": round(float(np.percentile(np.array(v) * 1000, 50)), 2),
                                           "p95": round(float(np.percentile(np.array(v) * 1000, 95)), 2)}
                                       for o, v in times.items() if v}
        trade = {}
        for obj in OBJECTIVES[1:]:
            ext = [pct(r[obj].length_m, r["shortest"].length_m) for r in rows]
            byt = [
                   (100.0 * (r["shortest"].stream["total_bytes"] - r[obj].stream["total_bytes"])
                    / r["shortest"].stream["total_bytes"]) for r in rows]
            loc = [r[obj].figures["worst_min_eigen"] - r["shortest"].figures["worst_min_eigen"] for r in rows]
            saf = [r[obj].figures["least_cell_surface_m"] - r["shortest"].figures["least_cell_surface_m"] for r in rows]
            trade[obj] = {"extra_length_pct_mean": round(float(np.mean(ext)), 2),
                          "extra_length_pct_p95": round(float(np.percentile(ext, 95)), 2),
                          "bytes_saved_pct_mean": round(float(np.mean(byt)), 2),
                          "worst_min_eigen_gain_mean": round(float(np.mean(loc)), 4),
                          "routes_more_localizable": int(sum(x > 1e-9 for x in loc)),
                          "least_surface_gain_m_mean": round(float(np.mean(saf)), 3),
                          "routes_safer": int(sum(x > 1e-9 for x in saf))}
        out["vs_shortest"] = trade
        out["shortest_length_m_mean"] = round(float(np.mean([r["shortest"].length_m for r in rows])), 2)
        out["shortest_bytes_mean"] = round(float(np.mean([r["shortest"].stream["total_bytes"] for r in rows])), 1)
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
