"""Planes tile by tile: extraction on a tile's core + margin, each plane kept on its core, and the
parts of one plane cut by tile borders merged back into one plane.

Per tile (:func:`tile_planes`, a task): :func:`workers.planes.extract_planes` on the core and margin
points; every plane is cut to the tile's core: its core inliers (a point's label only ever comes from
the tile whose core holds it), their moments (count, centroid, scatter) and its outline clipped to the
core's prism (exactly, in the plane's frame). A plane with no core inlier belongs to a neighbour.

Merge (:func:`merge_parts`): two *cut* parts (an outline that left its core) of neighbouring tiles are
one plane when their normals agree within ``merge_angle_deg``, each centroid lies within the
threshold of the other's plane, and their outlines come within ``touch_m`` of each other; parts are
grouped transitively (a ground plane crossing every tile is one plane). A group's plane is the least
squares plane of its pooled moments (exact: the moments of disjoint point sets add), its outline the
union of the parts' outlines on that plane, and it is kept when it has ``min_points`` inliers and
``min_area_m2`` of outline, as a single-tile extraction keeps its planes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import shapely
from shapely import Polygon
from shapely.geometry.polygon import orient

from workers import outline as ol
from workers.planes import PlaneParams, extract_planes
from workers.planes.fit import orient_planes, sorted_unique
from workers.planes.model import Piece
from workers.planes.terrain import _quantile_by, _structures, terrain_height
from workers.tiled.grid import read_tile


@dataclass
class Part:
    """One plane of one tile, cut to the tile's core (see the module doc)."""

    tile: int
    local: int  # its number in the tile's part labels
    count: int
    first: int  # smallest cloud index of its core inliers (ties in the final numbering)
    centroid: np.ndarray
    scatter: np.ndarray  # (3, 3) sum of (p - centroid)(p - centroid)^T over its core inliers
    normal: np.ndarray
    offset: float
    rms: float
    area: float
    boundary: np.ndarray
    holes: list[np.ndarray] = field(default_factory=list)
    cut: bool = False


@dataclass(frozen=True)
class PlaneTask:
    spill_dir: Path
    tile: int
    core: tuple[float, float, float, float]
    params: PlaneParams
    #: the sides (x_lo, y_lo, x_hi, y_hi) of the tile's view (core + margin) where the map goes on
    view: tuple[float, float, float, float] = (-math.inf, -math.inf, math.inf, math.inf)


#: a structure whose points come this close to where the tile's view cuts the map is not seen whole
EDGE_M = 1.0


