"""Mission routes on the cell graph: planning time and how each objective trades against shortest.

1. A demo city (``--size`` 100 x 80 m, ``--points`` 100,000, seed 5) is built with every stage and
   the fast navigation parameters of the tests (1 m voxels, few PVS rays), unless ``--map-dir``
   names a built map with cell tiles (``navtiles build --out DIR``).
2. The cell graph is loaded with every objective's cell figures (``workers.routes.load_graph``).
3. ``--pairs`` (200) seeded random start/goal pairs, points inside random cells, are planned by
   every objective with A* (the aerial band). Reported: planning time per route, wall and process
   (CPU) time (p50 / p95 / max, ms), the process time split into search, string pulling, stream
   plan and figures (the clearance check along the polyline), and per objective against
   ``shortest`` over the pairs both reach: extra length (%), bytes streamed saved (%), worst
   localizability (smallest eigenvalue of the plane information along the route) gained, least
   cell-to-surface distance gained (m).
4. The Delft mesh (``testarea.obj``, when present): a ``--delft-crop`` (100 x 80 m) window of it
   around its centre, its cells and PVS built once by ``workers.navmap.build_nav`` with the same
   fast parameters (planes: the triangles of one object on one plane, normals within ~3 degrees and
   offsets within 0.25 m), the same pairs and figures. A bare mesh has no cell content, so there
   are no stream plans and no ``least_data`` there.
5. ``--baseline-ref REF`` (a git revision): that revision's ``workers/routes.py`` plans the same
   pairs on the same graphs in the same process, interleaved route by route, and the speed-up of
   each timing is reported (``baseline``), after checking both agree on every route's cells'
   cost and length.

    python bench/routes.py [--map-dir DIR] [--pairs 200] [--baseline-ref REF] [--json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from workers.routes import OBJECTIVES, RouteError, load_graph, nav_graph, plan_route  # noqa: E402

DELFT = ROOT.parent / "shared" / "data" / "realworld" / "testarea.obj"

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


def delft_nav(crop: tuple[float, float]):
    """The NavMap of a crop x crop window around the Delft mesh's centre (cells, PVS, LOD)."""
    from workers.executor import LocalExecutor
    from workers.io.obj import read_obj
    from workers.navmap import NavParams, build_nav

    m = read_obj(DELFT)
    tri = m.triangles - m.vertices.min(axis=0)
    c = tri.mean(axis=1)
    mid = 0.5 * (c.min(axis=0) + c.max(axis=0))
    keep = (np.abs(c[:, 0] - mid[0]) <= crop[0] / 2) & (np.abs(c[:, 1] - mid[1]) <= crop[1] / 2)
    tri = tri[keep] - np.array([mid[0] - crop[0] / 2, mid[1] - crop[1] / 2, 0.0])
    obj = np.asarray(m.objects)[keep]
    # planes: one object's triangles on one plane (sign-free normal to 1/20, offset to 0.25 m)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = n / np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]
    flip = (n[:, 2] < 0) | ((n[:, 2] == 0) & (n[:, 1] < 0)) | ((n[:, 2] == 0) & (n[:, 1] == 0) & (n[:, 0] < 0))
    n[flip] *= -1
    off = (n * tri.mean(axis=1)).sum(axis=1)
    key = np.column_stack([np.unique(obj, return_inverse=True)[1], np.round(n * 20), np.round(off * 4)])
    feature = np.unique(key, axis=0, return_inverse=True)[1].astype(np.int32).ravel()
    with LocalExecutor(2) as ex:
        nav = build_nav(tri, feature, None, NavParams.from_json(FAST_NAV), ex)
    return nav


def load_baseline(ref: str):
    """The module ``workers/routes.py`` of git revision ``ref``."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:workers/routes.py"], check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "routes_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("routes_baseline", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["routes_baseline"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def pct(a: float, b: float) -> float:
    return round(100.0 * (a - b) / b, 2) if b else 0.0


def streamed(route) -> int:
    """The bytes a route's stream plan streams."""
    assert route.stream is not None
    return int(route.stream["total_bytes"])


def stats_ms(v) -> dict:
    a = np.asarray(v, float) * 1000
    return {"p50": round(float(np.percentile(a, 50)), 2), "p95": round(float(np.percentile(a, 95)), 2),
            "max": round(float(a.max()), 2)}


