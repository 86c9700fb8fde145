"""Planar meshes at three levels of detail, a residual mesh of the non-planar points, a storage report.

Every plane's outline (with holes) becomes a triangle mesh lying exactly on the plane:

- **fine**: the outline as given (exact duplicate and collinear vertices removed, which changes
  nothing), triangulated by a constrained Delaunay triangulation without Steiner points;
- **medium** and **coarse**: each ring simplified by topology-preserving Douglas-Peucker at the
  LOD's tolerance t (holes whose inscribed circle has a radius of at most t are dropped first;
  fine vertices are put back wherever an edge would pass farther than t from the vertices it
  replaces), then triangulated the same way. The tolerance starts at the LOD's nominal value and
  moves only to meet the LOD's face budget: medium keeps about 50-250 faces, coarse under 50
  (see docs/meshes.md).

Simplification and triangulation happen in the plane's own 2D frame and vertices are mapped back
with ``origin + a·u + b·v``, so every vertex is on the plane (to rounding), every triangle is
counter-clockwise seen from the normal's side (face normal = plane normal) and none can fold over.
The Hausdorff distance of each LOD to the fine surface is measured in that 2D frame (both surfaces
lie in the same plane, so the 3D distance between their points is the in-plane distance).

Points on no plane become convex pieces (see :func:`residual_meshes`): convex hulls of dense,
connected clusters cut into cells, bounded by k-DOPs at coarser LODs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree
from shapely import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from schemas.cells import LOD_LEVELS as LODS
from schemas.errors import InputError

RESIDUAL_FEATURE = -1
_COLLINEAR_EPS = 1e-12  # |cross| / (|e1| |e2|) below this: the middle vertex is on a straight line


class PlaneLike(Protocol):
    """What :func:`plane_meshes` reads of a plane (e.g. ``workers.planes.Plane``)."""

    id: int
    normal: np.ndarray
    offset: float
    boundary: np.ndarray
    holes: list[np.ndarray]


@dataclass(frozen=True)
class OutlinePlane:
    """A plane given by its outline: the fields of :class:`PlaneLike` (e.g. from the demo city's truth)."""

    id: int
    normal: np.ndarray
    offset: float
    boundary: np.ndarray
    holes: list[np.ndarray]
    area: float = 0.0


@dataclass(frozen=True)
class MeshParams:
    """How meshes are simplified and measured. Lengths in metres.

    medium_tol_m, coarse_tol_m: nominal Douglas-Peucker tolerance of each LOD (its error bound).
    medium_faces: the medium LOD's face range; the tolerance is lowered (never below 0) until a
        feature keeps at least ``min(lower, fine faces)`` faces, or raised until it has at most ``upper``.
    coarse_max_faces: the coarse LOD's face budget (the tolerance is raised until it is met).
    max_tol_factor: a budget may raise a tolerance up to this multiple of its nominal value.
    search_steps: bisection steps of that tolerance search.
    sample_step_frac, min_sample_step_m: the Hausdorff distances sample boundaries every
        ``max(min_sample_step_m, sample_step_frac · tolerance)``.
    residual_voxel_m: voxel edge used to cluster the non-planar points; doubled (up to
        ``residual_max_voxel_m``) while the median point lies in a voxel with fewer than
        ``2 · residual_min_voxel_points`` points (sparse aerial surveys).
    residual_min_voxel_points: a voxel with fewer points is empty (isolated outliers vanish).
    residual_min_cluster_points: a 26-connected cluster of voxels with fewer points is dropped.
    residual_piece_m: clusters are cut into square cells of this size (xy) before taking hulls, so
        no hull bridges more than one cell.
    """

    medium_tol_m: float = 0.10
    coarse_tol_m: float = 0.50
    medium_faces: tuple[int, int] = (50, 250)
    coarse_max_faces: int = 49
    max_tol_factor: float = 4.0
    search_steps: int = 10
    sample_step_frac: float = 0.25
    min_sample_step_m: float = 0.005
    residual_voxel_m: float = 1.0
    residual_max_voxel_m: float = 4.0
    residual_min_voxel_points: int = 3
    residual_min_cluster_points: int = 20
    residual_piece_m: float = 8.0


@dataclass(frozen=True)
class FeatureMesh:
    """One feature at one LOD.

    vertices: (V, 3) float64 map-local metres; faces: (F, 3) int32 vertex indices, counter-clockwise
    seen from the plane normal's side. hausdorff_m: symmetric Hausdorff distance of this surface to
    the feature's fine surface (0 for fine). outline_error_m: largest Hausdorff distance between a
    ring of this LOD and the fine ring it simplifies. tolerance_m: the simplification tolerance used,
    a bound on both. For the residual (feature -1) the distances are between convex bodies.
    """

    feature: int
    lod: str
    vertices: np.ndarray
    faces: np.ndarray
    hausdorff_m: float
    outline_error_m: float
    tolerance_m: float = 0.0


@dataclass(frozen=True)
class Residual:
    """The non-planar points as convex pieces.

    pieces: one ``{lod: FeatureMesh}`` per piece (feature ``-1 - i`` for piece i). points: points given;
    meshed_points: points inside a piece; dropped_points: the rest (isolated points, clusters
    under ``residual_min_cluster_points``, flat pieces without volume).
    """

    pieces: list[dict[str, FeatureMesh]]
    points: int
    meshed_points: int
    dropped_points: int


def _check_params(p: MeshParams) -> None:
    lo, hi = p.medium_faces
    problems = {}
    if not (0 < p.medium_tol_m <= p.coarse_tol_m):
        problems["tolerances"] = "need 0 < medium_tol_m <= coarse_tol_m"
    if not (1 <= lo <= hi) or p.coarse_max_faces < 1:
        problems["faces"] = "need 1 <= medium_faces[0] <= medium_faces[1] and coarse_max_faces >= 1"
    if p.max_tol_factor < 1 or p.search_steps < 1:
        problems["search"] = "need max_tol_factor >= 1 and search_steps >= 1"
    if p.sample_step_frac <= 0:
        problems["sampling"] = "sample_step_frac must be positive"
    if p.min_sample_step_m <= 0 or not (0 < p.residual_voxel_m <= p.residual_max_voxel_m <= p.residual_piece_m):
        problems["residual"] = ("need min_sample_step_m > 0 and "
                                "0 < residual_voxel_m <= residual_max_voxel_m <= residual_piece_m")
    if p.residual_min_voxel_points < 1 or p.residual_min_cluster_points < 4:
        problems["residual_counts"] = "need residual_min_voxel_points >= 1 and residual_min_cluster_points >= 4"
    if problems:
        raise InputError("mesh parameters are inconsistent; fix the named fields", code="invalid_mesh_params",
                         details=problems)


# ----------------------------------------------------------------------------------------------
# plane frame


def plane_frame(normal: np.ndarray, offset: float, points: np.ndarray) -> tuple[np.ndarray, ...]:
    """(n, origin, u, v): the unit normal (3,), a point on the plane near ``points`` (K,3) (their mean
    projected onto it) and unit vectors (3,) with ``u × v = n``. ``offset`` belongs to ``normal``."""
    n = np.asarray(normal, dtype=np.float64).reshape(3)
    length = float(np.linalg.norm(n))
    if not math.isfinite(length) or length < 1e-9:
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
# polygons in the plane frame


def clean_ring(ring: np.ndarray) -> np.ndarray:
    """(K,2) ring (open or closed) without repeated and exactly collinear vertices; (0,2) if degenerate."""
    r = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
    if len(r) > 1 and np.array_equal(r[0], r[-1]):
        r = r[:-1]
    for _ in range(len(r)):
        if len(r) < 3:
            return np.zeros((0, 2))
        keep = np.any(r != np.roll(r, -1, axis=0), axis=1)
        r = r[keep]
        if len(r) < 3:
            return np.zeros((0, 2))
        e1 = r - np.roll(r, 1, axis=0)
        e2 = np.roll(r, -1, axis=0) - r
        cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
        straight = np.abs(cross) <= _COLLINEAR_EPS * scale
        if not straight.any():
            return r
        r = r[~straight]
    return r if len(r) >= 3 else np.zeros((0, 2))


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    """The non-empty polygons of a geometry (Polygon, MultiPolygon or collection), in order."""
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    parts = getattr(geom, "geoms", [])
    return [q for g in parts for q in _polygons(g)]


def _clean_polygon(poly: Polygon) -> Polygon | None:
    """The polygon with clean rings, shell counter-clockwise and holes clockwise; None if degenerate."""
    shell = clean_ring(np.asarray(poly.exterior.coords))
    if len(shell) < 3:
        return None
    holes = [h for h in (clean_ring(np.asarray(r.coords)) for r in poly.interiors) if len(h) >= 3]
    out = shapely.geometry.polygon.orient(Polygon(shell, holes), 1.0)
    return out if out.area > 0 else None


def outline_polygon(boundary_uv: np.ndarray, holes_uv: Sequence[np.ndarray]) -> list[Polygon]:
    """Valid polygons of an outline in 2D: (K,2) outer ring and (M,2) holes. A self-touching or
    self-crossing outline is repaired (``make_valid``) and may become several polygons."""
    shell = clean_ring(boundary_uv)
    if len(shell) < 3:
        return []
    holes = [h for h in (clean_ring(r) for r in holes_uv) if len(h) >= 3]
    poly = Polygon(shell, holes)
    parts = [poly] if poly.is_valid else _polygons(shapely.make_valid(poly))
    cleaned = [_clean_polygon(p) for p in parts]
    out = [p for p in cleaned if p is not None and p.is_valid]
    return out


def face_count(polys: Sequence[Polygon]) -> int:
    """Triangles of a Steiner-free triangulation: V + 2H - 2 per polygon (V ring vertices, H holes)."""
    total = 0
    for p in polys:
        v = len(p.exterior.coords) - 1 + sum(len(r.coords) - 1 for r in p.interiors)
        total += v + 2 * len(p.interiors) - 2
    return total


def _inradii(polys: Sequence[Polygon], tol: float) -> list[np.ndarray]:
    """Per polygon, an upper bound (H,) of each hole's inscribed-circle radius (estimate + ``tol``)."""
    out = []
    for p in polys:
        if not p.interiors:
            out.append(np.zeros(0))
            continue
        holes = np.array([Polygon(r.coords) for r in p.interiors], dtype=object)
        mic = shapely.maximum_inscribed_circle(holes, tolerance=tol)
        out.append(shapely.length(mic) + tol)
    return out


def _simplify(polys: Sequence[Polygon], radii: list[np.ndarray], t: float) -> list[Polygon] | None:
    """Polygons with holes of radius ≤ t dropped and rings simplified at ``t`` (topology preserved).
    None when the result does not keep one polygon per input with the kept holes in order."""
    if t <= 0:
        return list(polys)
    kept = []
    for p, r in zip(polys, radii, strict=True):
        holes = [h for h, rad in zip(p.interiors, r, strict=True) if rad > t]
        kept.append(Polygon(p.exterior.coords, [h.coords for h in holes]))
    simple = shapely.simplify(MultiPolygon(kept) if len(kept) > 1 else kept[0], t, preserve_topology=True)
    parts = _polygons(simple)
    if len(parts) != len(kept):
        return None
    out = []
    for before, after in zip(kept, parts, strict=True):
        if len(after.interiors) != len(before.interiors):
            return None
        c = _clean_polygon(after)
        if c is None or len(c.interiors) != len(before.interiors):
            return None
        rings = [restore_bound(np.asarray(b.coords)[:-1], np.asarray(a.coords)[:-1], t)
                 for b, a in zip([before.exterior, *before.interiors], [c.exterior, *c.interiors], strict=True)]
        if any(r is None for r in rings):
            return None
        c = Polygon(rings[0], rings[1:])
        if not c.is_valid:
            return None
        out.append(c)
    return out


def _segment_distances(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (K,) of (K,2) points to the segment from ``a`` to ``b`` (each (2,))."""
    ab = b - a
    len2 = float(ab @ ab)
    t = np.clip((pts - a) @ ab / len2, 0.0, 1.0) if len2 > 0 else np.zeros(len(pts))
    return np.linalg.norm(pts - (a + t[:, None] * ab), axis=1)


def restore_bound(fine: np.ndarray, simple: np.ndarray, t: float) -> np.ndarray | None:
    """The simplified ring (M,2) with fine vertices put back until every fine vertex is within ``t`` of
    the simplified edge that replaced it (GEOS may drop a ring's start vertex without checking the
    chains beside it). fine: (K,2) open ring whose vertices include those of ``simple`` in the same
    cyclic order; None when they do not."""
    k = len(fine)
    index = {(float(x), float(y)): i for i, (x, y) in enumerate(fine)}
    kept = [index.get((float(x), float(y))) for x, y in simple]
    if any(i is None for i in kept) or len(kept) < 3:
        return None
    kept_a = np.asarray(kept, dtype=np.int64)
    kept_a = np.roll(kept_a, -int(np.argmin(kept_a)))
    if np.any(np.diff(kept_a) <= 0):
        return None
    out: list[int] = []
    ends = np.append(kept_a[1:], kept_a[0] + k)
    for a, b in zip(kept_a.tolist(), ends.tolist(), strict=True):
        stack = [(a, b)]
        pieces: list[int] = []
        while stack:  # depth-first, left part first: the kept vertices come out in ring order
            lo, hi = stack.pop()
            if hi - lo < 2:
                pieces.append(lo)
                continue
            chain = np.arange(lo + 1, hi) % k
            d = _segment_distances(fine[chain], fine[lo % k], fine[hi % k])
            worst = int(np.argmax(d))
            if d[worst] <= t:
                pieces.append(lo)
                continue
            mid = lo + 1 + worst
            stack.append((mid, hi))
            stack.append((lo, mid))
        out += pieces
    return fine[np.asarray(out) % k]


@dataclass(frozen=True)
class _Choice:
    polys: list[Polygon]
    tol: float
    faces: int


def _search(polys: list[Polygon], radii: list[np.ndarray], t_nom: float, lo: int, hi: int, t_max: float,
            steps: int) -> _Choice:
    """The simplification at the tolerance nearest ``t_nom`` (in [0, t_max]) whose face count is in
    [lo, hi]; when none is found, the closest to the range."""
    cache: dict[float, _Choice | None] = {}

    def at(t: float) -> _Choice | None:
        if t not in cache:
            s = _simplify(polys, radii, t)
            cache[t] = None if s is None else _Choice(s, t, face_count(s))
        return cache[t]

    fine = at(0.0)
    assert fine is not None
    best = at(t_nom)
    if best is None:  # a degenerate simplification at the nominal tolerance: try smaller ones
        for k in range(1, steps + 1):
            best = at(t_nom / 2**k)
            if best is not None:
                break
        if best is None:
            return fine
    if best.faces > hi:
        good = at(t_max)
        if good is None or good.faces > hi:
            return good if good is not None and good.faces < best.faces else best
        bad_t = best.tol
        for _ in range(steps):  # smallest tolerance that meets the budget
            mid = math.sqrt(bad_t * good.tol)
            c = at(mid)
            if c is not None and c.faces <= hi:
                good = c
            else:
                bad_t = mid
        return good
    if best.faces < lo:
        good_t, bad_t = 0.0, best.tol
        good = fine
        for _ in range(steps):  # largest tolerance that keeps enough faces
            mid = 0.5 * (good_t + bad_t)
            c = at(mid)
            if c is not None and lo <= c.faces:
                good_t, good = mid, c
            else:
                bad_t = mid
        return good
    return best


# ----------------------------------------------------------------------------------------------
# triangulation


def triangulate(polys: Sequence[Polygon]) -> tuple[np.ndarray, np.ndarray]:
    """Constrained Delaunay triangulation of polygons without Steiner points.

    Returns ((V,2) float64 ring vertices, (F,3) int32 counter-clockwise triangles); F = V + 2H - 2
    per polygon."""
    rings = [np.asarray(p.exterior.coords)[:-1] for p in polys]
    rings += [np.asarray(r.coords)[:-1] for p in polys for r in p.interiors]
    verts = np.concatenate(rings) if rings else np.zeros((0, 2))
    verts, first = np.unique(verts, axis=0, return_index=True)
    verts = verts[np.argsort(first)]  # ring order, duplicates merged
    if len(verts) < 3:
        return verts, np.zeros((0, 3), np.int32)
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(MultiPolygon(list(polys))))
    corners = shapely.get_coordinates(tris).reshape(len(tris), 4, 2)[:, :3].reshape(-1, 2)
    both = np.concatenate([verts, corners])
    _, inverse = np.unique(both, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    lookup = np.full(int(inverse.max()) + 1, -1, dtype=np.int64)
    lookup[inverse[: len(verts)]] = np.arange(len(verts))
    faces = lookup[inverse[len(verts):]].reshape(-1, 3)
    if (faces < 0).any():
        raise InputError("the triangulation produced a vertex that is not on the outline", code="invalid_outline")
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = cross < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return verts, _split_degenerate(verts, faces).astype(np.int32)


def _doubled_areas(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _split_degenerate(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Remove (near) zero-area triangles: for each, its middle vertex m lies on its longest edge pq;
    the triangle (q, p, x) across that edge is split at m into (q, m, x) and (m, p, x). The face count
    is unchanged and every triangle stays counter-clockwise. (F,3) int64 in, (F,3) int64 out."""
    faces = faces.copy()
    for _ in range(len(faces)):
        area2 = _doubled_areas(uv, faces)
        e = [np.sum((uv[faces[:, (k + 1) % 3]] - uv[faces[:, k]]) ** 2, axis=1) for k in range(3)]
        longest = np.maximum(np.maximum(e[0], e[1]), e[2])
        bad = np.flatnonzero(area2 <= 1e-9 * longest)
        if len(bad) == 0:
            return faces
        t = int(bad[0])
        k = int(np.argmax([e[0][t], e[1][t], e[2][t]]))  # edge k joins corners k and k+1
        p, q, m = faces[t, k], faces[t, (k + 1) % 3], faces[t, (k + 2) % 3]
        across = np.flatnonzero(((faces[:, 0] == q) & (faces[:, 1] == p)) | ((faces[:, 1] == q) & (faces[:, 2] == p))
                                | ((faces[:, 2] == q) & (faces[:, 0] == p)))
        if len(across) != 1:
            raise InputError("the outline has a vertex on another ring's edge; it cannot be triangulated "
                             "without a zero-area face", code="invalid_outline")
        s = int(across[0])
        x = int(next(v for v in faces[s] if v != p and v != q))
        faces[t] = (q, m, x)
        faces[s] = (m, p, x)
    return faces  # pathological input: left as is (the callers' checks report it)


# ----------------------------------------------------------------------------------------------
# distances in the plane


def _rings(polys: Sequence[Polygon]) -> list[np.ndarray]:
    """Every ring of the polygons as closed (K,2) coordinates (first = last)."""
    return [np.asarray(r.coords) for p in polys for r in [p.exterior, *p.interiors]]


def max_distance(points: np.ndarray, rings: Sequence[np.ndarray], step: float) -> float:
    """The largest over (K,2) ``points`` of the exact distance to the nearest of the closed rings.

    The rings are densified every ``step / 2`` into a k-d tree, whose nearest-neighbour distance
    ``d'`` exceeds the exact distance ``d`` by at most ``step / 4``; only points with ``d'`` within
    ``step / 2`` of the largest ``d'`` can hold the maximum, and only their distances are computed
    exactly (to the ring segments)."""
    if len(points) == 0 or not rings:
        return 0.0
    lines = np.array([shapely.linestrings(r) for r in rings], dtype=object)
    dense = shapely.get_coordinates(shapely.segmentize(lines, step / 2))
    approx, _ = cKDTree(dense).query(points)
    candidates = points[approx >= approx.max() - step / 2]
    target = shapely.multilinestrings(list(lines))
    return float(shapely.distance(shapely.points(candidates), target).max())


def _difference_samples(a: BaseGeometry, b: BaseGeometry, step: float) -> np.ndarray:
    """Samples of ``a \\ b``: its boundary every ``step`` and the centre of each piece's largest
    inscribed circle (where the distance to ``b`` can peak inside a piece)."""
    diff = a.difference(b)
    pieces = [p for p in _polygons(diff) if p.area > 0]
    if not pieces:
        return np.zeros((0, 2))
    rings = shapely.segmentize(shapely.boundary(np.array(pieces, dtype=object)), step)
    samples = [shapely.get_coordinates(rings)]
    wide = np.array([p for p in pieces if p.area > step * step], dtype=object)
    if len(wide):
        centres = shapely.get_coordinates(shapely.get_point(shapely.maximum_inscribed_circle(wide, step / 4), 0))
        samples.append(centres)
    return np.concatenate(samples)


def region_hausdorff(a: Sequence[Polygon], b: Sequence[Polygon], step: float) -> float:
    """Symmetric Hausdorff distance between two planar regions (lists of polygons), sampled at ``step``.

    Only points of the symmetric difference are farther than 0 from the other region; their
    distances to it (to its boundary, as they lie outside it) are exact, the supremum is taken over
    the samples of :func:`_difference_samples`."""
    ga, gb = shapely.union_all(list(a)), shapely.union_all(list(b))
    if ga.equals_exact(gb, 0.0):
        return 0.0
    d_ab = max_distance(_difference_samples(ga, gb, step), _rings(b), step)
    d_ba = max_distance(_difference_samples(gb, ga, step), _rings(a), step)
    return max(d_ab, d_ba)


def _ring_pairs(fine: Sequence[Polygon], lod: Sequence[Polygon],
                radii: list[np.ndarray], tol: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(fine ring, LOD ring) coordinate pairs (closed, (K,2)) for every ring the LOD kept."""
    pairs = []
    for f, s, r in zip(fine, lod, radii, strict=True):
        pairs.append((np.asarray(f.exterior.coords), np.asarray(s.exterior.coords)))
        kept = [h for h, rad in zip(f.interiors, r, strict=True) if rad > tol] if tol > 0 else list(f.interiors)
        pairs += [(np.asarray(h.coords), np.asarray(k.coords)) for h, k in zip(kept, s.interiors, strict=True)]
    return pairs


def ring_hausdorff(ring_a: np.ndarray, ring_b: np.ndarray, step: float) -> float:
    """Symmetric Hausdorff distance between two closed rings (K,2) (first = last), sampled every ``step``."""
    la, lb = shapely.linearrings(ring_a), shapely.linearrings(ring_b)
    if la.equals_exact(lb, 0.0):
        return 0.0
    sa = shapely.get_coordinates(shapely.segmentize(la, step))
    sb = shapely.get_coordinates(shapely.segmentize(lb, step))
    return max(max_distance(sa, [ring_b], step), max_distance(sb, [ring_a], step))


# ----------------------------------------------------------------------------------------------
# plane meshes


def _feature_mesh(feature: int, lod: str, polys: list[Polygon], frame: tuple[np.ndarray, ...],
                  hausdorff: float, outline: float, tol: float) -> FeatureMesh:
    _, origin, u, v = frame
    uv, faces = triangulate(polys)
    return FeatureMesh(feature=feature, lod=lod, vertices=_to_xyz(uv, origin, u, v), faces=faces,
                       hausdorff_m=float(hausdorff), outline_error_m=float(outline), tolerance_m=float(tol))


def _step(params: MeshParams, tol: float) -> float:
    return max(params.min_sample_step_m, params.sample_step_frac * tol)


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
    radii = _inradii(fine, params.min_sample_step_m)
    f_fine = face_count(fine)
    lo, hi = params.medium_faces
    medium = _search(fine, radii, params.medium_tol_m, min(lo, f_fine), hi,
                     params.medium_tol_m * params.max_tol_factor, params.search_steps)
    coarse = _search(fine, radii, params.coarse_tol_m, 0, min(params.coarse_max_faces, medium.faces),
                     params.coarse_tol_m * params.max_tol_factor, params.search_steps)
    if coarse.faces > medium.faces:  # never more faces than medium: fall back to its outline
        coarse = medium
    out = {"fine": _feature_mesh(fid, "fine", fine, frame, 0.0, 0.0, 0.0)}
    for lod, choice in (("medium", medium), ("coarse", coarse)):
        step = _step(params, choice.tol)
        haus = region_hausdorff(fine, choice.polys, step)
        pairs = _ring_pairs(fine, choice.polys, radii, choice.tol)
        outline = max((ring_hausdorff(a, b, step) for a, b in pairs), default=0.0)
        out[lod] = _feature_mesh(fid, lod, choice.polys, frame, haus, outline, choice.tol)
    return out


def plane_meshes(planes: Sequence[PlaneLike], params: MeshParams = MeshParams(), *,
                 workers: int = 2) -> dict[int, dict[str, FeatureMesh]]:
    """``{plane id: {"fine"|"medium"|"coarse": FeatureMesh}}`` for every plane whose outline has area.

    planes: objects with ``id``, ``normal`` (3,), ``offset`` (``normal·p + offset = 0``), ``boundary``
    (K,3) outer outline and ``holes`` (list of (M,3)), in map-local metres (``workers.planes.Plane``).
    Faces never increase from fine to medium to coarse; every vertex is on its plane. ``workers``
    threads mesh planes in parallel (GEOS releases the GIL); the result does not depend on it.
    """
    _check_params(params)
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


# ----------------------------------------------------------------------------------------------
# residual (non-planar) points

_DOP_DIRECTIONS = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1],
     [1, 1, 0], [1, -1, 0], [1, 0, 1], [1, 0, -1], [0, 1, 1], [0, 1, -1],
     [1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]], dtype=np.float64)
_DOP_DIRECTIONS /= np.linalg.norm(_DOP_DIRECTIONS, axis=1, keepdims=True)
_DOP26 = np.concatenate([_DOP_DIRECTIONS, -_DOP_DIRECTIONS])
_DOP6 = np.concatenate([_DOP_DIRECTIONS[:3], -_DOP_DIRECTIONS[:3]])


def _pack(ijk: np.ndarray) -> np.ndarray:
    """(N,3) non-negative int64 cell indices (< 2**21) -> (N,) int64 keys."""
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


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
        keys, inverse, counts = np.unique(_pack(ijk), return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        typical = float(np.median(counts[inverse]))  # point-weighted: sparse outlier voxels do not count
        if typical >= 2 * params.residual_min_voxel_points or 2 * v > params.residual_max_voxel_m:
            break
        v *= 2
    vox = np.flatnonzero(counts >= params.residual_min_voxel_points)
    if len(vox) == 0:
        return np.full(n, -1, dtype=np.int64), 0
    vkeys = keys[vox]
    cells = np.column_stack([vkeys >> 42, (vkeys >> 21) & ((1 << 21) - 1), vkeys & ((1 << 21) - 1)])
    rows, cols = [], []
    for off in ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1),
                (0, 1, -1), (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)):
        nk = _pack(cells + np.array(off))
        pos = np.searchsorted(vkeys, nk)
        pos_c = np.minimum(pos, len(vkeys) - 1)
        hit = vkeys[pos_c] == nk
        rows.append(np.flatnonzero(hit))
        cols.append(pos_c[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(len(vox), len(vox)))
    _, comp = connected_components(graph, directed=False)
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
    if hull.volume <= 1e-9:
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
    faces = faces[area > 1e-12 * max(1.0, float(np.abs(verts).max())) ** 2]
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


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distances (P,T) from points (P,3) to triangles given by corners (T,3) each (closest-point regions)."""
    p = p[:, None, :]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("tk,ptk->pt", ab, ap), np.einsum("tk,ptk->pt", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("tk,ptk->pt", ab, bp), np.einsum("tk,ptk->pt", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("tk,ptk->pt", ab, cp), np.einsum("tk,ptk->pt", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + v[..., None] * ab + w[..., None] * ac  # interior
        t_ab = np.clip(np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0), 0, 1)
        t_ac = np.clip(np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0), 0, 1)
        e_bc = (d4 - d3) + (d5 - d6)
        t_bc = np.clip(np.where(e_bc != 0, (d4 - d3) / e_bc, 0.0), 0, 1)
    on_ab = a + t_ab[..., None] * ab
    on_ac = a + t_ac[..., None] * ac
    on_bc = b + t_bc[..., None] * (c - b)
    conds = [
        ((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, closest.shape)),
        ((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, closest.shape)),
        ((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, closest.shape)),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), on_ab),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), on_ac),
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), on_bc),
    ]
    out = closest
    for cond, value in reversed(conds):
        out = np.where(cond[..., None], value, out)
    return np.linalg.norm(p - out, axis=2)


