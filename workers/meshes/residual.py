"""Points on no plane as convex pieces: hulls of dense, connected clusters cut into cells, bounded
by k-DOPs at coarser LODs (see :func:`residual_meshes`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from schemas.errors import InputError
from tiles.tolerance import tol
from workers import voxels
from workers.meshes.metrics import nested_hausdorff
from workers.meshes.model import LODS, RESIDUAL_FEATURE, FeatureMesh, MeshParams, Residual, check_params

_DOP_DIRECTIONS = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1],
     [1, 1, 0], [1, -1, 0], [1, 0, 1], [1, 0, -1], [0, 1, 1], [0, 1, -1],
     [1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]], dtype=np.float64)
_DOP_DIRECTIONS /= np.linalg.norm(_DOP_DIRECTIONS, axis=1, keepdims=True)
_DOP26 = np.concatenate([_DOP_DIRECTIONS, -_DOP_DIRECTIONS])
_DOP6 = np.concatenate([_DOP_DIRECTIONS[:3], -_DOP_DIRECTIONS[:3]])


def _clusters(xyz: np.ndarray, params: MeshParams) -> tuple[np.ndarray, int]:
    """Per point (N,) int64 the id of its piece (-1: dropped), and the number of pieces."""
    n = len(xyz)
    lo = np.array([xyz[:, k].min() for k in range(3)])
    v = params.residual_voxel_m
    while True:  # coarser voxels while a typical point's voxel is too sparse to count as dense
        ijk = np.floor((xyz - lo) / v).astype(np.int64) + 1
        if ijk.max() >= (1 << 21) - 2:
            raise InputError("the non-planar points span more than 2**21 voxels; raise residual_voxel_m",
                             code="residual_too_large", details={"voxel_m": v})
        keys, inverse, counts = np.unique(voxels.pack(ijk), return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        typical = float(np.median(counts[inverse]))  # point-weighted: sparse outlier voxels do not count
        if typical >= 2 * params.residual_min_voxel_points or 2 * v > params.residual_max_voxel_m:
            break
        v *= 2
    vox = np.flatnonzero(counts >= params.residual_min_voxel_points)
    if len(vox) == 0:
        return np.full(n, -1, dtype=np.int64), 0
    _, comp = voxels.components(keys[vox])
    comp_points = np.bincount(comp, weights=counts[vox]).astype(np.int64)
    voxel_comp = np.full(len(keys), -1, dtype=np.int64)
    voxel_comp[vox] = np.where(comp_points[comp] >= params.residual_min_cluster_points, comp, -1)
    point_comp = voxel_comp[inverse]
    # cut each cluster into xy cells: piece = (cluster, cell)
    cell = np.floor((xyz[:, :2] - lo[:2]) / params.residual_piece_m).astype(np.int64)
    key = np.where(point_comp >= 0, (point_comp << 40) | (cell[:, 0] << 20) | cell[:, 1], -1)
    piece = np.full(n, -1, dtype=np.int64)
    ok = key >= 0
    if ok.any():
        _, piece_ids = np.unique(key[ok], return_inverse=True)
        piece[ok] = piece_ids.reshape(-1)
    return piece, int(piece.max()) + 1 if ok.any() else 0


def _hull_mesh(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(V,3) vertices, (F,3) outward counter-clockwise faces and an interior point of the convex hull
    of (K,3) points; None when they span no volume."""
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    if hull.volume <= tol.volume:
        return None
    used = np.unique(hull.simplices)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    verts = points[used]
    faces = remap[hull.simplices]
    inside = verts.mean(axis=0)
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    normal = np.cross(b - a, c - a)
    flip = np.einsum("ij,ij->i", normal, a - inside) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    area = np.linalg.norm(np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]]),
                          axis=1)
    faces = faces[area > tol.zero * max(1.0, float(np.abs(verts).max())) ** 2]
    return verts, faces.astype(np.int32), inside