def drop_small_objects_in_view(xyz: np.ndarray, planes: list, params: PlaneParams,
                               view: tuple[float, float, float, float]) -> list:
    """:func:`workers.planes.terrain.drop_small_objects` on one tile's view, judging only structures the
    view holds whole: a structure reaching within :data:`EDGE_M` of a side where the view cuts the map
    (``view``: that side's coordinate, or ±inf where the map ends) may be larger than the view shows,
    so its planes are kept here and the tile whose core holds the rest of it decides."""
    if params.min_object_m2 <= 0 or not planes:
        return planes
    pieces = [Piece(idx=np.asarray(p.point_indices), normal=np.asarray(p.normal), offset=float(p.offset),
                    rms=float(p.rms), area=float(p.area), boundary=np.asarray(p.boundary), holes=list(p.holes))
              for p in planes]
    above, terrain = terrain_height(xyz, pieces)
    rest = np.flatnonzero(~terrain & (above > 0.25) & np.isfinite(above))
    rest = rest[:: max(1, rest.size // 1_000_000)]
    if rest.size == 0:
        return planes
    lab_rest, footprint, count = _structures(xyz[rest], 0.5)
    counted = lab_rest >= 0
    height = _quantile_by(above[rest][counted], lab_rest[counted], count, 0.98)
    xy = xyz[rest][counted, :2]
    lab_c = lab_rest[counted]
    lo = np.full((count, 2), np.inf)
    hi = np.full((count, 2), -np.inf)
    for a in range(2):
        np.minimum.at(lo[:, a], lab_c, xy[:, a])
        np.maximum.at(hi[:, a], lab_c, xy[:, a])
    x_lo, y_lo, x_hi, y_hi = view
    cut = (lo[:, 0] <= x_lo + EDGE_M) | (lo[:, 1] <= y_lo + EDGE_M) | (hi[:, 0] >= x_hi - EDGE_M) \
        | (hi[:, 1] >= y_hi - EDGE_M)
    label = np.full(xyz.shape[0], -1, dtype=np.int64)
    label[rest] = lab_rest
    out = []
    for plane, p in zip(planes, pieces, strict=True):
        labs = sorted_unique(label[p.idx])
        labs = labs[labs >= 0]
        small = labs.size > 0 and not cut[labs].any() and footprint[labs].sum() < params.min_object_m2 \
            and height[labs].max() <= params.max_object_height_m
        if not small:
            out.append(plane)
    return out


@dataclass(frozen=True)
class MergedPlane:
    """A plane of the map (the fields of ``workers.planes.Plane`` the artefacts need)."""

    id: int
    normal: np.ndarray
    offset: float
    inliers: int
    area: float
    boundary: np.ndarray
    holes: list[np.ndarray]
    rms: float
    point_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def _clip_region(normal: np.ndarray, origin: np.ndarray, u: np.ndarray, v: np.ndarray, uv_lo: np.ndarray,
                 uv_hi: np.ndarray, core: tuple[float, float, float, float]) -> Polygon | None:
    """The core's prism ``x_lo <= x < x_hi, y_lo <= y < y_hi`` on the plane, in its (u, v) frame, within
    the box [uv_lo, uv_hi] (a convex polygon, Sutherland-Hodgman); None when empty."""
    poly = np.array([[uv_lo[0], uv_lo[1]], [uv_hi[0], uv_lo[1]], [uv_hi[0], uv_hi[1]], [uv_lo[0], uv_hi[1]]])
    x_lo, y_lo, x_hi, y_hi = core
    halfspaces = []  # a . p <= b
    if math.isfinite(x_lo):
        halfspaces.append((np.array([-1.0, 0.0, 0.0]), -x_lo))
    if math.isfinite(x_hi):
        halfspaces.append((np.array([1.0, 0.0, 0.0]), x_hi))
    if math.isfinite(y_lo):
        halfspaces.append((np.array([0.0, -1.0, 0.0]), -y_lo))
    if math.isfinite(y_hi):
        halfspaces.append((np.array([0.0, 1.0, 0.0]), y_hi))
    for a, b in halfspaces:
        alpha, beta, gamma = float(a @ u), float(a @ v), float(b - a @ origin)
        value = poly @ np.array([alpha, beta]) - gamma  # <= 0 inside
        if (value <= 0).all():
            continue
        if (value > 0).all():
            return None
        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            vp, vq = value[i], value[(i + 1) % len(poly)]
            if vp <= 0:
                out.append(p)
            if (vp <= 0) != (vq <= 0):
                out.append(p + (q - p) * (vp / (vp - vq)))
        poly = np.array(out)
        if len(poly) < 3:
            return None
    return Polygon(poly)


def _polygon_uv(boundary: np.ndarray, holes: list[np.ndarray], origin: np.ndarray, u: np.ndarray,
                v: np.ndarray) -> Polygon:
    poly = Polygon(ol.to_plane(boundary, origin, u, v), [ol.to_plane(h, origin, u, v) for h in holes])
    return poly if poly.is_valid else shapely.make_valid(poly).buffer(0)


def _largest(geom) -> Polygon | None:
    polys = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, Polygon) and not g.is_empty]
    return max(polys, key=lambda g: g.area) if polys else None


def _tidy(poly: Polygon, min_hole_m2: float, gap: float) -> Polygon:
    """``poly`` with the holes a mesh cannot take filled: those under ``min_hole_m2`` and those within
    ``gap`` of the outer ring or of another hole (a union of cut outlines can leave rings touching)."""
    shell = Polygon(poly.exterior)
    holes = [Polygon(r) for r in poly.interiors]
    keep = []
    for i, h in enumerate(holes):
        if h.area < min_hole_m2 or h.exterior.distance(shell.exterior) <= gap:
            continue
        if any(h.exterior.distance(o.exterior) <= gap for j, o in enumerate(holes) if j != i):
            continue
        keep.append(np.asarray(h.exterior.coords))
    return Polygon(np.asarray(shell.exterior.coords), keep)


def _rings(poly: Polygon, origin: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], float]:
    """(boundary (K, 3) counter-clockwise seen from the normal, holes clockwise, area) of a uv polygon."""
    poly = orient(poly, 1.0)
    outer = np.asarray(poly.exterior.coords)[:-1]
    holes = [ol.to_space(np.asarray(r.coords)[:-1], origin, u, v) for r in poly.interiors]
    return ol.to_space(outer, origin, u, v), holes, float(poly.area)