def _nested_hausdorff(outer: tuple[np.ndarray, np.ndarray], inner: tuple[np.ndarray, np.ndarray]) -> float:
    """Hausdorff distance between convex bodies ``inner ⊆ outer`` given as meshes: the largest distance
    of an outer vertex to the inner surface (the distance to a convex body is convex, so it peaks
    at a vertex of the outer body; vertices inside or on the inner body count 0)."""
    ov = outer[0]
    iv, fi = inner
    d = point_triangle_distance(ov, iv[fi[:, 0]], iv[fi[:, 1]], iv[fi[:, 2]]).min(axis=1)
    a, b, c = iv[fi[:, 0]], iv[fi[:, 1]], iv[fi[:, 2]]
    normal = np.cross(b - a, c - a)
    outside = (np.einsum("tk,ptk->pt", normal, ov[:, None, :] - a) > 1e-9 * np.linalg.norm(normal, axis=1)).any(axis=1)
    return float(np.where(outside, d, 0.0).max()) if len(d) else 0.0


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
    _check_params(params)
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
            haus = 0.0 if mesh is fine else _nested_hausdorff(mesh, fine)
            lods[lod] = FeatureMesh(feature=RESIDUAL_FEATURE - len(pieces), lod=lod, vertices=mesh[0], faces=mesh[1],
                                    hausdorff_m=haus, outline_error_m=haus, tolerance_m=haus)
        pieces.append(lods)
        meshed += len(pts)
    return Residual(pieces=pieces, points=n, meshed_points=meshed, dropped_points=n - meshed)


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


