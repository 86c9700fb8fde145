"""Hausdorff distances: between planar regions and rings in a plane's 2D frame (both surfaces lie in
the same plane, so the 3D distance between their points is the in-plane distance), and between
nested convex bodies given as meshes (the residual pieces' LODs)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely import Polygon
from shapely.geometry.base import BaseGeometry

from tiles.tolerance import tol
from workers.meshes.simplify import polygons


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
    pieces = [p for p in polygons(diff) if p.area > 0]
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


def ring_pairs(fine: Sequence[Polygon], lod: Sequence[Polygon],
               radii: list[np.ndarray], t: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(fine ring, LOD ring) coordinate pairs (closed, (K,2)) for every ring the LOD kept."""
    pairs = []
    for f, s, r in zip(fine, lod, radii, strict=True):
        pairs.append((np.asarray(f.exterior.coords), np.asarray(s.exterior.coords)))
        kept = [h for h, rad in zip(f.interiors, r, strict=True) if rad > t] if t > 0 else list(f.interiors)
        pairs += [(np.asarray(h.coords), np.asarray(k.coords)) for h, k in zip(kept, s.interiors, strict=True)]
    return pairs


def ring_hausdorff(ring_a: np.ndarray, ring_b: np.ndarray, step: float) -> float:
    """Symmetric Hausdorff distance between two closed rings (K,2) (first = last), sampled every ``step``."""
    la, lb = shapely.linearrings(ring_a), shapely.linearrings(ring_b)
    if shapely.equals_exact(la, lb, 0.0):
        return 0.0
    sa = shapely.get_coordinates(shapely.segmentize(la, step))
    sb = shapely.get_coordinates(shapely.segmentize(lb, step))
    return max(max_distance(sa, [ring_b], step), max_distance(sb, [ring_a], step))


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


def nested_hausdorff(outer: tuple[np.ndarray, np.ndarray], inner: tuple[np.ndarray, np.ndarray]) -> float:
    """Hausdorff distance between convex bodies ``inner ⊆ outer`` given as meshes: the largest distance
    of an outer vertex to the inner surface (the distance to a convex body is convex, so it peaks
    at a vertex of the outer body; vertices inside or on the inner body count 0)."""
    ov = outer[0]
    iv, fi = inner
    d = point_triangle_distance(ov, iv[fi[:, 0]], iv[fi[:, 1]], iv[fi[:, 2]]).min(axis=1)
    a, b, c = iv[fi[:, 0]], iv[fi[:, 1]], iv[fi[:, 2]]
    normal = np.cross(b - a, c - a)
    outside = (np.einsum("tk,ptk->pt", normal, ov[:, None, :] - a) > tol.length * np.linalg.norm(normal, axis=1)).any(axis=1)
    return float(np.where(outside, d, 0.0).max()) if len(d) else 0.0