@dataclass(frozen=True)
class SurfaceTask:
    spill_dir: Path
    tile: int


def tile_surface(task: SurfaceTask) -> tuple[int, int]:
    """(core points, occupied 1 m cells of the core) of one tile: its share of the map's surface, from
    which :func:`map_voxel_edge` picks the voxel edge every tile extracts planes with."""
    from workers.planes.regions import _occupied_cells

    xyz, idx, _ = read_tile(task.spill_dir, task.tile, False)
    core = xyz[idx >= 0].astype(np.float64)
    if len(core) == 0:
        return 0, 0
    core -= np.floor([core[:, k].min() for k in range(3)]) - 1.0
    return int(len(core)), _occupied_cells(core, 1.0)


def map_voxel_edge(points: int, occupied: int, params: PlaneParams) -> float:
    """The voxel edge :func:`workers.planes.regions.voxel_size` picks for the whole map, from its points
    and its occupied 1 m cells summed over the tiles (so every tile uses the map's edge, as the
    single-tile build does)."""
    if params.voxel_m is not None:
        return float(params.voxel_m)
    density = points / max(occupied, 1)
    lo, hi = params.voxel_range_m
    edge = max(math.sqrt(params.voxel_points / (9.0 * density)), math.sqrt(occupied / params.max_voxels))
    return float(min(max(edge, lo), hi))


def tile_planes(task: PlaneTask) -> tuple[list[Part], float]:
    """The parts of tile ``task.tile`` (see the module doc), and the seconds its extraction took; writes
    ``t<k>.part`` (M,) int32 into the spill folder: each spill row's part number (-1: none or margin)."""
    import time

    t0 = time.perf_counter()
    xyz, idx, _rgb = read_tile(task.spill_dir, task.tile, False)
    labels = np.full(len(xyz), -1, dtype=np.int32)
    parts: list[Part] = []
    if len(xyz):
        found = extract_planes(xyz, replace(task.params, min_object_m2=0.0))
        pts64 = xyz.astype(np.float64)
        kept = drop_small_objects_in_view(pts64, found.planes, task.params, task.view)
        is_core = idx >= 0
        for plane in kept:
            rows = np.asarray(plane.point_indices)
            rows = rows[is_core[rows]]
            if rows.size == 0:
                continue
            pts = xyz[rows].astype(np.float64)
            centroid = pts.mean(axis=0)
            rel = pts - centroid
            scatter = rel.T @ rel
            normal = np.asarray(plane.normal, dtype=np.float64)
            offset = float(plane.offset)
            origin = -offset * normal
            u, v = ol.plane_basis(normal)
            poly = _polygon_uv(plane.boundary, plane.holes, origin, u, v)
            bxy = np.asarray(plane.boundary)[:, :2]
            x_lo, y_lo, x_hi, y_hi = task.core
            inside = bool(((bxy[:, 0] >= x_lo) & (bxy[:, 0] < x_hi) & (bxy[:, 1] >= y_lo) & (bxy[:, 1] < y_hi)).all())
            cut = not inside or rows.size < plane.inliers
            boundary, holes, area = np.asarray(plane.boundary), list(plane.holes), float(plane.area)
            if cut:
                lo, hi = np.array(poly.bounds[:2]) - 1.0, np.array(poly.bounds[2:]) + 1.0
                region = _clip_region(normal, origin, u, v, lo, hi, task.core)
                clipped = _largest(poly.intersection(region)) if region is not None else None
                if clipped is None or clipped.area <= 0:
                    boundary, holes, area = np.zeros((0, 3)), [], 0.0
                else:
                    boundary, holes, area = _rings(clipped, origin, u, v)
            dist = rel @ normal + (centroid @ normal + offset)
            labels[rows] = len(parts)
            parts.append(Part(tile=task.tile, local=len(parts), count=int(rows.size), first=int(idx[rows].min()),
                              centroid=centroid, scatter=scatter, normal=normal, offset=offset,
                              rms=float(np.sqrt(np.mean(dist * dist))), area=area, boundary=boundary, holes=holes,
                              cut=cut))
    labels.tofile(task.spill_dir / f"t{task.tile}.part")
    return parts, time.perf_counter() - t0


