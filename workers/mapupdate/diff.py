"""Comparing a re-survey with the map: which features are kept, moved, reshaped, removed or new.

:func:`diff_scan` registers the scan (workers/mapupdate/register.py), takes the scan's planes into the
map frame and matches them to the base version's (docs/updates.md, "Registration and matching"):

- **Region.** The update covers the scan's XY footprint: the union of the :attr:`DiffParams.region_cell_m`
  grid squares holding scan points, closed by one square, holes filled, its largest connected part
  (a concave polygon of axis-aligned edges, :attr:`PlaneDiff.region_xy`). Comparisons are made inside
  the region shrunk by :attr:`DiffParams.region_margin_m` (the scan's ragged edge is not a change).
  Base planes with less than :attr:`DiffParams.min_area_m2` inside are not judged: kept as they are.
- **Outlines** are compared in a 2D frame per base plane: XY for planes that are not steep
  (|n_z| ≥ 0.5), (horizontal along the plane, z) for walls; for a wall the region is the set of its
  horizontal positions inside the region's polygon.
- **Same feature**: normals within :attr:`DiffParams.angle_deg` (as lines), offsets within
  :attr:`DiffParams.offset_m`, and outlines inside the region overlapping by at least
  :attr:`DiffParams.overlap` of the smaller. Each scan plane joins the base plane it overlaps most
  (several scan planes may join one base plane). The feature is **reshaped** when the parts of either
  outline (the union of the joined scan planes' outlines, inside the region) farther than
  :attr:`DiffParams.outline_m` from the other cover more than :attr:`DiffParams.outline_area_m2`,
  else **kept**. Holes count: a footprint that appears in, disappears from or grows in the ground
  reshapes the ground.
- **Moved**: of the planes left, a base and a scan plane with normals within ``angle_deg``, offsets
  differing by more than ``offset_m`` and at most :attr:`DiffParams.move_max_m`, the scan plane's points
  lying more than ``offset_m`` off the base plane on average, outlines (the scan's projected onto the base
  plane) overlapping by :attr:`DiffParams.move_overlap` of the smaller, and the old place left: fewer than
  ``present_fraction`` of the base plane's map points inside the region have a scan point within
  ``present_m`` or half the move, whichever is less (a wall the scan still shows, but did not extract as a
  plane, has not moved onto a plane parallel to it); ``moved_m`` is that mean distance of the scan plane's
  points from the base plane.
- **Removed**: a judged base plane left without a partner, when fewer than
  :attr:`DiffParams.present_fraction` of its map points inside the region have a scan point within
  :attr:`DiffParams.present_m` (evidence that it is gone). With more, the scan still shows it: kept.
- **New**: a scan plane left without a partner, of :attr:`DiffParams.min_area_m2` inside the region,
  when fewer than ``present_fraction`` of its points have a base point within ``present_m``; it gets
  an id above every id the map has used. With more, the base had those points but no plane there:
  the scan plane is dropped (its points are not on a feature), as the base has it.

The new version's planes: kept ones are the base's, field for field (so their meshes come out
byte-identical); moved ones take the scan's geometry; a reshaped one keeps its equation and its
outline, with the change applied: the base outline minus the parts it lost, plus the parts it gained,
each the whole difference of the two outlines within 2 × ``outline_m`` of the parts that made it
reshaped (so the noise along the rest of the outline, which did not count, changes nothing). The
version's cloud is the base's points outside the region and the registered scan points inside it.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from scipy import ndimage
from scipy.spatial import cKDTree
from scipy.stats import poisson
from shapely.geometry import LineString, MultiPolygon, Polygon, box
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from schemas.errors import InputError
from tiles.layout import MapLayout
from workers.base import Progress, no_progress
from workers.mapupdate.register import RegisterParams, Registration, register_scan
from workers.planes import LABEL_NONE, Plane, PlaneParams, PlaneSet, extract_planes

CHANGES = ("kept", "moved", "reshaped", "removed", "new")
#: a plane is steep (a wall: compared in its own (horizontal, z) frame) when |n_z| is below this
STEEP_NZ = 0.5
#: fewest points a scan may have
MIN_SCAN_POINTS = 100
_FAR_M = 1.0e4


@dataclass(frozen=True)
class DiffParams:
    """How a scan is compared with the map (lengths in metres, areas in m², angles in degrees; see
    the module docstring for what each rule does).

    sigma_m: the sensor's noise, for plane extraction (as the map build's ``BuildParams.sigma_m``).
    register: the registration's parameters.
    evidence_p: a part of an outline missing from the other cloud counts only where that cloud's
        density on the plane makes so few points there at most this likely (docs/updates.md).
    first_new_id: the first id a new feature may take; None: one above every id in the base's planes
        and in every ``update.json`` of the map.
    """

    sigma_m: float = 0.05
    register: RegisterParams = field(default_factory=RegisterParams)
    region_cell_m: float = 2.0
    region_margin_m: float = 1.5
    min_area_m2: float = 2.0
    angle_deg: float = 3.0
    offset_m: float = 0.15
    overlap: float = 0.3
    outline_m: float = 0.5
    outline_area_m2: float = 1.2
    move_max_m: float = 3.0
    move_overlap: float = 0.5
    present_m: float = 0.3
    present_fraction: float = 0.5
    evidence_p: float = 0.01
    max_evidence_points: int = 2000
    first_new_id: int | None = None


@dataclass(frozen=True)
class FeatureChange:
    id: int
    change: str
    moved_m: float | None = None

    def to_json(self) -> dict:
        out: dict = {"id": int(self.id), "change": self.change}
        if self.moved_m is not None:
            out["moved_m"] = float(self.moved_m)
        return out


@dataclass
class PlaneDiff:
    """registration; changes: one per feature of base ∪ new, ascending id; planes: the new version's
    planes (ids = feature ids, ascending; labels index the new cloud); xyz (N, 3) float32 / rgb: the new
    version's cloud (map-local); region_xy (K, 2): the polygon the update covers; timings_s."""

    registration: Registration
    changes: list[FeatureChange]
    planes: PlaneSet
    xyz: np.ndarray
    rgb: np.ndarray | None
    region_xy: np.ndarray
    timings_s: dict = field(default_factory=dict)

    def changed_ids(self) -> set[int]:
        return {c.id for c in self.changes if c.change != "kept"}

    def by_change(self) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {c: [] for c in CHANGES}
        for c in self.changes:
            out[c.change].append(c.id)
        return out


