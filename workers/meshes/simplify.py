"""Outlines as polygons in a plane's 2D frame, and their topology-preserving simplification.

A ring is cleaned of repeated and collinear vertices; a self-touching outline is repaired into valid
polygons. An LOD's polygons are the fine ones with holes of inscribed radius at most the tolerance t
dropped and every ring simplified by Douglas-Peucker at t, with fine vertices put back wherever an
edge would pass farther than t from those it replaces (:func:`restore_bound`); :func:`search` moves t
from its nominal value only to meet a face budget.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from tiles.tolerance import tol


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
        straight = np.abs(cross) <= tol.zero * scale  # the sine between the edges
        if not straight.any():
            return r
        r = r[~straight]
    return r if len(r) >= 3 else np.zeros((0, 2))


def polygons(geom: BaseGeometry) -> list[Polygon]:
    """The non-empty polygons of a geometry (Polygon, MultiPolygon or collection), in order."""
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    parts = getattr(geom, "geoms", [])
    return [q for g in parts for q in polygons(g)]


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
    parts = [poly] if poly.is_valid else polygons(shapely.make_valid(poly))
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


def inradii(polys: Sequence[Polygon], step: float) -> list[np.ndarray]:
    """Per polygon, an upper bound (H,) of each hole's inscribed-circle radius (estimate + ``step``)."""
    out = []
    for p in polys:
        if not p.interiors:
            out.append(np.zeros(0))
            continue
        holes = np.array([Polygon(r.coords) for r in p.interiors], dtype=object)
        mic = shapely.maximum_inscribed_circle(holes, tolerance=step)
        out.append(shapely.length(mic) + step)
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
    parts = polygons(simple)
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
class Choice:
    polys: list[Polygon]
    tol: float
    faces: int


def search(polys: list[Polygon], radii: list[np.ndarray], t_nom: float, lo: int, hi: int, t_max: float,
            steps: int) -> Choice:
    """The simplification at the tolerance nearest ``t_nom`` (in [0, t_max]) whose face count is in
    [lo, hi]; when none is found, the closest to the range."""
    cache: dict[float, Choice | None] = {}

    def at(t: float) -> Choice | None:
        if t not in cache:
            s = _simplify(polys, radii, t)
            cache[t] = None if s is None else Choice(s, t, face_count(s))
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