def run_routes(g, nav, pairs: int, seed: int, baseline=None) -> dict:
    """Plan ``pairs`` seeded pairs by every objective; timings, split and the trade-off table."""
    objectives = [o for o in OBJECTIVES if o != "least_data" or g.sizes is not None]
    rng = np.random.default_rng(seed)
    wall: dict[str, list[float]] = {o: [] for o in objectives}
    cpu: dict[str, list[float]] = {o: [] for o in objectives}
    base_wall: list[float] = []
    base_cpu: list[float] = []
    split: dict[str, float] = {}
    rows = []
    unreachable = 0
    worst_len = 0.0
    for _ in range(pairs):
        a, b = rng.choice(len(g), 2, replace=False)
        pa = g.lo[a] + (0.1 + 0.8 * rng.random(3)) * (g.hi[a] - g.lo[a])
        pb = g.lo[b] + (0.1 + 0.8 * rng.random(3)) * (g.hi[b] - g.lo[b])
        row = {}
        try:
            for obj in objectives:
                t, c = time.perf_counter(), time.process_time()
                r = plan_route(g, nav.cells, pa, pb, obj, timings=split)
                cpu[obj].append(time.process_time() - c)
                wall[obj].append(time.perf_counter() - t)
                row[obj] = r
                if baseline is not None:
                    t, c = time.perf_counter(), time.process_time()
                    rb = baseline.plan_route(g, nav.cells, pa, pb, obj)
                    base_cpu.append(time.process_time() - c)
                    base_wall.append(time.perf_counter() - t)
                    if abs(rb.cost - r.cost) > 1e-9 * max(1.0, abs(r.cost)):
                        raise AssertionError(f"baseline and current costs differ: {rb.cost} {r.cost}")
                    worst_len = max(worst_len, abs(rb.length_m - r.length_m))
        except RouteError:
            unreachable += 1
            continue
        rows.append(row)
    allw = np.concatenate([np.array(v) for v in wall.values()])
    allc = np.concatenate([np.array(v) for v in cpu.values()])
    tot = float(sum(split.values()))
    out: dict = {"routes": int(len(allw)), "unreachable_pairs": unreachable,
                 "plan_ms": stats_ms(allw), "plan_cpu_ms": stats_ms(allc),
                 "plan_cpu_split_ms_mean": {k: round(1000 * v / len(allc), 3) for k, v in split.items()},
                 "plan_cpu_split_share": {k: round(v / tot, 3) for k, v in split.items()} if tot else {},
                 "plan_ms_by_objective": {o: {"wall": stats_ms(wall[o]), "cpu": stats_ms(cpu[o])}
                                          for o in objectives if wall[o]}}
    if baseline is not None:
        bw, bc = stats_ms(base_wall), stats_ms(base_cpu)
        nw, nc = out["plan_ms"], out["plan_cpu_ms"]
        out["baseline"] = {"plan_ms": bw, "plan_cpu_ms": bc,
                           "speedup_wall": {k: round(bw[k] / nw[k], 2) for k in bw},
                           "speedup_cpu": {k: round(bc[k] / nc[k], 2) for k in bc},
                           "speedup_cpu_mean": round(float(np.mean(base_cpu) / np.mean(allc)), 2),
                           "worst_length_difference_m": float(worst_len)}
    trade = {}
    for obj in objectives[1:]:
        ext = [pct(r[obj].length_m, r["shortest"].length_m) for r in rows]
        loc = [r[obj].figures["worst_min_eigen"] - r["shortest"].figures["worst_min_eigen"] for r in rows]
        saf = [r[obj].figures["least_cell_surface_m"] - r["shortest"].figures["least_cell_surface_m"] for r in rows]
        tr: dict = {"extra_length_pct_mean": round(float(np.mean(ext)), 2),
                    "extra_length_pct_p95": round(float(np.percentile(ext, 95)), 2),
                    "worst_min_eigen_gain_mean": round(float(np.mean(loc)), 4),
                    "routes_more_localizable": int(sum(x > 1e-9 for x in loc)),
                    "least_surface_gain_m_mean": round(float(np.mean(saf)), 3),
                    "routes_safer": int(sum(x > 1e-9 for x in saf))}
        if g.sizes is not None:
            byt = [100.0 * (streamed(r["shortest"]) - streamed(r[obj])) / streamed(r["shortest"]) for r in rows]
            tr["bytes_saved_pct_mean"] = round(float(np.mean(byt)), 2)
        trade[obj] = tr
    out["vs_shortest"] = trade
    out["shortest_length_m_mean"] = round(float(np.mean([r["shortest"].length_m for r in rows])), 2)
    if g.sizes is not None:
        out["shortest_bytes_mean"] = round(float(np.mean([streamed(r["shortest"]) for r in rows])), 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map-dir", type=Path)
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--size", type=float, nargs=2, default=(100.0, 80.0))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--delft-crop", type=float, nargs=2, default=(100.0, 80.0))
    ap.add_argument("--no-delft", action="store_true")
    ap.add_argument("--baseline-ref", help="git revision whose workers/routes.py is timed on the same pairs")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    baseline = load_baseline(args.baseline_ref) if args.baseline_ref else None
    out: dict = {"bench": "routes", "goals": {"demo_city_plan_ms_p95": 50.0}}
    if baseline is not None:
        out["baseline_ref"] = args.baseline_ref
    with tempfile.TemporaryDirectory() as tmp:
        map_dir = args.map_dir or Path(tmp) / "map"
        demo: dict = {}
        if args.map_dir is None:
            demo["build_s"] = round(build(map_dir, args.points, tuple(args.size)), 1)
        t0 = time.perf_counter()
        g, nav = load_graph(map_dir)
        demo["graph_s"] = round(time.perf_counter() - t0, 3)
        demo["cells"] = len(g)
        demo["edges"] = int(sum(len(e) for e in g.edges) // 2)
        demo.update(run_routes(g, nav, args.pairs, args.seed, baseline))
        out["demo_city"] = demo
    if not args.no_delft and DELFT.is_file():
        d: dict = {"crop_m": list(args.delft_crop)}
        t0 = time.perf_counter()
        nav = delft_nav(tuple(args.delft_crop))
        d["build_s"] = round(time.perf_counter() - t0, 1)
        d["triangles"] = int(len(nav.tri))
        g = nav_graph(nav, None, float(FAST_NAV["cells"]["clearance_m"]))  # type: ignore[index]
        d["cells"] = len(g)
        d["edges"] = int(sum(len(e) for e in g.edges) // 2)
        d.update(run_routes(g, nav, args.pairs, args.seed, baseline))
        out["delft_testarea"] = d
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