# ----------------------------------------------------------------------------------------------
# storage


def storage_report(n_points: int, cloud_bytes: int, meshes: dict[int, dict[str, FeatureMesh]],
                   residual: Residual | None = None) -> dict[str, Any]:
    """Points and bytes of the cloud against features, vertices, faces and GLB bytes of each LOD.

    Per LOD: ``bytes`` is the size of one GLB holding every mesh of that LOD (tiles/meshes.py),
    ``gzip_bytes`` the same compressed (as served with ``Content-Encoding: gzip``), ``planar_bytes``
    the GLB of the planar features alone; ``reduction`` is ``cloud_bytes / bytes``. With
    ``residual``, its pieces are included (their faces also as ``residual_faces``) and its point
    counts are reported.
    """
    import gzip

    from tiles.meshes import mesh_glb

    report: dict[str, Any] = {"cloud": {"points": int(n_points), "bytes": int(cloud_bytes)}, "lods": {}}
    for lod in LODS:
        items = [m[lod] for m in meshes.values() if lod in m]
        extra = [p[lod] for p in residual.pieces] if residual is not None else []
        data = mesh_glb(items + extra) if items or extra else b""
        report["lods"][lod] = {
            "features": len(items),
            "vertices": int(sum(len(m.vertices) for m in items + extra)),
            "faces": int(sum(len(m.faces) for m in items + extra)),
            "residual_faces": int(sum(len(m.faces) for m in extra)),
            "bytes": len(data),
            "gzip_bytes": len(gzip.compress(data, 6, mtime=0)) if data else 0,
            "planar_bytes": len(mesh_glb(items)) if items else 0,
            "reduction": round(cloud_bytes / len(data), 1) if data else None,
            "max_hausdorff_m": round(max((m.hausdorff_m for m in items), default=0.0), 4),
        }
    if residual is not None:
        report["residual"] = {"points": residual.points, "meshed_points": residual.meshed_points,
                              "dropped_points": residual.dropped_points, "pieces": len(residual.pieces)}
    return report
