"""Each plane's outline (with holes) as a triangle mesh lying exactly on the plane, at three LODs.

Simplification (workers/meshes/simplify.py) and triangulation (workers/meshes/triangulate.py) happen in
the plane's own 2D frame and vertices are mapped back with ``origin + a·u + b·v``, so every vertex is
on the plane (to rounding), every triangle is counter-clockwise seen from the normal's side (face
normal = plane normal) and none can fold over. The Hausdorff distance of each LOD to the fine surface
is measured in that 2D frame (workers/meshes/metrics.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from shapely import Polygon

from schemas.errors import InputError
from tiles.tolerance import tol
from workers.meshes.metrics import region_hausdorff, ring_hausdorff, ring_pairs
from workers.meshes.model import FeatureMesh, MeshParams, OutlinePlane, PlaneLike, check_params
from workers.meshes.simplify import Choice, face_count, inradii, outline_polygon, search
from workers.meshes.triangulate import triangulate

# ----------------------------------------------------------------------------------------------
# plane frame


def plane_frame(normal: np.ndarray, offset: float, points: np.ndarray) -> tuple[np.ndarray, ...]:
    """(n, origin, u, v): the unit normal (3,), a point on the plane near ``points`` (K,3) (their mean
    projected onto it) and unit vectors (3,) with ``u × v = n``. ``offset`` belongs to ``normal``."""
    n = np.asarray(normal, dtype=np.float64).reshape(3)
    length = float(np.linalg.norm(n))
    if not math.isfinite(length) or length < tol.length:
        raise InputError("a plane normal has zero or non-finite length", code="invalid_plane",
                         details={"normal": [float(x) for x in n]})
    n = n / length
    d = float(offset) / length
    c = np.asarray(points, dtype=np.float64).mean(axis=0)
    origin = c - (float(n @ c) + d) * n
    ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(ref, n)
    if abs(n[2]) >= 0.9:
        u = np.cross(n, u)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return n, origin, u, v / np.linalg.norm(v)


def _to_uv(xyz: np.ndarray, origin: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    rel = np.asarray(xyz, dtype=np.float64).reshape(-1, 3) - origin
    return np.column_stack([rel @ u, rel @ v])


def _to_xyz(uv: np.ndarray, origin: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return origin + uv[:, :1] * u + uv[:, 1:2] * v


# ----------------------------------------------------------------------------------------------
# plane meshes


def _feature_mesh(feature: int, lod: str, polys: list[Polygon], frame: tuple[np.ndarray, ...],
                  hausdorff: float, outline: float, t: float) -> FeatureMesh:
    _, origin, u, v = frame
    uv, faces = triangulate(polys)
    return FeatureMesh(feature=feature, lod=lod, vertices=_to_xyz(uv, origin, u, v), faces=faces,
                       hausdorff_m=float(hausdorff), outline_error_m=float(outline), tolerance_m=float(t))


def _step(params: MeshParams, t: float) -> float:
    return max(params.min_sample_step_m, params.sample_step_frac * t)


def feature_meshes(plane: PlaneLike, params: MeshParams = MeshParams()) -> dict[str, FeatureMesh]:
    """The three LODs of one plane (empty when its outline has no area). See :func:`plane_meshes`."""
    boundary = np.asarray(plane.boundary, dtype=np.float64).reshape(-1, 3)
    holes = [np.asarray(h, dtype=np.float64).reshape(-1, 3) for h in (plane.holes or [])]
    if len(boundary) < 3 or not np.isfinite(boundary).all() or not all(np.isfinite(h).all() for h in holes):
        return {}
    frame = plane_frame(plane.normal, plane.offset, boundary)
    _, origin, u, v = frame
    fine = outline_polygon(_to_uv(boundary, origin, u, v), [_to_uv(h, origin, u, v) for h in holes])
    if not fine:
        return {}
    fid = int(plane.id)
    radii = inradii(fine, params.min_sample_step_m)
    f_fine = face_count(fine)
    out = {"fine": _feature_mesh(fid, "fine", fine, frame, 0.0, 0.0, 0.0)}
    lo, hi = params.medium_faces

    def level(lod: str, make, finer: Choice) -> Choice:
        """The simplification ``make()`` meshed as ``lod``; when the simplification brings the outline's
        rings into contact (a vertex on another ring's edge: no triangulation without a zero-area face),
        the finer level's outline instead, which meshed."""
        try:
            choice = make()
            out[lod] = _lod_mesh(fid, lod, fine, choice, radii, frame, params)
        except InputError:
            choice = finer
            out[lod] = _lod_mesh(fid, lod, fine, choice, radii, frame, params)
        return choice

    medium = level("medium", lambda: search(fine, radii, params.medium_tol_m, min(lo, f_fine), hi,
                                            params.medium_tol_m * params.max_tol_factor, params.search_steps),
                   Choice(fine, 0.0, f_fine))

    def coarse_choice() -> Choice:
        coarse = search(fine, radii, params.coarse_tol_m, 0, min(params.coarse_max_faces, medium.faces),
                        params.coarse_tol_m * params.max_tol_factor, params.search_steps)
        return medium if coarse.faces > medium.faces else coarse  # never more faces than medium: its outline

    level("coarse", coarse_choice, medium)
    return out


def _lod_mesh(fid: int, lod: str, fine: list, choice: Choice, radii: list, frame, params: MeshParams) -> FeatureMesh:
    step = _step(params, choice.tol)
    haus = region_hausdorff(fine, choice.polys, step)
    pairs = ring_pairs(fine, choice.polys, radii, choice.tol)
    outline = max((ring_hausdorff(a, b, step) for a, b in pairs), default=0.0)
    return _feature_mesh(fid, lod, choice.polys, frame, haus, outline, choice.tol)


def plane_meshes(planes: Sequence[PlaneLike], params: MeshParams = MeshParams(), *,
                 workers: int = 2) -> dict[int, dict[str, FeatureMesh]]:
    """``{plane id: {"fine"|"medium"|"coarse": FeatureMesh}}`` for every plane whose outline has area.

    planes: objects with ``id``, ``normal`` (3,), ``offset`` (``normal·p + offset = 0``), ``boundary``
    (K,3) outer outline and ``holes`` (list of (M,3)), in map-local metres (``workers.planes.Plane``).
    Faces never increase from fine to medium to coarse; every vertex is on its plane. ``workers``
    threads mesh planes in parallel (GEOS releases the GIL); the result does not depend on it.
    """
    check_params(params)
    planes = list(planes)
    ids = [int(p.id) for p in planes]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})[:10]
        raise InputError("plane ids must be unique", code="duplicate_plane_ids", details={"ids": dup})
    size = [len(p.boundary) + sum(len(h) for h in (p.holes or [])) for p in planes]
    order = sorted(range(len(planes)), key=lambda i: -size[i])  # largest first: balanced threads
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        done = dict(zip(order, pool.map(lambda i: feature_meshes(planes[i], params), order), strict=True))
    return {int(planes[i].id): done[i] for i in range(len(planes)) if done[i]}


def truth_planes(truth: dict[str, Any]) -> list[OutlinePlane]:
    """The demo city's true planes (``truth["planes"]``) in the local frame, as :class:`OutlinePlane`."""
    return [
        OutlinePlane(id=int(p["id"]), normal=np.asarray(p["normal"], dtype=np.float64),
                     offset=float(p["offset_local"]), boundary=np.asarray(p["polygon_local"], dtype=np.float64),
                     holes=[np.asarray(h, dtype=np.float64) for h in p["holes_local"]], area=float(p["area"]))
        for p in truth["planes"]
    ]