# ----------------------------------------------------------------------------------------------
# geometry helpers


@dataclass(frozen=True)
class _Frame:
    """A plane's 2D frame: XY (non-steep) or (u along ``h``, z) for steep planes."""

    normal: np.ndarray
    offset: float
    steep: bool
    h: np.ndarray  # (2,) horizontal unit direction in the plane (steep planes)

    @staticmethod
    def of(normal, offset) -> _Frame:
        n = np.asarray(normal, float)
        steep = abs(n[2]) < STEEP_NZ
        h = np.array([-n[1], n[0]]) / max(math.hypot(n[0], n[1]), 1e-12)
        return _Frame(n, float(offset), steep, h)

    def to2d(self, pts: np.ndarray) -> np.ndarray:
        p = np.asarray(pts, float).reshape(-1, 3)
        if not self.steep:
            return p[:, :2].copy()
        return np.column_stack([p[:, :2] @ self.h, p[:, 2]])

    def to3d(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, float).reshape(-1, 2)
        n, d = self.normal, self.offset
        if not self.steep:
            z = -(n[0] * uv[:, 0] + n[1] * uv[:, 1] + d) / n[2]
            return np.column_stack([uv, z])
        nxy = n[:2]
        z = uv[:, 1]
        o = (-d - n[2] * z)[:, None] * nxy[None] / float(nxy @ nxy)
        return np.column_stack([o + uv[:, :1] * self.h[None], z])

    def area_scale(self) -> float:
        """True area = 2D area / this."""
        n = self.normal
        return math.hypot(n[0], n[1]) if self.steep else abs(n[2])

    def polygon(self, boundary, holes) -> BaseGeometry:
        ring = self.to2d(np.asarray(boundary, float))
        if len(ring) < 3:
            return Polygon()
        poly = Polygon(ring, [self.to2d(np.asarray(h, float)) for h in holes if len(h) >= 3])
        return poly if poly.is_valid else shapely.make_valid(poly).buffer(0)

    def region(self, region) -> BaseGeometry:
        """The part of this plane's 2D frame whose points lie over ``region`` (an XY polygon)."""
        if not self.steep:
            return region
        n, d = self.normal, self.offset
        o = -d * n[:2] / float(n[:2] @ n[:2])
        line = LineString([o - _FAR_M * self.h, o + _FAR_M * self.h])
        cut = line.intersection(region)
        boxes = []
        for g in getattr(cut, "geoms", [cut]):
            if g.is_empty or g.geom_type != "LineString":
                continue
            u = np.asarray(g.coords)[:, :2] @ self.h
            boxes.append(box(float(u.min()), -_FAR_M, float(u.max()), _FAR_M))
        return shapely.union_all(boxes) if boxes else Polygon()


