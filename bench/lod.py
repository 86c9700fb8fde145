"""Level of detail: triangle-cell evaluations of L_max (workers/lod.py) per second on one core.

Two scenes, each timed in CPU seconds of this process (best of ``--repeats``):

- ``city``: the demo city's planes meshed exactly (fine LOD), the triangles split 1:4 until there
  are at least ``--triangles``; its navigation cells from ``workers.navcells.decompose``, of which
  ``--cells`` are drawn (seeded). Every drawn cell is evaluated against every triangle (a cell's
  PVS is a subset of these: the same mix of near, far, grazing and behind).
- ``random``: ``--triangles`` triangles of uniformly random orientation and 1-10 m size scattered
  over 200 x 200 x 20 m, against random 3-12 m boxes (planes crossing boxes are frequent).

Timed per scene: ``l_max`` on raw (N, 3, 3) arrays, one call per cell (how workers/navmap.py calls
it, the triangles prepared in every call); on triangles prepared once (``prepare``); the one-sided
variant. On the city, also PVS of 100 to 10 000 triangles per cell: one ``l_max`` call per cell
against one ``l_max_cells`` call for all of them. For comparison in the same run, a sampling estimate (L at 27 points of the box, its
corners, edge and face centres and centre, against the 3 vertices and the centroid of each
triangle): its speed and how far below the exact maximum it falls, and the share of LOD levels it
gets wrong.

    python bench/lod.py [--triangles 10000] [--cells 200] [--repeats 3] [--seed 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from workers.lod import LEVELS, LodParams, l_max, l_max_cells, prepare, quantize  # noqa: E402


def _refine(tri: np.ndarray, n_tri: int) -> np.ndarray:
    """Split the largest triangles 1:4 (at edge midpoints) until there are at least ``n_tri``."""
    while len(tri) < n_tri:
        k = min(len(tri), -(-(n_tri - len(tri)) // 3))  # a split adds 3 triangles
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        order = np.argsort(area)[::-1]
        big, keep = tri[order[:k]], tri[order[k:]]
        a, b, c = big[:, 0], big[:, 1], big[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.concatenate([keep, *(np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)))])
    return tri


def city_scene(n_tri: int, n_cells: int, seed: int) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]], dict]:
    from workers.democity import CityParams, generate_city
    from workers.meshes import plane_meshes, truth_planes
    from workers.navcells import decompose

    city = generate_city(CityParams(seed=seed, points=100_000))
    meshes = plane_meshes(truth_planes(city.truth))
    tri = np.concatenate([m["fine"].vertices[m["fine"].faces] for m in meshes.values()]).astype(np.float64)
    exact = len(tri)
    tri = _refine(tri, n_tri)
    cells = decompose(tri, None)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(cells), size=min(n_cells, len(cells)), replace=False)
    boxes = [(np.asarray(cells[i].min, float), np.asarray(cells[i].max, float)) for i in pick]
    kinds = [cells[i].kind for i in pick]
    return tri, boxes, {"planes": len(meshes), "exact_triangles": exact, "cells_in_map": len(cells),
                        "ground_cells": kinds.count("ground"), "aerial_cells": kinds.count("aerial")}


def random_scene(n_tri: int, n_cells: int, seed: int) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]], dict]:
    rng = np.random.default_rng(seed)
    centre = rng.uniform([0, 0, 0], [200, 200, 20], size=(n_tri, 1, 3))
    tri = centre + rng.normal(size=(n_tri, 3, 3)) * rng.uniform(1, 10, size=(n_tri, 1, 1))
    boxes = []
    for _ in range(n_cells):
        lo = rng.uniform([0, 0, 0], [190, 190, 20])
        boxes.append((lo, lo + rng.uniform(3, 12, size=3)))
    return tri, boxes, {}


_F = np.array([0.0, 0.5, 1.0])
_BOX27 = np.stack(np.meshgrid(_F, _F, _F, indexing="ij"), -1).reshape(-1, 3)


def sampled(tri: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """max of |cos φ| / d over 27 box points x (3 vertices + centroid): a lower bound of L_max."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    q = np.concatenate([tri, tri.mean(1, keepdims=True)], axis=1)  # (N, 4, 3)
    p = lo + _BOX27 * (hi - lo)  # (27, 3)
    best = np.zeros(len(tri))
    for pj in p:
        v = pj - q
        d2 = np.maximum((v * v).sum(-1), 1e-300)
        best = np.maximum(best, (np.abs((v * n[:, None, :]).sum(-1)) / d2).max(1))
    return np.minimum(best, 1.0 / LodParams().d_min_m)


