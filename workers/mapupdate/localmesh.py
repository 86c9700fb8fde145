"""Local re-meshing of a feature that changed only in part (the update build's ``meshes`` stage).

A reshaped plane whose equation the diff kept (a plane reaching beyond the scan: the ground, a long
wall) has, at each LOD, a base mesh and a new mesh of the same plane. Where the two outlines agree the
base triangles are still right, so :func:`local_remesh` keeps every base triangle lying wholly
outside the *changed part* (the symmetric difference of the LOD's base and new outlines, opened by
1 mm to drop rounding slivers, then dilated by ``margin_m``) with its stored vertices, bit for bit,
and triangulates only the rest: the new outline minus the kept triangles (snapped to a 1 µm grid),
with the pipeline's Steiner-free constrained Delaunay triangulation, mapped onto the plane.

The seams between kept and new triangles are coplanar; they may hold T-junctions (a new triangle's
edge can pass a kept triangle's vertex) and gaps of at most the 1 µm snapping. The result covers the
new outline (its area is checked to 1e-4 relative); when it does not, when the rest cannot be
triangulated (a vertex of one of its rings on another ring's edge), or when the base mesh is not on
the new plane, the whole new mesh is used.

Given the updated region (an XY polygon), only changes within reach of it count: outside it the scan
saw nothing, so where the new outline differs from the base's there (the whole ring simplified again
can move a vertex anywhere along it) the base triangles stay, and the new outline is taken only where
the region's triangles, and the base triangles given up, lie.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import shapely

from schemas.errors import InputError
from workers.meshes.model import FeatureMesh
from workers.meshes.planar import _to_uv, _to_xyz, plane_frame
from workers.meshes.simplify import _clean_polygon, polygons
from workers.meshes.triangulate import triangulate

GRID_M = 1e-6
_OPEN_M = 1e-3
_SLIVER_M2 = 1e-3
_ON_PLANE_M = 1e-3


def _triangles(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    return np.asarray(shapely.polygons(np.asarray(uv, np.float64)[np.asarray(faces, np.int64)]))


def _xy_hits(xyz: np.ndarray, faces: np.ndarray, region: Any) -> np.ndarray:
    """Per face: whether its XY bounding box meets ``region`` (a wall's faces have no XY area)."""
    t = xyz[faces][:, :, :2]
    lo, hi = t.min(axis=1), t.max(axis=1)
    return np.asarray(shapely.intersects(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]), region), bool)


def local_lod(base: tuple[np.ndarray, np.ndarray], new: Any, frame: tuple[np.ndarray, ...],
              margin_m: float, region: Any = None) -> tuple[np.ndarray, np.ndarray, int] | None:
    """(vertices, faces, kept) of one LOD: the base triangles outside the changed part first (``kept``
    of them, their vertices as stored), then the triangulated rest; None when the base mesh is not on
    the plane, the rest cannot be triangulated or the pieces do not cover the new outline. ``region``
    (an XY polygon, already dilated as wanted): only the changes of triangles reaching it count."""
    n, origin, u, v = frame
    bv = np.asarray(base[0])
    bf = np.asarray(base[1], np.int64)
    b64 = np.asarray(bv, np.float64)
    d = -float(n @ origin)
    if len(bf) == 0 or np.abs(b64 @ n + d).max() > _ON_PLANE_M:
        return None
    a, b, c = (b64[bf[:, k]] for k in range(3))
    if (np.cross(b - a, c - a) @ n < -1e-9).any():  # base triangles must face the plane's way
        return None
    buv = _to_uv(b64, origin, u, v)
    nuv = _to_uv(np.asarray(new.vertices, np.float64), origin, u, v)
    btri = _triangles(buv, bf)
    nf = np.asarray(new.faces, np.int64)
    ntri = _triangles(nuv, nf)
    if region is not None:
        return _local_in_region(b64, bf, btri, np.asarray(new.vertices, np.float64), nf, ntri, frame, margin_m, region)
    outline_b = shapely.set_precision(shapely.union_all(btri), GRID_M)
    outline_n = shapely.set_precision(shapely.union_all(ntri), GRID_M)
    moved = shapely.symmetric_difference(outline_b, outline_n)
    changed = moved.buffer(-_OPEN_M).buffer(margin_m + _OPEN_M)
    keep = ~shapely.intersects(btri, changed) if not changed.is_empty else np.ones(len(bf), bool)
    if not keep.any():
        return None
    kept_area = shapely.set_precision(shapely.union_all(btri[keep]), GRID_M)
    target = outline_n
    rest = shapely.set_precision(shapely.difference(target, kept_area), GRID_M)
    got = _triangulate_rest(rest)
    if got is None:
        return None
    ruv, rf = got
    total = float(shapely.area(btri[keep]).sum()) + (float(shapely.area(_triangles(ruv, rf)).sum()) if len(rf) else 0.0)
    if abs(total - target.area) > 1e-4 * max(target.area, 1.0):
        return None
    return _assemble(b64, bf, keep, ruv, rf, frame)


