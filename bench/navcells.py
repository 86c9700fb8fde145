"""Navigation cells, PVS and LOD: speed and conservativeness on the demo city and the Delft city mesh.

Per scene:
- ``cells``: the decomposition (best of 3 wall times), cell counts per kind.
- ``pvs``: every cell's PVS through a 2-process local executor: wall time, cells/s, rays/s, and
  the triangles the dilation added (``--pvs-cells N`` takes a random N of the cells instead; the
  Delft mesh defaults to 600 of its 22 k cells, so the bench stays in minutes).
- ``lod``: L(φ,d) maxima for every (cell, PVS triangle) pair: time and evaluations/s.
- ``recall``: for ``--sample`` random cells, a dense reference casts ``--ref-factor`` times the
  cell's own PVS rays from uniform points inside the cell in uniform directions; reported per
  cell and summarised: ray recall (share of reference hits on PVS triangles), triangle recall
  (share of reference-hit triangles in the PVS) and overestimate (PVS area / reference-visible
  area). ``naive`` is the same measure for from-point sampling: as many rays as the PVS cast, from
  8 random points inside the cell in uniform directions.
- ``scaling`` (demo city): PVS time for random subsets of the cells, so cost per cell can be read
  against the number of cells; scenes of different triangle counts show the growth with triangles.

    python bench/navcells.py [--points 1000000] [--sample 12] [--ref-factor 100] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from workers.evaluate import recall, reference_many  # noqa: E402
from workers.executor import LocalExecutor  # noqa: E402
from workers.lod import LodParams, l_max  # noqa: E402
from workers.navcells import CellParams, decompose  # noqa: E402
from workers.pvs import (  # noqa: E402
    PvsParams,
    as_triangles,
    compute_pvs_result,
    first_hits,
    scene_for,
    triangle_areas,
)

DELFT = ROOT.parent / "shared" / "data" / "realworld" / "testarea.obj"


def demo_city(points: int, seed: int = 7, size: tuple[float, float] = (170.0, 120.0)):
    from tests.data_gen import city_triangles

    return city_triangles(seed, points, size)


def delft():
    from workers.io.obj import read_obj

    m = read_obj(DELFT)
    tri = m.triangles - m.vertices.min(axis=0)
    return tri, m.objects, None


def naive_hits(lo, hi, tri, n_rays: int, seed: int, points: int = 8) -> np.ndarray:
    """(T,) hits of ``n_rays`` uniform-direction rays from ``points`` random points inside the box."""
    sc = scene_for(tri)
    rng = np.random.default_rng([seed, 31])
    p = lo + rng.random((points, 3)) * (hi - lo)
    o = np.repeat(p, -(-n_rays // points), axis=0)[:n_rays]
    d = rng.normal(size=(n_rays, 3))
    h = first_hits(sc.rays, o, d)
    return np.bincount(h[h >= 0], minlength=len(sc.tri))


def summary(rows: list[dict], key: str) -> dict:
    v = np.array([r[key] for r in rows])
    return {"min": round(float(v.min()), 6), "mean": round(float(v.mean()), 6), "max": round(float(v.max()), 6)}


def run_scene(name: str, tri, feature, xyz, cparams: CellParams, pparams: PvsParams, ex, sample: int,
              ref_factor: int, subsets: list[int] | None = None, pvs_cells: int = 0) -> dict:
    out: dict = {"scene": name, "triangles": int(len(tri))}
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        cells = decompose(tri, xyz, cparams)
        times.append(time.perf_counter() - t0)
    out["cells"] = {"count": len(cells), "s": round(min(times), 3),
                    "kinds": {k: sum(c.kind == k for c in cells) for k in ("ground", "aerial")},
                    "cells_per_s": round(len(cells) / min(times))}
    all_cells = cells
    if pvs_cells and pvs_cells < len(cells):
        pick = np.sort(np.random.default_rng(1).choice(len(cells), pvs_cells, replace=False))
        cells = [cells[i] for i in pick]
    compute_pvs_result(cells[:4], tri, pparams, ex)  # warm the workers (scene built, kernels loaded)
    t0 = time.perf_counter()
    res = compute_pvs_result(cells, tri, pparams, ex)
    dt = time.perf_counter() - t0
    sizes = np.array([len(p) for p in res.pvs])
    out["pvs"] = {"cells": len(cells), "of_cells": len(all_cells), "s": round(dt, 2),
                  "cells_per_s": round(len(cells) / dt, 1), "rays": int(res.rays.sum()),
                  "rays_per_s": round(float(res.rays.sum()) / dt), "rays_per_cell": round(float(res.rays.mean())),
                  "mean_pvs_faces": round(float(sizes.mean()), 1), "max_pvs_faces": int(sizes.max()),
                  "found_by_pass": res.found_by_pass, "mean_dilated_faces": round(float(np.mean([len(d) for d in res.dilated])), 1)}
    if len(cells) < len(all_cells):
        out["pvs"]["all_cells_s_estimate"] = round(len(all_cells) / (len(cells) / dt))
    t0 = time.perf_counter()
    lp = LodParams()
    for c, p in zip(cells, res.pvs, strict=True):
        l_max(tri[p], c.min, c.max, lp)
    dt = time.perf_counter() - t0
    out["lod"] = {"s": round(dt, 3), "evaluations": int(sizes.sum()), "evaluations_per_s": round(float(sizes.sum()) / dt)}
    rng = np.random.default_rng(0)
    idx = sorted(rng.choice(len(cells), min(sample, len(cells)), replace=False).tolist())
    t0 = time.perf_counter()
    refs = reference_many([(cells[i].min, cells[i].max) for i in idx], tri,
                          [int(ref_factor * res.rays[i]) for i in idx], ex)
    areas = triangle_areas(as_triangles(tri))
    rows, naive = [], []
    for i, h in zip(idx, refs, strict=True):
        r = recall(res.pvs[i], h, areas)
        # the sampled part of the PVS is certified visible (a ray from the guarded cell hit each
        # triangle first): measured against reference ∪ sampled, the overestimate is the dilation's
        certified = np.zeros(len(h), dtype=bool)
        certified[np.setdiff1d(res.pvs[i], res.dilated[i])] = True
        certified |= h > 0
        r["overestimate_certified"] = float(areas[res.pvs[i]].sum() / areas[certified].sum())
        rows.append({"cell": i, "kind": cells[i].kind, **r})
        nh = naive_hits(cells[i].min, cells[i].max, tri, int(res.rays[i]), seed=i)
        naive.append(recall(np.flatnonzero(nh > 0), h, areas))
    out["recall"] = {"cells": len(idx), "ref_factor": ref_factor, "s": round(time.perf_counter() - t0, 2),
                     "ray_recall": summary(rows, "ray_recall"), "triangle_recall": summary(rows, "triangle_recall"),
                     "overestimate": summary(rows, "overestimate"),
                     "overestimate_certified": summary(rows, "overestimate_certified"), "per_cell": rows,
                     "naive": {"ray_recall": summary(naive, "ray_recall"),
                               "triangle_recall": summary(naive, "triangle_recall")}}
    if subsets:
        scaling = []
        for n in subsets:
            if n >= len(cells):
                continue
            pick = sorted(rng.choice(len(cells), n, replace=False).tolist())
            sub = [cells[i] for i in pick]
            t0 = time.perf_counter()
            r = compute_pvs_result(sub, tri, pparams, ex)
            dt = time.perf_counter() - t0
            scaling.append({"cells": n, "s": round(dt, 2), "cells_per_s": round(n / dt, 1),
                            "rays_per_s": round(float(r.rays.sum()) / dt)})
        scaling.append({"cells": len(cells), "s": out["pvs"]["s"], "cells_per_s": out["pvs"]["cells_per_s"],
                        "rays_per_s": out["pvs"]["rays_per_s"]})
        out["scaling"] = scaling
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--sample", type=int, default=12)
    ap.add_argument("--ref-factor", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="a 100 m x 80 m city only, 4 sample cells, 20x reference")
    ap.add_argument("--scenes", default="demo_city,delft_testarea", help="comma-separated: demo_city, delft_testarea")
    ap.add_argument("--pvs-cells", type=int, default=0, help="PVS of this many random cells (0: all; Delft: 600)")
    ap.add_argument("--no-scaling", action="store_true", help="skip the demo city's subset timings")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    want = set(args.scenes.split(","))
    cparams, pparams = CellParams(), PvsParams()
    scenes = []
    with LocalExecutor(2) as ex:
        if args.quick:
            tri, feature, xyz = demo_city(150_000, seed=5, size=(100.0, 80.0))
            scenes.append(run_scene("small_city", tri, feature, xyz, cparams, pparams, ex, 4, 20))
        else:
            if "demo_city" in want:
                tri, feature, xyz = demo_city(args.points)
                scenes.append(run_scene("demo_city", tri, feature, xyz, cparams, pparams, ex, args.sample,
                                        args.ref_factor, subsets=None if args.no_scaling else [250, 500, 1000, 2000],
                                        pvs_cells=args.pvs_cells))
            if "delft_testarea" in want and DELFT.is_file():
                tri, feature, xyz = delft()
                scenes.append(run_scene("delft_testarea", tri, feature, xyz, cparams, pparams, ex, args.sample,
                                        args.ref_factor, pvs_cells=args.pvs_cells or 600))
    out = {
        "bench": "navcells", "cell_params": {"voxel_m": cparams.voxel_m, "clearance_m": cparams.clearance_m},
        "scenes": scenes,
        "goals": {"cells_4000_s": 1.0, "pvs_all_cells_s": 300, "ray_recall": 0.9999, "triangle_recall": 0.99,
                  "overestimate": 1.5},
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