def _cpu(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def run(name: str, tri: np.ndarray, boxes: list, info: dict, repeats: int, sample_cells: int = 20) -> dict:
    evals = len(tri) * len(boxes)
    prepared = prepare(tri)
    out: dict = {"scene": name, "triangles": len(tri), "cells": len(boxes), "evaluations": evals, **info}
    t0 = time.perf_counter()
    cpu = _cpu(lambda: [l_max(tri, lo, hi) for lo, hi in boxes], repeats)
    out["wall_s_one_pass"] = round((time.perf_counter() - t0) / repeats, 3)
    out["evals_per_s"] = round(evals / cpu)
    out["evals_per_s_prepared"] = round(evals / _cpu(lambda: [l_max(prepared, lo, hi) for lo, hi in boxes], repeats))
    out["evals_per_s_one_sided"] = round(evals / _cpu(
        lambda: [l_max(prepared, lo, hi, two_sided=False) for lo, hi in boxes], repeats))
    ex = np.concatenate([l_max(prepared, lo, hi) for lo, hi in boxes])
    levels = quantize(ex)
    out["levels_share"] = {lv: round(float((levels == i).mean()), 4) for i, lv in enumerate(LEVELS)}
    out["capped_share"] = round(float((ex >= 1.0 / LodParams().d_min_m).mean()), 4)
    # the sampling estimate on the first cells, against the exact values of the same cells
    sub = boxes[:sample_cells]
    t_exact = _cpu(lambda: [l_max(tri, lo, hi) for lo, hi in sub], repeats)
    t_s = _cpu(lambda: [sampled(tri, lo, hi) for lo, hi in sub], 1)
    es = np.concatenate([sampled(tri, lo, hi) for lo, hi in sub])
    ex, levels = ex[:len(es)], levels[:len(es)]
    pos = ex > 0
    under = 1.0 - es[pos] / ex[pos]
    out["sampling_27x4"] = {
        "cells": len(sub),
        "evals_per_s": round(len(tri) * len(sub) / t_s),
        "exact_speedup": round(t_s / t_exact, 2),
        "never_above_exact": bool((es <= ex * (1 + 1e-9) + 1e-12).all()),
        "underestimate_median": round(float(np.median(under)), 4) if under.size else 0.0,
        "underestimate_p99": round(float(np.quantile(under, 0.99)), 4) if under.size else 0.0,
        "underestimate_max": round(float(under.max()), 4) if under.size else 0.0,
        "level_wrong_share": round(float((quantize(es) != levels).mean()), 4),
    }
    return out


def pvs_sizes(tri: np.ndarray, boxes: list, repeats: int, seed: int) -> list[dict]:
    """Per-cell ``l_max`` calls against one ``l_max_cells`` call, for PVS of a given size (random
    subsets of the scene's triangles, one per cell)."""
    rng = np.random.default_rng(seed)
    rows = []
    for size in (100, 300, 1000, 3000, 10_000):
        size = min(size, len(tri))
        cells = boxes[:max(10, min(len(boxes), 30_000 // size))]
        pvs = [np.sort(rng.choice(len(tri), size, replace=False)) for _ in cells]
        lo = np.array([b[0] for b in cells])
        hi = np.array([b[1] for b in cells])
        evals = size * len(cells)
        per = _cpu(lambda pvs=pvs, lo=lo, hi=hi: [l_max(tri[p], lo[i], hi[i]) for i, p in enumerate(pvs)], repeats)
        many = _cpu(lambda pvs=pvs, lo=lo, hi=hi: l_max_cells(tri, pvs, lo, hi), repeats)
        rows.append({"pvs_faces": size, "cells": len(cells), "evals_per_s_per_cell_calls": round(evals / per),
                     "evals_per_s_l_max_cells": round(evals / many)})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--triangles", type=int, default=10_000)
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result: dict = {"bench": "lod", "numpy": np.__version__, "runs": []}
    for name, scene in (("city", city_scene), ("random", random_scene)):
        tri, boxes, info = scene(args.triangles, args.cells, args.seed)
        result["runs"].append(run(name, tri, boxes, info, args.repeats))
        if name == "city":
            result["pvs_sizes"] = pvs_sizes(tri, boxes, args.repeats, args.seed)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