def _largest(geom) -> Polygon:
    if geom.is_empty:
        return Polygon()
    if isinstance(geom, Polygon):
        return geom
    polys = [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]
    polys += [q for g in getattr(geom, "geoms", []) if isinstance(g, MultiPolygon) for q in g.geoms]
    return max(polys, key=lambda g: g.area) if polys else Polygon()


def _ring3d(frame: _Frame, poly: Polygon) -> tuple[np.ndarray, list[np.ndarray]]:
    poly = orient(poly, 1.0)
    ext = frame.to3d(np.asarray(poly.exterior.coords)[:-1])
    holes = [frame.to3d(np.asarray(r.coords)[:-1]) for r in poly.interiors]
    return ext, holes


def _unsupported(geom: BaseGeometry, frame: _Frame, own: np.ndarray, other: np.ndarray, fraction: float,
                 other_density: float, evidence_p: float) -> tuple[float, list[BaseGeometry]]:
    """(2D area, the parts) of the parts of ``geom`` where one cloud has the surface and the other not:
    the points ``other`` (on the plane) number fewer than ``fraction`` of the points ``own`` (on the
    plane), and so few that the other cloud's density on the plane (``other_density``, per 2D unit
    area) puts at most ``evidence_p`` of its surveys that low (Poisson): a sparse cloud's gaps are not
    evidence of a change."""
    if geom.is_empty:
        return 0.0, []
    own2, other2 = frame.to2d(own), frame.to2d(other)
    total, parts = 0.0, []
    for g in getattr(geom, "geoms", [geom]):
        if g.area <= 0:
            continue
        n_own = int(shapely.contains_xy(g, own2[:, 0], own2[:, 1]).sum())
        n_other = int(shapely.contains_xy(g, other2[:, 0], other2[:, 1]).sum())
        if n_own > 0 and n_other < fraction * n_own and poisson.cdf(n_other, other_density * g.area) <= evidence_p:
            total += g.area
            parts.append(g)
    return total, parts


def _density(geom: BaseGeometry, frame: _Frame, pts: np.ndarray) -> float:
    """Points of ``pts`` (on the plane) inside ``geom`` per 2D unit area of it."""
    if geom.is_empty or geom.area <= 0:
        return 0.0
    uv = frame.to2d(pts)
    return float(shapely.contains_xy(geom, uv[:, 0], uv[:, 1]).sum()) / float(geom.area)


def _edit(exact: BaseGeometry, counted: list[BaseGeometry], reach_m: float) -> BaseGeometry:
    """The parts of ``exact`` (an outline's difference from the other) within ``reach_m`` of the
    ``counted`` parts: a change's whole extent, not the noise along the rest of the outline."""
    if not counted:
        return Polygon()
    return shapely.intersection(exact, shapely.union_all(counted).buffer(reach_m))


def region_polygon(xy: np.ndarray, cell: float) -> Polygon:
    """The union of the ``cell`` grid squares holding points of ``xy`` (N, 2), closed by one square,
    holes filled, its largest connected part."""
    lo = np.floor(xy.min(axis=0) / cell) * cell - cell
    ij = np.floor((xy - lo) / cell).astype(np.int64)
    shape = ij.max(axis=0) + 2
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    grid = ndimage.binary_closing(grid, structure=np.ones((3, 3), bool)) | grid
    grid = ndimage.binary_fill_holes(grid)
    lab, n = ndimage.label(grid)
    if n > 1:
        sizes = ndimage.sum(grid, lab, index=np.arange(1, n + 1))
        grid = lab == 1 + int(np.argmax(sizes))
    ii, jj = np.nonzero(grid)
    cells = shapely.box(lo[0] + ii * cell, lo[1] + jj * cell, lo[0] + (ii + 1) * cell, lo[1] + (jj + 1) * cell)
    poly = _largest(shapely.union_all(cells))
    out = Polygon(poly.exterior).simplify(0.0)
    return out if isinstance(out, Polygon) else Polygon(poly.exterior)