def _triangulate_rest(rest: Any) -> tuple[np.ndarray, np.ndarray] | None:
    parts = [q for q in (_clean_polygon(p) for p in polygons(rest) if p.area > _SLIVER_M2) if q is not None and q.is_valid]
    try:
        return triangulate(parts) if parts else (np.zeros((0, 2)), np.zeros((0, 3), np.int32))
    except InputError:  # the rest cannot be triangulated without a zero-area face: the whole new mesh
        return None


def _assemble(b64: np.ndarray, bf: np.ndarray, keep: np.ndarray, ruv: np.ndarray, rf: np.ndarray,
              frame: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray, int]:
    _n, origin, u, v = frame
    kf = bf[keep]
    used, local = np.unique(kf, return_inverse=True)
    verts = np.concatenate([b64[used], _to_xyz(ruv, origin, u, v)]) if len(rf) else b64[used]
    faces = np.concatenate([local.reshape(-1, 3), np.asarray(rf, np.int64) + len(used)])
    return verts, faces.astype(np.int32), int(keep.sum())


def _local_in_region(b64: np.ndarray, bf: np.ndarray, btri: np.ndarray, nxyz: np.ndarray, nf: np.ndarray,
                     ntri: np.ndarray, frame: tuple[np.ndarray, ...], margin_m: float,
                     region: Any) -> tuple[np.ndarray, np.ndarray, int] | None:
    """:func:`local_lod` given a region: every set it takes apart is cut to the triangles that reach the
    zone (the triangles meeting the region) and what was given up around it, so a plane far larger than
    the change (the ground of a district) is not united whole. The outlines inside the zone are the
    unions of the triangles meeting it, cut to it; the rest is the new outline there minus the kept
    triangles meeting it; the check is that the rest's triangles cover the rest (the kept ones are the
    base's triangulation: they do not overlap)."""
    zone = shapely.union_all(np.concatenate([btri[_xy_hits(b64, bf, region)], ntri[_xy_hits(nxyz, nf, region)]]))
    shapely.prepare(zone)
    near_b = shapely.intersects(btri, zone)
    near_n = shapely.intersects(ntri, zone)
    outline_b = shapely.set_precision(shapely.union_all(btri[near_b]), GRID_M)
    outline_n = shapely.set_precision(shapely.union_all(ntri[near_n]), GRID_M)
    moved = shapely.intersection(shapely.symmetric_difference(outline_b, outline_n), zone)
    changed = moved.buffer(-_OPEN_M).buffer(margin_m + _OPEN_M)
    keep = ~shapely.intersects(btri, changed) if not changed.is_empty else np.ones(len(bf), bool)
    if not keep.any():
        return None
    # the new outline where the region reaches and the base triangles given up lay
    cover = shapely.union_all([zone, changed, *btri[~keep]])
    shapely.prepare(cover)
    around = shapely.intersects(ntri, cover)
    new_there = shapely.intersection(shapely.set_precision(shapely.union_all(ntri[around]), GRID_M), cover)
    touching = keep & shapely.intersects(btri, cover)
    kept_there = shapely.set_precision(shapely.union_all(btri[touching]), GRID_M)
    rest = shapely.set_precision(shapely.difference(shapely.set_precision(new_there, GRID_M), kept_there), GRID_M)
    got = _triangulate_rest(rest)
    if got is None:
        return None
    ruv, rf = got
    covered = float(shapely.area(_triangles(ruv, rf)).sum()) if len(rf) else 0.0
    whole = float(shapely.area(btri[keep]).sum()) + covered
    if abs(covered - rest.area) > 1e-4 * max(whole, 1.0):
        return None
    return _assemble(b64, bf, keep, ruv, rf, frame)


def local_remesh(plane: Any, base: Mapping[str, tuple[np.ndarray, np.ndarray]], new: Mapping[str, Any],
                 margin_m: float, region: Any = None) -> tuple[dict[str, FeatureMesh], dict[str, int]]:
    """Per LOD of ``new`` (a feature's FeatureMeshes from ``workers.meshes.plane_meshes``): the
    locally re-meshed FeatureMesh (its errors are the new mesh's: both cover the same outline) when
    :func:`local_lod` succeeds, else the new mesh; and how many base triangles each LOD kept. ``region``:
    as :func:`local_lod`'s."""
    frame = plane_frame(plane.normal, plane.offset, np.asarray(plane.boundary, np.float64).reshape(-1, 3))
    out: dict[str, FeatureMesh] = {}
    kept: dict[str, int] = {}
    for lod, mesh in new.items():
        got = local_lod(base[lod], mesh, frame, margin_m, region) if lod in base else None
        if got is None:
            out[lod], kept[lod] = mesh, 0
            continue
        verts, faces, k = got
        out[lod] = FeatureMesh(feature=int(mesh.feature), lod=lod, vertices=verts, faces=faces,
                               hausdorff_m=float(mesh.hausdorff_m), outline_error_m=float(mesh.outline_error_m),
                               tolerance_m=float(getattr(mesh, "tolerance_m", 0.0)))
        kept[lod] = k
    return out, kept