def _dop_mesh(points: np.ndarray, directions: np.ndarray, inside: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """The k-DOP of (K,3) points (the intersection of the half-spaces ``d·x ≤ max d·p``) as a mesh."""
    support = (points @ directions.T).max(axis=0)
    halfspaces = np.column_stack([directions, -support])
    try:
        corners = HalfspaceIntersection(halfspaces, inside).intersections
    except (QhullError, ValueError):
        return None
    made = _hull_mesh(np.unique(np.round(corners, 9), axis=0))
    return None if made is None else (made[0], made[1])


def residual_meshes(xyz_unlabelled: np.ndarray, params: MeshParams = MeshParams()) -> Residual:
    """Convex pieces of the points on no plane (vegetation, vehicles), three LODs each; piece i has
    feature ``-1 - i`` (negative ids are non-planar, as in the tiles and the navigation content).

    xyz_unlabelled: (N,3) map-local metres. Points are binned into ``residual_voxel_m`` voxels;
    voxels with under ``residual_min_voxel_points`` points are empty, 26-connected clusters with under
    ``residual_min_cluster_points`` points are dropped (isolated outliers), and each cluster is cut
    into ``residual_piece_m`` cells in xy. Each piece: fine = convex hull of its points, medium = its
    26-DOP (axis, face- and corner-diagonal slabs), coarse = its axis-aligned box; each coarser LOD
    encloses the finer ones (a conservative obstacle), and falls back to the finer mesh when that has
    fewer faces. ``hausdorff_m`` is exact (nested convex bodies).
    """
    check_params(params)
    xyz = np.asarray(xyz_unlabelled, dtype=np.float64).reshape(-1, 3)
    n = len(xyz)
    if n == 0:
        return Residual([], 0, 0, 0)
    if not np.isfinite(xyz).all():
        raise InputError("residual points contain NaN or infinite coordinates", code="invalid_points")
    piece, n_pieces = _clusters(xyz, params)
    order = np.argsort(piece, kind="stable")
    starts = np.searchsorted(piece[order], np.arange(n_pieces + 1))
    pieces: list[dict[str, FeatureMesh]] = []
    meshed = 0
    for k in range(n_pieces):
        pts = xyz[order[starts[k]:starts[k + 1]]]
        hull = _hull_mesh(pts)
        if hull is None:
            continue
        fine = (hull[0], hull[1])
        medium = _dop_mesh(hull[0], _DOP26, hull[2]) or fine
        coarse = _dop_mesh(hull[0], _DOP6, hull[2]) or medium
        if len(medium[1]) > len(fine[1]):
            medium = fine
        if len(coarse[1]) > len(medium[1]):
            coarse = medium
        lods = {}
        for lod, mesh in (("fine", fine), ("medium", medium), ("coarse", coarse)):
            haus = 0.0 if mesh is fine else nested_hausdorff(mesh, fine)
            lods[lod] = FeatureMesh(feature=RESIDUAL_FEATURE - len(pieces), lod=lod, vertices=mesh[0], faces=mesh[1],
                                    hausdorff_m=haus, outline_error_m=haus, tolerance_m=haus)
        pieces.append(lods)
        meshed += len(pts)
    return Residual(pieces=pieces, points=n, meshed_points=meshed, dropped_points=n - meshed)


def support(vertices: np.ndarray) -> np.ndarray:
    """(26,) the support function of a convex piece (the furthest extent of its vertices) along the
    26-DOP directions: two pieces whose supports all differ by at most d are within about d of each
    other (a convex body's Hausdorff distance is the largest difference of its support functions)."""
    return (np.asarray(vertices, np.float64).reshape(-1, 3) @ _DOP26.T).max(axis=0)


def same_pieces(base: Sequence[np.ndarray], fresh: Sequence[np.ndarray], within_m: float) -> dict[int, int]:
    """{fresh index: base index}: the fresh pieces (vertices of each) that are base pieces again, their
    supports (:func:`support`) all within ``within_m`` of each other's; one to one, closest first."""
    if not len(base) or not len(fresh) or within_m <= 0:
        return {}
    hb = np.array([support(v) for v in base])
    hf = np.array([support(v) for v in fresh])
    pairs = []
    for j, h in enumerate(hf):
        d = np.abs(hb - h).max(axis=1)
        for i in np.flatnonzero(d <= within_m).tolist():
            pairs.append((float(d[i]), j, i))
    out: dict[int, int] = {}
    used: set[int] = set()
    for _d, j, i in sorted(pairs):
        if j not in out and i not in used:
            out[j] = i
            used.add(i)
    return out


def merge_meshes(meshes: Sequence[FeatureMesh]) -> FeatureMesh | None:
    """One mesh of several (same feature and LOD): vertices and faces concatenated, largest errors."""
    if not meshes:
        return None
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
    return FeatureMesh(
        feature=meshes[0].feature, lod=meshes[0].lod,
        vertices=np.concatenate([m.vertices for m in meshes]),
        faces=np.concatenate([m.faces + o for m, o in zip(meshes, offsets[:-1], strict=True)]).astype(np.int32),
        hausdorff_m=max(m.hausdorff_m for m in meshes), outline_error_m=max(m.outline_error_m for m in meshes),
        tolerance_m=max(m.tolerance_m for m in meshes))


def residual_mesh(xyz_unlabelled: np.ndarray, params: MeshParams = MeshParams(), lod: str = "fine"
                  ) -> FeatureMesh | None:
    """All residual pieces (see :func:`residual_meshes`) at one LOD as one mesh of feature -1; None if none."""
    if lod not in LODS:
        raise InputError(f"lod must be one of {LODS}, got {lod!r}", code="invalid_lod")
    merged = merge_meshes([p[lod] for p in residual_meshes(xyz_unlabelled, params).pieces])
    return None if merged is None else replace(merged, feature=RESIDUAL_FEATURE)