def _transform_plane(p: Plane, m: np.ndarray) -> Plane:
    r, t = m[:3, :3], m[:3, 3]
    n = r @ np.asarray(p.normal, float)
    return Plane(id=p.id, normal=n, offset=float(p.offset - n @ t), inliers=p.inliers, area=p.area,
                 boundary=np.asarray(p.boundary, float) @ r.T + t, holes=[np.asarray(h, float) @ r.T + t for h in p.holes],
                 rms=p.rms, point_indices=p.point_indices)


def _used_ids(map_dir: Path, base_ids: list[int]) -> int:
    """One more than every feature id the map has used (its planes, every update.json of the map)."""
    import tiles.layout as lay

    versions, update = getattr(lay, "VERSIONS_DIR", "versions"), getattr(lay, "UPDATE_FILE", "update.json")
    root = map_dir.parent.parent if map_dir.parent.name == versions else map_dir
    top = max(base_ids, default=-1)
    reports = [map_dir / update, *sorted((root / versions).glob(f"*/{update}"))]
    for f in reports:
        if f.is_file():
            doc = json.loads(f.read_text())
            top = max([top, *(int(x["id"]) for x in doc.get("features", []))])
    return top + 1


# ----------------------------------------------------------------------------------------------
# the diff


def _present(points: np.ndarray, tree: cKDTree, radius: float, limit: int) -> float:
    """Fraction of ``points`` (subsampled evenly to ``limit``) with a point of ``tree`` within ``radius``."""
    if len(points) == 0:
        return 0.0
    pts = points[:: max(1, math.ceil(len(points) / limit))]
    d, _ = tree.query(pts, distance_upper_bound=radius)
    return float(np.isfinite(d).mean())


