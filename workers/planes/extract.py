"""The entry point of plane extraction: input checks, the stages in order, the planes numbered."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from schemas.errors import InputError
from workers.planes.model import LABEL_NONE, Piece, Plane, PlaneParams, PlaneSet
from workers.planes.regions import (
    find_regions,
    finish_support,
    grow_planes,
    merge_hypotheses,
    plane_hypotheses,
    split_supports,
    voxel_size,
    voxelise,
)
from workers.planes.terrain import drop_small_objects


def _check(xyz: np.ndarray, params: PlaneParams) -> None:
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError("points must be an (N, 3) array of x, y, z", code="invalid_points_shape",
                         details={"shape": list(xyz.shape)})
    if not np.isfinite(xyz).all():
        raise InputError("points contain NaN or infinite coordinates; drop them before plane extraction",
                         code="non_finite_points")
    if params.sigma_m <= 0 or params.threshold <= 0:
        raise InputError("sigma_m and threshold_m must be positive", code="invalid_plane_params",
                         details={"sigma_m": params.sigma_m, "threshold_m": params.threshold_m})
    if params.min_points < 3 or params.angle_deg <= 0 or params.split_gap_m <= 0:
        raise InputError("min_points must be at least 3, angle_deg and split_gap_m positive",
                         code="invalid_plane_params",
                         details={"min_points": params.min_points, "angle_deg": params.angle_deg})


def extract_planes(xyz: np.ndarray, params: PlaneParams = PlaneParams(),
                   progress: Callable[[float], None] | None = None) -> PlaneSet:
    """Planes of (N, 3) points (map-local metres, any float dtype).

    Returns a :class:`PlaneSet`: planes sorted by inlier count, ``labels`` (N,) int32 with each point's
    plane id or -1, and per-stage ``timings``. No point belongs to two planes; every inlier lies within
    ``params.threshold`` of its plane. Raises InputError for a malformed array or parameters.
    """
    report = progress or (lambda _f: None)
    xyz_in = np.asarray(xyz)
    _check(xyz_in, params)
    n_pts = xyz_in.shape[0]
    timings: dict[str, float] = {}
    t = time.perf_counter()
    labels = np.full(n_pts, LABEL_NONE, dtype=np.int32)
    if n_pts < params.min_points:
        return PlaneSet([], labels, {"total": 0.0})
    shift = np.floor([xyz_in[:, k].min() for k in range(3)]) - 1.0
    pts = xyz_in.astype(np.float64) - shift

    def lap(name: str, fraction: float) -> None:
        nonlocal t
        now = time.perf_counter()
        timings[name] = now - t
        t = now
        report(fraction)

    size = voxel_size(pts, params)
    vox = voxelise(pts, size, params)
    lap("voxels", 0.2)
    region, n_regions = find_regions(vox, params)
    hyp, n_hyp = plane_hypotheses(vox, region, n_regions, params)
    lap("hypotheses", 0.3)
    if n_hyp == 0:
        timings["total"] = sum(timings.values())
        return PlaneSet([], labels, timings, size)
    cl_vox, n_cl = merge_hypotheses(vox, hyp, n_hyp, params)
    lap("merge", 0.35)
    pt, cl, _, cn, cd, n_cl = grow_planes(pts[vox.order], vox, cl_vox, n_cl, params)
    lap("grow", 0.55)
    order = np.argsort(cl * n_pts + pt)  # by plane, then by point: every support's indices come sorted
    bounds = np.searchsorted(cl[order], np.arange(n_cl + 1))
    pieces: list[Piece] = []
    for c in range(n_cl):
        sel = order[bounds[c]:bounds[c + 1]]
        if sel.size < params.min_points:
            continue
        comps, cell = split_supports(pts, pt[sel], cn[c], float(cd[c]), size, params)
        for comp in comps:
            piece = finish_support(pts, comp, cell, params)
            if piece is not None:
                pieces.append(piece)
        report(min(0.55 + 0.4 * (c + 1) / n_cl, 0.95))
    lap("split_outline", 0.95)
    pieces = drop_small_objects(pts, pieces, params)
    lap("small_objects", 0.97)
    pieces.sort(key=lambda p: (-p.idx.size, int(p.idx[0])))
    planes: list[Plane] = []
    for k, p in enumerate(pieces):
        labels[p.idx] = k
        offset = p.offset - float(p.normal @ shift)
        planes.append(Plane(
            id=k, normal=p.normal, offset=offset, inliers=int(p.idx.size), area=p.area,
            boundary=p.boundary + shift, holes=[h + shift for h in p.holes], rms=p.rms,
            point_indices=p.idx,
        ))
    lap("finish", 1.0)
    timings["total"] = sum(timings.values())
    return PlaneSet(planes, labels, timings, size)

