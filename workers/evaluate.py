"""Results scored against a reference: detected planes against the demo city's ground truth, and
potentially visible sets against a dense ray-cast reference.

**Planes** (docs/planes.md, "Evaluation"). A detection matches a truth plane when
- their normals agree within ``max_angle_deg`` (as lines: the sign of a normal is not compared),
- the detected plane passes within ``max_offset_m`` of the truth polygon's centroid (the offset
  difference measured where the truth plane is, so it does not depend on the frame's origin), and
- their outlines overlap with IoU ≥ ``min_iou``, both projected into the truth plane's 2D frame,
  as polygons with holes.
Pairs are matched one-to-one, greedily by decreasing IoU. Only truth planes of at least
``min_area_m2`` are scored; recall = matched truth planes / scored truth planes, precision =
matched detections / detections of at least ``min_area_m2`` (a matched detection counts even when
smaller). Area-weighted recall and recall per kind are reported too.

**PVS** (docs/navcells.md). :func:`reference_hits` casts many rays from uniform points inside a
cell in uniform directions and counts each triangle's first hits; :func:`recall` compares a PVS
(workers/pvs.py) with those counts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from shapely import Polygon
from shapely.validation import make_valid

from workers.executor import Executor
from workers.outline import plane_basis, to_plane
from workers.planes import Plane
from workers.pvs import as_triangles, first_hits, scene_for


def _poly(outer: np.ndarray, holes: Sequence[np.ndarray]):
    p = Polygon(outer, [h for h in holes if len(h) >= 3])
    return p if p.is_valid else make_valid(p)


def _iou(a, b) -> float:
    inter = a.intersection(b).area
    if inter <= 0:
        return 0.0
    return float(inter / (a.area + b.area - inter))


def _truth_in_frame(tp: dict, origin: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, list[np.ndarray]]:
    n = np.asarray(tp["normal"], dtype=np.float64)
    poly = np.asarray(tp["polygon"], dtype=np.float64) - origin
    holes = [np.asarray(h, dtype=np.float64) - origin for h in tp.get("holes", [])]
    offset = float(tp["offset"]) + float(n @ origin)
    return n, offset, poly, holes


def match_planes(detected: Sequence[Plane], truth: dict, frame_origin: Sequence[float] = (0.0, 0.0, 0.0), *,
                 min_area_m2: float = 4.0, max_angle_deg: float = 5.0, max_offset_m: float = 0.15,
                 min_iou: float = 0.5) -> dict:
    """Score ``detected`` planes (in a frame whose origin is ``frame_origin`` in truth's absolute frame,
    i.e. ``p_detected = p_absolute - frame_origin``) against ``truth["planes"]``.

    Returns ``{"recall", "precision", "area_recall", "truth_planes", "detections", "matched":
    [{"truth", "detected", "iou", "angle_deg", "offset_m"}], "per_kind": {kind: recall},
    "missed": [truth ids], "false": [detected ids]}``; recall and precision are None when undefined.
    """
    origin = np.asarray(frame_origin, dtype=np.float64)
    cos_max = math.cos(math.radians(max_angle_deg))
    scored = [tp for tp in truth["planes"] if tp["area"] >= min_area_m2]
    det_n = np.array([p.normal for p in detected]).reshape(-1, 3)
    det_d = np.array([p.offset for p in detected], dtype=np.float64)
    candidates: list[tuple[float, int, int, float, float]] = []
    for ti, tp in enumerate(scored):
        n, _, poly, holes = _truth_in_frame(tp, origin)
        if det_n.shape[0] == 0:
            break
        centre = poly.mean(axis=0)
        dots = det_n @ n
        near = np.abs(det_n @ centre + det_d)
        cand = np.flatnonzero((np.abs(dots) >= cos_max) & (near <= max_offset_m))
        if cand.size == 0:
            continue
        u, v = plane_basis(n)
        t_poly = _poly(to_plane(poly, centre, u, v), [to_plane(h, centre, u, v) for h in holes])
        for di in cand.tolist():
            p = detected[di]
            d_poly = _poly(to_plane(p.boundary, centre, u, v), [to_plane(h, centre, u, v) for h in p.holes])
            iou = _iou(t_poly, d_poly)
            if iou >= min_iou:
                angle = math.degrees(math.acos(min(1.0, abs(float(dots[di])))))
                candidates.append((iou, ti, int(di), angle, float(near[di])))
    candidates.sort(key=lambda c: (-c[0], c[1], c[2]))
    used_t: set[int] = set()
    used_d: set[int] = set()
    matched = []
    for iou, ti, di, angle, off in candidates:
        if ti in used_t or di in used_d:
            continue
        used_t.add(ti)
        used_d.add(di)
        matched.append({"truth": int(scored[ti]["id"]), "detected": int(detected[di].id), "iou": round(iou, 4),
                        "angle_deg": round(angle, 4), "offset_m": round(off, 4)})
    big = [i for i, p in enumerate(detected) if p.area >= min_area_m2]
    counted = set(big) | used_d
    per_kind: dict[str, float] = {}
    for kind in sorted({tp["kind"] for tp in scored}):
        of_kind = [i for i, tp in enumerate(scored) if tp["kind"] == kind]
        per_kind[kind] = sum(i in used_t for i in of_kind) / len(of_kind)
    total_area = sum(tp["area"] for tp in scored)
    return {
        "recall": len(used_t) / len(scored) if scored else None,
        "precision": len(used_d) / len(counted) if counted else None,
        "area_recall": sum(scored[i]["area"] for i in used_t) / total_area if scored else None,
        "truth_planes": len(scored),
        "detections": len(counted),
        "matched": matched,
        "per_kind": per_kind,
        "missed": [int(scored[i]["id"]) for i in range(len(scored)) if i not in used_t],
        "false": [int(detected[i].id) for i in sorted(counted - used_d)],
    }


# ----------------------------------------------------------------------------------------------
# potentially visible sets against a dense reference


def reference_hits(lo: np.ndarray, hi: np.ndarray, triangles: np.ndarray, n_rays: int, seed: int = 0,
                   batch: int = 2_000_000, threads: int = 0) -> np.ndarray:
    """(T,) int64 number of first hits per triangle of ``n_rays`` rays from uniform points inside the
    box [lo, hi] in uniform directions (a dense estimate of what the box sees)."""
    sc = scene_for(triangles)
    rng = np.random.default_rng([seed, 7919])
    counts = np.zeros(len(sc.tri), dtype=np.int64)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    left = n_rays
    while left > 0:
        m = min(batch, left)
        o = lo + rng.random((m, 3)) * (hi - lo)
        d = rng.normal(size=(m, 3))
        h = first_hits(sc.rays, o, d, threads)
        counts += np.bincount(h[h >= 0], minlength=len(sc.tri))
        left -= m
    return counts


@dataclass(frozen=True)
class _RefTask:
    tri: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_rays: int
    seed: int
    threads: int


def _run_ref(task: _RefTask) -> np.ndarray:
    return reference_hits(task.lo, task.hi, task.tri, task.n_rays, task.seed, threads=task.threads)


def reference_many(boxes: Sequence[tuple[np.ndarray, np.ndarray]], triangles: np.ndarray, n_rays: Sequence[int],
                   executor: Executor, seed: int = 0, threads: int = 1) -> list[np.ndarray]:
    """:func:`reference_hits` for several boxes through ``executor`` (one item per box)."""
    tri = as_triangles(triangles)
    return executor.map(_run_ref, [_RefTask(tri, np.asarray(lo), np.asarray(hi), int(k), seed + i, threads)
                                   for i, ((lo, hi), k) in enumerate(zip(boxes, n_rays, strict=True))])


def recall(pvs: np.ndarray, hits: np.ndarray, areas: np.ndarray) -> dict[str, float]:
    """How a PVS compares with reference hit counts.

    pvs: triangle ids; hits: (T,) reference hits; areas: (T,) triangle areas. ray_recall = share of
    reference hits on PVS triangles; triangle_recall = share of hit triangles in the PVS;
    overestimate = PVS area / area of the hit triangles; missed = hit triangles not in the PVS.
    """
    inp = np.zeros(len(hits), dtype=bool)
    inp[np.asarray(pvs, dtype=np.int64)] = True
    vis = hits > 0
    total = int(hits.sum())
    vis_area = float(areas[vis].sum())
    return {
        "ray_recall": float(hits[inp].sum() / total) if total else 1.0,
        "triangle_recall": float((vis & inp).sum() / vis.sum()) if vis.any() else 1.0,
        "overestimate": float(areas[inp].sum() / vis_area) if vis_area > 0 else (1.0 if not inp.any() else math.inf),
        "visible": int(vis.sum()),
        "pvs": int(inp.sum()),
        "missed": int((vis & ~inp).sum()),
        "missed_hits": int(hits[vis & ~inp].sum()),
        "reference_hits": total,
    }