def diff_scan(map_dir: Path, scan_xyz: np.ndarray, scan_rgb: np.ndarray | None,
              params: DiffParams = DiffParams(), progress: Progress = no_progress) -> PlaneDiff:
    """Compare a scan (N, 3, map-local frame) with the map in ``map_dir`` (a complete map directory:
    cloud/ and planes/ are read). See the module docstring for the rules."""
    from workers.pipeline import load_cloud, load_planes

    p = params
    map_dir = Path(map_dir)
    scan = np.asarray(scan_xyz)
    if scan.ndim != 2 or scan.shape[1] != 3 or len(scan) < MIN_SCAN_POINTS:
        raise InputError(f"the scan must be an (N, 3) array of at least {MIN_SCAN_POINTS} points",
                         code="invalid_scan", details={"shape": list(scan.shape)})
    if not np.isfinite(scan).all():
        raise InputError("the scan has NaN or infinite coordinates", code="non_finite_points")
    if scan_rgb is not None and np.asarray(scan_rgb).shape != scan.shape:
        raise InputError("the scan's colours must be (N, 3), one per point", code="invalid_scan_rgb",
                         details={"shape": list(np.asarray(scan_rgb).shape)})
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    bxyz, brgb, _meta = load_cloud(map_dir)
    bxyz = np.asarray(bxyz)
    blabels = np.load(MapLayout(map_dir).planes / "labels.npy")
    base = load_planes(map_dir).planes
    scan = scan.astype(np.float64)
    pparams = PlaneParams(sigma_m=p.sigma_m)
    progress("diff", 0.0)
    splanes_raw = extract_planes(scan, pparams)
    timings["scan_planes"] = time.perf_counter() - t0
    t = time.perf_counter()
    reg = register_scan(base, bxyz, blabels, scan, splanes_raw, p.register, pparams)
    timings["register"] = time.perf_counter() - t
    progress("diff", 0.5)
    t = time.perf_counter()
    sxyz = reg.apply(scan)
    splanes = [_transform_plane(q, reg.matrix) for q in splanes_raw.planes]

    region = region_polygon(sxyz[:, :2], p.region_cell_m)
    inner = region.buffer(-p.region_margin_m)
    region_xy = np.asarray(region.exterior.coords)[:-1]
    # the base's points over the region's box (every comparison below looks only there)
    rlo, rhi = region_xy.min(axis=0) - 1.0, region_xy.max(axis=0) + 1.0
    near = np.flatnonzero(((bxyz[:, :2] >= rlo) & (bxyz[:, :2] <= rhi)).all(axis=1))
    nxyz, nlabels = bxyz[near], blabels[near]

    # base planes: their frame, outline, part inside
    frames = [_Frame.of(b.normal, b.offset) for b in base]
    bpoly = [f.polygon(b.boundary, b.holes) for f, b in zip(frames, base, strict=True)]
    bregion = [f.region(inner) for f in frames]
    bin_ = [bp.intersection(r) for bp, r in zip(bpoly, bregion, strict=True)]
    judged = [g.area / f.area_scale() >= p.min_area_m2 for g, f in zip(bin_, frames, strict=True)]

    bn = np.array([b.normal for b in base], float).reshape(-1, 3)
    bd = np.array([b.offset for b in base], float)
    sn = np.array([q.normal for q in splanes], float).reshape(-1, 3)
    sd = np.array([q.offset for q in splanes], float)
    dot = sn @ bn.T  # (S, B)
    sign = np.where(dot < 0, -1.0, 1.0)
    cos_ang = np.abs(dot)
    doff = np.abs(sd[:, None] - sign * bd[None, :])
    near_ang = cos_ang >= math.cos(math.radians(p.angle_deg))

    def proj(k: int, j: int) -> BaseGeometry:
        """Scan plane j's outline in base plane k's frame."""
        q = splanes[j]
        return frames[k].polygon(q.boundary, q.holes)

    # same feature: a scan plane joins every base plane it overlaps enough (a plane split in one
    # extraction and whole in the other), its points go to the one it overlaps most
    partner = np.full(len(splanes), -1, dtype=np.int64)
    best_area = np.zeros(len(splanes))
    joined: dict[int, list[int]] = {}
    for j, k in np.argwhere(near_ang & (doff <= p.offset_m)):
        if not judged[k]:
            continue
        sp = proj(k, j).intersection(bregion[k])
        if sp.is_empty:
            continue
        inter = sp.intersection(bin_[k]).area
        if inter >= p.overlap * min(sp.area, bin_[k].area):
            joined.setdefault(int(k), []).append(int(j))
            if inter > best_area[j]:
                partner[j], best_area[j] = k, inter
    change: dict[int, str] = {}
    moved_m: dict[int, float] = {}
    edits: dict[int, tuple[BaseGeometry, BaseGeometry]] = {}  # reshaped: (area lost, area gained)
    sharing: dict[int, set[int]] = {}
    for k, js in joined.items():
        for j in js:
            sharing.setdefault(j, set()).add(k)
    for k, js in joined.items():
        was = bin_[k]
        now = shapely.union_all([proj(k, j) for j in js]).intersection(bregion[k])
        others = {o for j in js for o in sharing[j]} - {k}
        if others:  # the parts of the scan plane that are other base planes' (same plane, split in the base)
            now = now.difference(shapely.union_all([frames[k].polygon(base[o].boundary, base[o].holes) for o in others]))
        lost, gained = was.difference(now.buffer(p.outline_m)), now.difference(was.buffer(p.outline_m))
        extra = (lost.area + gained.area) / frames[k].area_scale()
        if extra > p.outline_area_m2:
            # only the parts the clouds bear out: the other cloud has (almost) no points on the plane there
            thr = 4.0 * p.sigma_m
            on_b = nxyz[np.abs(nxyz @ bn[k] + bd[k]) <= thr]
            on_s = sxyz[np.abs(sxyz @ bn[k] + bd[k]) <= thr]
            both = shapely.intersection(was, now)  # where both clouds have the surface: their densities
            a_lost, lost_parts = _unsupported(lost, frames[k], on_b, on_s, p.present_fraction,
                                              _density(both, frames[k], on_s), p.evidence_p)
            a_gained, gained_parts = _unsupported(gained, frames[k], on_s, on_b, p.present_fraction,
                                                  _density(both, frames[k], on_b), p.evidence_p)
            extra = (a_lost + a_gained) / frames[k].area_scale()
            if extra > p.outline_area_m2:
                reach = 2.0 * p.outline_m
                edits[k] = (_edit(was.difference(now), lost_parts, reach), _edit(now.difference(was), gained_parts, reach))
        change[k] = "reshaped" if extra > p.outline_area_m2 else "kept"

    # moved: base and scan planes left over, parallel, offset apart, outlines overlapping
    free_s = [j for j in range(len(splanes)) if j not in sharing]
    free_b = [k for k in range(len(base)) if judged[k] and k not in joined]
    stree = cKDTree(sxyz)

    def own_points(k: int) -> np.ndarray:
        """The base plane's points in the region's interior."""
        own = np.flatnonzero(nlabels == base[k].id)
        return own[shapely.contains_xy(inner, nxyz[own, 0], nxyz[own, 1])]

    pairs = []
    for k in free_b:
        for j in free_s:
            if not near_ang[j, k] or not (p.offset_m < doff[j, k] <= p.move_max_m):
                continue
            # the scan plane's points themselves off the base plane (descriptors of slightly turned planes
            # differ by more than their points do, far from the origin)
            shift = abs(float(np.mean(sxyz[splanes[j].point_indices] @ bn[k] + bd[k])))
            if not p.offset_m < shift:
                continue
            # a plane that moved left its old place: the scan has (almost) no points there, within half
            # the move (a wall the scan holds but did not extract as a plane has not moved to a plane
            # parallel to it)
            own = own_points(k)
            if len(own) >= 3 and _present(nxyz[own].astype(np.float64), stree, min(p.present_m, shift / 2),
                                          p.max_evidence_points) >= p.present_fraction:
                continue
            sp = proj(k, j).intersection(bregion[k])
            inter = sp.intersection(bin_[k]).area
            if sp.area > 0 and inter >= p.move_overlap * min(sp.area, bin_[k].area):
                pairs.append((inter, k, j))
    moved_to: dict[int, int] = {}
    used_s: set[int] = set()
    for _inter, k, j in sorted(pairs, reverse=True):
        if k in moved_to or j in used_s:
            continue
        moved_to[k] = j
        used_s.add(j)
        pts = sxyz[splanes[j].point_indices]
        moved_m[k] = float(abs(np.mean(pts @ bn[k] + bd[k])))
        change[k] = "moved"
    timings["match"] = time.perf_counter() - t
    progress("diff", 0.7)

    # removed: judged base planes left over whose points the scan no longer shows
    t = time.perf_counter()
    btree = cKDTree(nxyz)
    inside_b = np.zeros(len(bxyz), bool)
    inside_b[near] = shapely.contains_xy(region, nxyz[:, 0], nxyz[:, 1])
    for k in free_b:
        if k in moved_to:
            continue
        own = own_points(k)
        frac = _present(nxyz[own].astype(np.float64), stree, p.present_m, p.max_evidence_points)
        change[k] = "removed" if len(own) >= 3 and frac < p.present_fraction else "kept"
    # new: scan planes left over on points the base did not have
    new_of: dict[int, int] = {}
    next_id = p.first_new_id if p.first_new_id is not None else _used_ids(map_dir, [int(b.id) for b in base])
    new_js = []
    for j in free_s:
        if j in used_s:
            continue
        q = splanes[j]
        fr = _Frame.of(q.normal, q.offset)
        area_in = fr.polygon(q.boundary, q.holes).intersection(fr.region(inner)).area / fr.area_scale()
        if area_in < p.min_area_m2:
            continue
        frac = _present(sxyz[q.point_indices], btree, p.present_m, p.max_evidence_points)
        if frac < p.present_fraction:
            new_js.append(j)
    for j in sorted(new_js, key=lambda j: (-splanes[j].inliers, j)):
        new_of[j] = next_id
        next_id += 1
    timings["evidence"] = time.perf_counter() - t
    progress("diff", 0.85)

    # the new version: cloud, labels, planes
    t = time.perf_counter()
    inside_s = shapely.contains_xy(region, sxyz[:, 0], sxyz[:, 1])
    keep_b = np.flatnonzero(~inside_b)
    keep_s = np.flatnonzero(inside_s)
    xyz = np.concatenate([bxyz[keep_b].astype(np.float32), sxyz[keep_s].astype(np.float32)])
    rgb = None
    if brgb is not None and scan_rgb is not None:
        rgb = np.concatenate([np.asarray(brgb)[keep_b], np.asarray(scan_rgb, dtype=np.uint8)[keep_s]])
    status = {int(b.id): change.get(k, "kept") for k, b in enumerate(base)}
    ids_of_base = np.array([int(b.id) for b in base], dtype=np.int64)
    # base part: labels of features still there
    lab_b = blabels[keep_b].astype(np.int64)
    gone = np.array([i for i, c in status.items() if c == "removed"], dtype=np.int64)
    lab_b[np.isin(lab_b, gone)] = LABEL_NONE
    # scan part: scan plane -> feature
    s_to_f = np.full(len(splanes) + 1, LABEL_NONE, dtype=np.int64)
    for j, k in enumerate(partner):
        if k >= 0:
            s_to_f[j] = ids_of_base[k]
    for k, j in moved_to.items():
        s_to_f[j] = ids_of_base[k]
    for j, fid in new_of.items():
        s_to_f[j] = fid
    lab_s = s_to_f[np.where(splanes_raw.labels[keep_s] >= 0, splanes_raw.labels[keep_s], len(splanes))]
    labels = np.concatenate([lab_b, lab_s]).astype(np.int32)
    order = np.argsort(labels, kind="stable")
    cuts = np.searchsorted(labels[order], np.arange(int(labels.max(initial=-1)) + 2))

    def members(fid: int) -> np.ndarray:
        return np.sort(order[cuts[fid]:cuts[fid + 1]]) if fid + 1 < len(cuts) else np.zeros(0, np.int64)

    out: list[Plane] = []
    for k, b in enumerate(base):
        c = status[int(b.id)]
        if c == "removed":
            continue
        idx = members(int(b.id))
        if c == "kept":
            out.append(Plane(id=int(b.id), normal=np.asarray(b.normal, float), offset=float(b.offset),
                             inliers=int(b.inliers), area=float(b.area), boundary=np.asarray(b.boundary, float),
                             holes=[np.asarray(h, float) for h in b.holes], rms=float(b.rms), point_indices=idx))
            continue
        if c == "moved":
            q = splanes[moved_to[k]]
            out.append(Plane(id=int(b.id), normal=np.asarray(q.normal, float), offset=float(q.offset),
                             inliers=len(idx), area=float(q.area), boundary=np.asarray(q.boundary, float),
                             holes=[np.asarray(h, float) for h in q.holes], rms=float(q.rms), point_indices=idx))
            continue
        # reshaped: the base plane and outline with the change the clouds bear out applied, so the
        # outline stays the base's wherever the scan agrees with it
        fr = frames[k]
        lost_xy, gained_xy = edits[k]
        poly = _largest(shapely.union(bpoly[k].difference(lost_xy), gained_xy).buffer(0))
        ring, holes = _ring3d(fr, poly)
        out.append(Plane(id=int(b.id), normal=np.asarray(b.normal, float), offset=float(b.offset),
                         inliers=len(idx), area=poly.area / fr.area_scale(), boundary=ring, holes=holes,
                         rms=float(b.rms), point_indices=idx))
    for j, fid in new_of.items():
        q = splanes[j]
        out.append(Plane(id=fid, normal=np.asarray(q.normal, float), offset=float(q.offset), inliers=len(members(fid)),
                         area=float(q.area), boundary=np.asarray(q.boundary, float),
                         holes=[np.asarray(h, float) for h in q.holes], rms=float(q.rms), point_indices=members(fid)))
    out.sort(key=lambda q: q.id)
    changes = [FeatureChange(int(b.id), status[int(b.id)], moved_m.get(k)) for k, b in enumerate(base)]
    changes += [FeatureChange(fid, "new") for fid in new_of.values()]
    changes.sort(key=lambda c: c.id)
    timings["version"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    progress("diff", 1.0)
    return PlaneDiff(registration=reg, changes=changes, planes=PlaneSet(out, labels, dict(timings)),
                     xyz=xyz, rgb=rgb, region_xy=region_xy, timings_s={k: round(v, 3) for k, v in timings.items()})