class _Union:
    def __init__(self, n: int):
        self.parent = list(range(n))

    def find(self, a: int) -> int:
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def join(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def same_plane(a: Part, b: Part, params: PlaneParams, touch_m: float) -> bool:
    """Whether cut parts ``a`` and ``b`` of neighbouring tiles are one plane (predicate: module doc)."""
    if a.boundary.shape[0] < 3 or b.boundary.shape[0] < 3:
        return False
    if abs(float(a.normal @ b.normal)) < math.cos(math.radians(params.merge_angle_deg)):
        return False
    thr = params.threshold
    if abs(float(a.normal @ b.centroid) + a.offset) > thr or abs(float(b.normal @ a.centroid) + b.offset) > thr:
        return False
    origin = -a.offset * a.normal
    u, v = ol.plane_basis(a.normal)
    pa = _polygon_uv(a.boundary, a.holes, origin, u, v)
    pb = _polygon_uv(b.boundary, b.holes, origin, u, v)
    return bool(pa.distance(pb) <= touch_m)


def merge_parts(parts: list[Part], neighbours: dict[int, list[int]], params: PlaneParams,
                touch_m: float) -> tuple[list[MergedPlane], dict[tuple[int, int], int]]:
    """The map's planes from every tile's parts, numbered by inliers (most first, then by smallest
    cloud index), and ``{(tile, local part): plane id}`` (parts of dropped planes are absent)."""
    uf = _Union(len(parts))
    by_tile: dict[int, list[int]] = {}
    for i, p in enumerate(parts):
        if p.cut:
            by_tile.setdefault(p.tile, []).append(i)
    for tile, members in by_tile.items():
        for other in neighbours.get(tile, []):
            if other <= tile:
                continue
            for i in members:
                for j in by_tile.get(other, []):
                    if uf.find(i) != uf.find(j) and same_plane(parts[i], parts[j], params, touch_m):
                        uf.join(i, j)
    groups: dict[int, list[int]] = {}
    for i in range(len(parts)):
        groups.setdefault(uf.find(i), []).append(i)
    cands = []
    for members in groups.values():
        ps = [parts[i] for i in members]
        if len(ps) == 1 and not ps[0].cut:
            p = ps[0]
            cands.append((p.count, p.first, p.normal, p.offset, p.rms, p.area, p.boundary, p.holes, members))
            continue
        n = sum(p.count for p in ps)
        centroid = sum(p.count * p.centroid for p in ps) / n
        scatter = sum(p.scatter + p.count * np.outer(p.centroid - centroid, p.centroid - centroid) for p in ps)
        w, vec = np.linalg.eigh(scatter / n)
        normal = vec[:, 0]
        offset = -float(normal @ centroid)
        n_o, d_o = orient_planes(normal, np.array([offset]))
        normal, offset = n_o[0], float(d_o[0])
        rms = math.sqrt(max(float(w[0]), 0.0))
        origin = -offset * normal
        u, v = ol.plane_basis(normal)
        eps = touch_m / 2.0
        polys = [_polygon_uv(p.boundary, p.holes, origin, u, v).buffer(eps, join_style="mitre")
                 for p in ps if p.boundary.shape[0] >= 3]
        merged = _largest(shapely.union_all(polys).buffer(-eps, join_style="mitre")) if polys else None
        if merged is None:
            continue
        merged = _largest(shapely.make_valid(_tidy(merged.simplify(eps / 4), params.min_area_m2, eps)))  # type: ignore[arg-type]
        if merged is None:
            continue
        boundary, holes, area = _rings(merged, origin, u, v)
        cands.append((n, min(p.first for p in ps), normal, offset, rms, area, boundary, holes, members))
    cands = [c for c in cands if c[0] >= params.min_points and c[5] >= params.min_area_m2]
    cands.sort(key=lambda c: (-c[0], c[1]))
    planes: list[MergedPlane] = []
    mapping: dict[tuple[int, int], int] = {}
    for k, (n, _first, normal, offset, rms, area, boundary, holes, members) in enumerate(cands):
        planes.append(MergedPlane(id=k, normal=np.asarray(normal, dtype=np.float64), offset=float(offset),
                                  inliers=int(n), area=float(area), boundary=np.asarray(boundary, dtype=np.float64),
                                  holes=[np.asarray(h, dtype=np.float64) for h in holes], rms=float(rms)))
        for i in members:
            mapping[(parts[i].tile, parts[i].local)] = k
    return planes, mapping
