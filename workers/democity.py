"""A procedural urban training village sampled like a LiDAR survey, with exact ground truth.

The village follows the pattern of a combined-arms collective training facility (a MOUT site): a
main street canyon between two rows of 2–4 storey buildings facing each other across 12–16 m,
cross streets cutting the rows into blocks, a rear row of halls behind back lanes, flat and gable
roofs, a slightly sloped ground plane, trees and vehicles. Every wall, roof facet and the ground is
a planar polygon recorded in the truth; trees and vehicles are recorded as clutter objects.

Frames. The layout is built in a *site* frame (x along the main street, y across it, z up, metres,
origin at the south-west corner of the site on the ground plane), turned by ``rotation_deg`` about
z into the *local* frame and shifted by :data:`FRAME_ORIGIN` (UTM zone 18N, EPSG:32618, near Fort
Indiantown Gap, Pennsylvania) into the *absolute* frame of the cloud: ``absolute = local + origin``.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas.errors import InputError

FRAME_ORIGIN: tuple[float, float, float] = (365_400.0, 4_477_300.0, 150.0)
CRS = "EPSG:32618"
TRUTH_SCHEMA = "navtiles.demo_city.truth/1"
STOREY_M = 3.0
MIN_POINTS, MAX_POINTS = 100_000, 5_000_000
MAX_SIGMA_M = 0.5
MAX_OUTLIER_FRACTION = 0.1
SIZE_LIMITS_M = ((100.0, 600.0), (80.0, 400.0))
LABEL_CLUTTER = -1
LABEL_OUTLIER = -2
PLANE_KINDS = ("ground", "wall", "roof_flat", "roof_gable")

_SITE_MARGIN_M = 4.0
_FRONT_MAX_DEPTH_M = 14.0
_GROUND_CELL_M = 0.5
_CROWN_MAX_FACTOR = 1.25  # the largest radial factor of a crown's blob shape

_VEHICLE_TYPES: tuple[tuple[str, float, float, float], ...] = (
    # name, length, width, height (m)
    ("sedan", 4.6, 1.8, 1.45),
    ("suv", 4.9, 2.0, 1.8),
    ("humvee", 4.7, 2.2, 1.85),
    ("lmtv", 7.0, 2.4, 2.9),
)
_VEHICLE_COLOURS = ((84, 94, 56), (196, 180, 140), (230, 230, 228), (32, 32, 36), (150, 152, 156), (128, 34, 30))
_WALL_COLOURS = ((214, 198, 164), (200, 184, 150), (224, 212, 186), (190, 170, 140), (206, 190, 170))
_GABLE_COLOURS = ((150, 62, 46), (128, 52, 40), (110, 70, 60), (160, 84, 60))
_FLAT_COLOURS = ((72, 72, 78), (92, 90, 88), (60, 62, 66))
_ASPHALT = (88, 88, 94)
_GRASS = (96, 128, 72)
_TRUNK = (96, 72, 48)


@dataclass(frozen=True)
class CityParams:
    """What to generate. ``size_m`` is the site (x along the main street, y across); 170 x 120 ≈ 20,400 m².

    wall_density: sampling density on vertical surfaces relative to horizontal/tilted ones (a ground
    or low-altitude survey sees walls at grazing angles). rotation_deg: counter-clockwise turn of the
    layout about z (0: the main street runs east-west).
    """

    seed: int = 7
    points: int = 1_000_000
    sigma_m: float = 0.03
    outlier_fraction: float = 0.02
    size_m: tuple[float, float] = (170.0, 120.0)
    wall_density: float = 0.6
    rotation_deg: float = 0.0


@dataclass(frozen=True)
class DemoCity:
    """xyz: (N, 3) float64 absolute metres; rgb: (N, 3) uint8; labels: (N,) int32 plane id,
    :data:`LABEL_CLUTTER` (-1) or :data:`LABEL_OUTLIER` (-2); truth: the JSON-serialisable ground truth."""

    xyz: np.ndarray
    rgb: np.ndarray
    labels: np.ndarray
    truth: dict


# ----------------------------------------------------------------------------------------------
# layout (site frame)


@dataclass(frozen=True)
class _Rect:
    """A rectangle in the site plane: centre, half extents along its own axes, yaw (rad, about z)."""

    cx: float
    cy: float
    hx: float
    hy: float
    yaw: float = 0.0

    @staticmethod
    def span(x0: float, y0: float, x1: float, y1: float) -> _Rect:
        return _Rect((x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2)

    def corners(self) -> np.ndarray:
        """(4, 2) corners, counter-clockwise seen from above."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[-self.hx, -self.hy], [self.hx, -self.hy], [self.hx, self.hy], [-self.hx, self.hy]])
        return np.column_stack(
            [self.cx + c * local[:, 0] - s * local[:, 1], self.cy + s * local[:, 0] + c * local[:, 1]]
        )

    def bbox(self) -> tuple[float, float, float, float]:
        corners = self.corners()
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """x, y: (K,) -> (K,) bool, closed rectangle."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.cx, y - self.cy
        return (np.abs(c * dx + s * dy) <= self.hx) & (np.abs(-s * dx + c * dy) <= self.hy)

    def distance(self, x: float, y: float) -> float:
        """Distance from (x, y) to the rectangle (0 inside)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.cx, y - self.cy
        u, v = abs(c * dx + s * dy) - self.hx, abs(-s * dx + c * dy) - self.hy
        return math.hypot(max(u, 0.0), max(v, 0.0))

    @property
    def area(self) -> float:
        return 4.0 * self.hx * self.hy


@dataclass
class _Building:
    id: int
    rect: _Rect  # axis-aligned footprint
    storeys: int
    roof: str  # "flat" | "gable"
    ridge_axis: str | None  # "x" | "y" for gables
    pitch: float  # rad, gables only
    row: str  # "front" | "rear"
    side: int  # 0: south of the main street, 1: north
    wall_colour: tuple[int, int, int]
    roof_colour: tuple[int, int, int]
    base_z: float = 0.0
    plane_ids: list[int] = field(default_factory=list)

    @property
    def eave_z(self) -> float:
        return self.base_z + self.storeys * STOREY_M

    @property
    def ridge_z(self) -> float | None:
        if self.roof != "gable":
            return None
        half = self.rect.hy if self.ridge_axis == "x" else self.rect.hx
        return self.eave_z + half * math.tan(self.pitch)


@dataclass(frozen=True)
class _Street:
    id: str
    kind: str  # "main" | "cross"
    rect: _Rect
    width: float
    axis: str  # "x" | "y": the direction the street runs in the site frame


@dataclass(frozen=True)
class _Vehicle:
    type: str
    rect: _Rect  # footprint; hx along the length
    z0: float
    height: float
    colour: tuple[int, int, int]


@dataclass(frozen=True)
class _Tree:
    x: float
    y: float
    z0: float
    trunk_r: float
    trunk_h: float
    crown_centre: tuple[float, float, float]
    radii: tuple[float, float, float]
    bump_dirs: np.ndarray  # (B, 3) unit vectors
    bump_amps: np.ndarray  # (B,)
    colour: tuple[int, int, int]


@dataclass
class _Layout:
    size: tuple[float, float]
    slope: tuple[float, float]  # dz/dx, dz/dy of the ground
    streets: list[_Street]
    buildings: list[_Building]
    vehicles: list[_Vehicle]
    trees: list[_Tree]

    def ground_z(self, x, y):
        return self.slope[0] * x + self.slope[1] * y


def _row_spans(
    rng: np.random.Generator, a: float, b: float, widths: tuple[float, float], gaps: tuple[float, float],
    skip: float = 0.0,
) -> list[tuple[float, float]]:
    """Consecutive building spans [x0, x1] filling [a, b] with gaps between them; some skipped."""
    spans: list[tuple[float, float]] = []
    x = a
    wmin, wmax = widths
    while b - x >= wmin:
        w = rng.uniform(wmin, wmax)
        if b - x - w < wmin + gaps[0]:  # no room for another one after it: take the rest
            w = min(b - x, wmax * 1.25)
        keep = rng.random() >= skip
        if keep:
            spans.append((x, x + w))
        x += w + rng.uniform(*gaps)
    return spans


def _pick(rng: np.random.Generator, options: tuple) -> tuple:
    return options[int(rng.integers(len(options)))]


def _layout(rng: np.random.Generator, size: tuple[float, float]) -> _Layout:
    lx, ly = size
    grade, heading = rng.uniform(0.003, 0.015), rng.uniform(0.0, 2.0 * math.pi)
    slope = (grade * math.cos(heading), grade * math.sin(heading))

    width = rng.uniform(12.5, 15.5)
    yc = ly / 2 + rng.uniform(-0.03, 0.03) * ly
    streets = [_Street("main", "main", _Rect.span(0.0, yc - width / 2, lx, yc + width / 2), width, "x")]
    n_blocks = max(1, round(lx / 57.0))
    for k in range(1, n_blocks):
        xc, wc = lx * k / n_blocks + rng.uniform(-4.0, 4.0), rng.uniform(8.0, 11.0)
        streets.append(_Street(f"cross-{k}", "cross", _Rect.span(xc - wc / 2, 0.0, xc + wc / 2, ly), wc, "y"))
    starts, ends = [_SITE_MARGIN_M], []
    for s in streets[1:]:
        x0, _, x1, _ = s.rect.bbox()
        ends.append(x0 - rng.uniform(1.0, 2.0))
        starts.append(x1 + rng.uniform(1.0, 2.0))
    ends.append(lx - _SITE_MARGIN_M)

    buildings: list[_Building] = []

    def add(x0: float, x1: float, y0: float, y1: float, row: str, side: int, storeys: int, gable_p: float):
        rect = _Rect.span(x0, y0, x1, y1)
        gable = rng.random() < gable_p
        if row == "front":
            axis = ("x" if rng.random() < 0.6 else "y") if gable else None
        else:
            axis = ("x" if rect.hx >= rect.hy else "y") if gable else None
        buildings.append(_Building(
            id=len(buildings), rect=rect, storeys=storeys, roof="gable" if gable else "flat",
            ridge_axis=axis, pitch=math.radians(rng.uniform(25.0, 40.0)) if gable else 0.0, row=row,
            side=side, wall_colour=_pick(rng, _WALL_COLOURS),
            roof_colour=_pick(rng, _GABLE_COLOURS if gable else _FLAT_COLOURS),
        ))

    facades = (yc - width / 2, yc + width / 2)
    for a, b in zip(starts, ends, strict=True):
        for side, facade in enumerate(facades):
            sign = 1.0 if side == 1 else -1.0
            for x0, x1 in _row_spans(rng, a, b, (7.0, 13.0), (1.5, 3.5)):
                depth = rng.uniform(9.0, _FRONT_MAX_DEPTH_M)
                y0, y1 = sorted((facade, facade + sign * depth))
                add(x0, x1, y0, y1, "front", side, int(rng.integers(2, 5)), 0.5)
            lane = rng.uniform(6.0, 8.0)
            inner = facade + sign * (_FRONT_MAX_DEPTH_M + lane)
            outer = ly - _SITE_MARGIN_M if side == 1 else _SITE_MARGIN_M
            avail = abs(outer - inner)
            if avail < 12.0:
                continue
            for x0, x1 in _row_spans(rng, a, b, (10.0, 20.0), (4.0, 9.0), skip=0.3):
                depth = rng.uniform(9.0, min(16.0, avail - 3.0))
                y0, y1 = sorted((inner, inner + sign * depth))
                add(x0, x1, y0, y1, "rear", side, int(rng.integers(1, 4)), 0.4)
    # at least four gable roofs: turn the first flat front-row buildings into gables
    flats = [b for b in buildings if b.roof == "flat" and b.row == "front"]
    for b in flats[: max(0, 4 - sum(b.roof == "gable" for b in buildings))]:
        b.roof, b.ridge_axis = "gable", "x"
        b.pitch = math.radians(rng.uniform(25.0, 40.0))
        b.roof_colour = _pick(rng, _GABLE_COLOURS)
    layout = _Layout(size, slope, streets, buildings, [], [])
    for b in buildings:
        b.base_z = float(max(layout.ground_z(c[0], c[1]) for c in b.rect.corners()))
    layout.vehicles = _place_vehicles(rng, layout)
    layout.trees = _place_trees(rng, layout)
    return layout


def _place_vehicles(rng: np.random.Generator, layout: _Layout) -> list[_Vehicle]:
    """Vehicles in the lanes of the main street and the cross streets, never overlapping."""
    lx, ly = layout.size
    main = layout.streets[0]
    vehicles: list[_Vehicle] = []
    lanes: dict[tuple[str, int], list[tuple[float, float]]] = {}

    def try_place(street: _Street, lane: int, lo: float, hi: float, avoid: tuple[float, float] | None) -> bool:
        name, length, width, height = _pick(rng, _VEHICLE_TYPES)
        along = rng.uniform(lo + length / 2, hi - length / 2)
        span = (along - length / 2 - 1.5, along + length / 2 + 1.5)
        if avoid is not None and span[1] > avoid[0] and span[0] < avoid[1]:
            return False
        taken = lanes.setdefault((street.id, lane), [])
        if any(span[1] > t0 and span[0] < t1 for t0, t1 in taken):
            return False
        taken.append(span)
        offset = (lane - 0.5) * street.width / 2  # lane centres at +-width/4
        if street.axis == "x":
            cx, cy, yaw = along, street.rect.cy + offset, 0.0
        else:
            cx, cy, yaw = street.rect.cx + offset, along, math.pi / 2
        yaw += rng.normal(0.0, 0.04)
        rect = _Rect(cx, cy, length / 2, width / 2, yaw)
        vehicles.append(_Vehicle(name, rect, float(layout.ground_z(cx, cy)), height, _pick(rng, _VEHICLE_COLOURS)))
        return True

    band = (main.rect.cy - main.width / 2 - 4.0, main.rect.cy + main.width / 2 + 4.0)
    plan = [(main, 6.0, lx - 6.0, None, int(rng.integers(6, 11)))]
    plan += [(street, 6.0, ly - 6.0, band, int(rng.integers(1, 3))) for street in layout.streets[1:]]
    for street, lo, hi, avoid, wanted in plan:
        placed = 0
        for _ in range(8 * wanted):
            if placed == wanted:
                break
            placed += try_place(street, int(rng.integers(2)), lo, hi, avoid)
    return vehicles


def _place_trees(rng: np.random.Generator, layout: _Layout) -> list[_Tree]:
    """Trees on open ground: clear of buildings (>= 1 m from the crown), streets and each other."""
    lx, ly = layout.size
    target = round(rng.uniform(24, 36) * lx * ly / 20_400.0)
    trees: list[_Tree] = []
    for _ in range(60 * target):
        if len(trees) >= target:
            break
        r = rng.uniform(1.6, 3.2)
        reach = r * _CROWN_MAX_FACTOR
        x, y = rng.uniform(reach + 0.5, lx - reach - 0.5), rng.uniform(reach + 0.5, ly - reach - 0.5)
        if any(b.rect.distance(x, y) < reach + 1.0 for b in layout.buildings):
            continue
        if any(s.rect.distance(x, y) < reach + 0.3 for s in layout.streets):
            continue
        if any(math.hypot(x - t.x, y - t.y) < 0.85 * (r + t.radii[0]) for t in trees):
            continue
        z0 = float(layout.ground_z(x, y))
        ry, rz = r * rng.uniform(0.85, 1.0), rng.uniform(1.4, 2.6)
        base = rng.uniform(1.8, 3.0)
        dirs = rng.normal(size=(6, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        trees.append(_Tree(
            x=x, y=y, z0=z0, trunk_r=rng.uniform(0.12, 0.25), trunk_h=base + 0.5 * rz,
            crown_centre=(x, y, z0 + base + rz), radii=(r, ry, rz), bump_dirs=dirs,
            bump_amps=rng.uniform(-0.15, 0.2, 6),
            colour=(int(rng.integers(40, 76)), int(rng.integers(95, 136)), int(rng.integers(30, 56))),
        ))
    return trees


# ----------------------------------------------------------------------------------------------
# planes (site frame)


@dataclass
class _Plane:
    id: int
    kind: str
    building: int | None
    polygon: np.ndarray  # (M, 3), counter-clockwise seen from the normal side
    holes: list[np.ndarray]  # (K, 3) rings, clockwise seen from the normal side
    colour: tuple[int, int, int]
    density: float
    normal: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def area(self) -> float:
        return _polygon_area(self.polygon) - sum(_polygon_area(h) for h in self.holes)


def _newell(poly: np.ndarray) -> np.ndarray:
    """(M, 3) ring -> twice its vector area (direction: the side it is counter-clockwise from)."""
    nxt = np.roll(poly, -1, axis=0)
    return np.cross(poly, nxt).sum(axis=0)


def _polygon_area(poly: np.ndarray) -> float:
    return 0.5 * float(np.linalg.norm(_newell(poly - poly.mean(axis=0))))


def _oriented(poly: np.ndarray, towards: np.ndarray, ccw: bool = True) -> np.ndarray:
    """The ring ordered counter-clockwise (or clockwise) seen from the side ``towards`` points to."""
    forward = float(_newell(poly - poly.mean(axis=0)) @ towards) > 0
    return poly if forward == ccw else poly[::-1].copy()


def _building_planes(b: _Building, layout: _Layout, next_id: int) -> list[_Plane]:
    """The walls and roof facets of one building (its walls reach down to the sloped ground)."""
    corners = b.rect.corners()  # CCW seen from above: (x0,y0) (x1,y0) (x1,y1) (x0,y1)
    x0, y0 = corners[0]
    x1, y1 = corners[2]
    ze, zr = b.eave_z, b.ridge_z
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    planes: list[_Plane] = []

    def plane(kind: str, ring: list, outward: tuple, colour, density: float) -> None:
        poly = _oriented(np.asarray(ring, dtype=np.float64), np.asarray(outward, dtype=np.float64))
        planes.append(_Plane(next_id + len(planes), kind, b.id, poly, [], colour, density))

    for i in range(4):
        (ax, ay), (bx, by) = corners[i], corners[(i + 1) % 4]
        ga, gb = float(layout.ground_z(ax, ay)), float(layout.ground_z(bx, by))
        ring = [(ax, ay, ga), (bx, by, gb), (bx, by, ze), (ax, ay, ze)]
        along_x = abs(by - ay) < 1e-12
        if b.roof == "gable" and along_x == (b.ridge_axis == "y"):  # a gable end: add the apex
            apex = (xm, ay, zr) if along_x else (ax, ym, zr)
            ring.insert(3, apex)
        plane("wall", ring, (by - ay, ax - bx, 0.0), b.wall_colour, -1.0)
    if b.roof == "flat":
        plane("roof_flat", [(x0, y0, ze), (x1, y0, ze), (x1, y1, ze), (x0, y1, ze)], (0, 0, 1), b.roof_colour, 1.0)
    elif b.ridge_axis == "x":
        plane("roof_gable", [(x0, y0, ze), (x1, y0, ze), (x1, ym, zr), (x0, ym, zr)], (0, -1, 1), b.roof_colour, 1.0)
        plane("roof_gable", [(x1, y1, ze), (x0, y1, ze), (x0, ym, zr), (x1, ym, zr)], (0, 1, 1), b.roof_colour, 1.0)
    else:
        plane("roof_gable", [(x0, y1, ze), (x0, y0, ze), (xm, y0, zr), (xm, y1, zr)], (-1, 0, 1), b.roof_colour, 1.0)
        plane("roof_gable", [(x1, y0, ze), (x1, y1, ze), (xm, y1, zr), (xm, y0, zr)], (1, 0, 1), b.roof_colour, 1.0)
    return planes


def _ground_ring(rect: _Rect, layout: _Layout) -> np.ndarray:
    c = rect.corners()
    return np.column_stack([c, layout.ground_z(c[:, 0], c[:, 1])])


def _planes(layout: _Layout, wall_density: float) -> list[_Plane]:
    lx, ly = layout.size
    up = np.array([0.0, 0.0, 1.0])
    holes = [_oriented(_ground_ring(r, layout), up, ccw=False)
             for r in [b.rect for b in layout.buildings] + [v.rect for v in layout.vehicles]]
    ground = _Plane(0, "ground", None, _ground_ring(_Rect.span(0.0, 0.0, lx, ly), layout), holes, _GRASS, 1.0)
    planes = [ground]
    for b in layout.buildings:
        new = _building_planes(b, layout, len(planes))
        b.plane_ids = [p.id for p in new]
        planes += new
    for p in planes:
        area_vector = _newell(p.polygon - p.polygon.mean(axis=0))
        p.normal = area_vector / np.linalg.norm(area_vector)
        if p.density < 0:
            p.density = wall_density
    return planes


# ----------------------------------------------------------------------------------------------
# sampling (site frame)


def _allocate(total: int, weights: np.ndarray) -> np.ndarray:
    """Split ``total`` into integer parts proportional to ``weights`` (K,) by largest remainder."""
    share = total * weights / weights.sum()
    counts = np.floor(share).astype(np.int64)
    order = np.argsort(-(share - counts), kind="stable")
    counts[order[: total - int(counts.sum())]] += 1
    return counts


def _sample_convex(rng: np.random.Generator, poly: np.ndarray, k: int) -> np.ndarray:
    """k uniform points on a convex planar polygon (M, 3) -> (k, 3), by fan triangles."""
    a, b, c = poly[0], poly[1:-1], poly[2:]
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    cum = np.cumsum(areas) / areas.sum()
    tri = np.minimum(np.searchsorted(cum, rng.random(k), side="right"), len(areas) - 1)
    u, v = rng.random(k), rng.random(k)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    return a + u[:, None] * (b - a)[tri] + v[:, None] * (c - a)[tri]


def _sample_ground(rng: np.random.Generator, k: int, layout: _Layout, holes: list[_Rect]) -> np.ndarray:
    """k uniform points on the ground outside ``holes`` (footprints) -> (k, 3), by rejection.

    A grid of cells marks each cell as clear, inside a footprint, or on a footprint's edge; only
    points in edge cells are tested against the footprints.
    """
    lx, ly = layout.size
    cell = _GROUND_CELL_M
    nx, ny = math.ceil(lx / cell), math.ceil(ly / cell)
    state = np.zeros((nx, ny), dtype=np.int8)  # 0 clear, 1 inside a hole, 2 mixed
    for h in holes:
        bx0, by0, bx1, by1 = h.bbox()
        i0, i1 = max(int(bx0 // cell), 0), min(int(bx1 // cell), nx - 1)
        j0, j1 = max(int(by0 // cell), 0), min(int(by1 // cell), ny - 1)
        state[i0 : i1 + 1, j0 : j1 + 1] = 2
    for h in holes:
        if h.yaw == 0.0:
            bx0, by0, bx1, by1 = h.bbox()
            i0, i1 = math.ceil(bx0 / cell), math.floor(bx1 / cell) - 1
            j0, j1 = math.ceil(by0 / cell), math.floor(by1 / cell) - 1
            if i1 >= i0 and j1 >= j0:
                state[i0 : i1 + 1, j0 : j1 + 1] = 1
    frac = 1.0 - sum(h.area for h in holes) / (lx * ly)
    parts: list[np.ndarray] = []
    need = k
    while need > 0:
        m = int(need / frac * 1.02) + 256
        x, y = rng.uniform(0.0, lx, m), rng.uniform(0.0, ly, m)
        st = state[np.minimum((x / cell).astype(np.int64), nx - 1), np.minimum((y / cell).astype(np.int64), ny - 1)]
        keep = st == 0
        mixed = np.flatnonzero(st == 2)
        inside = np.zeros(mixed.size, dtype=bool)
        for h in holes:
            inside |= h.contains(x[mixed], y[mixed])
        keep[mixed[~inside]] = True
        idx = np.flatnonzero(keep)[:need]
        parts.append(np.column_stack([x[idx], y[idx]]))
        need -= idx.size
    xy = np.concatenate(parts)
    return np.column_stack([xy, layout.ground_z(xy[:, 0], xy[:, 1])])


def _vehicle_weight(v: _Vehicle, wall_density: float) -> float:
    length, width = 2 * v.rect.hx, 2 * v.rect.hy
    return length * width + wall_density * 2 * (length + width) * v.height


def _sample_vehicle(rng: np.random.Generator, v: _Vehicle, k: int, sigma: float, wall_density: float) -> np.ndarray:
    """k points on the top and four sides of a vehicle's box (no bottom) -> (k, 3)."""
    hx, hy, h = v.rect.hx, v.rect.hy, v.height
    # face: centre (box frame, z from the bottom), two half-edge vectors, normal
    faces = np.array([
        [[0, 0, h], [hx, 0, 0], [0, hy, 0], [0, 0, 1]],
        [[hx, 0, h / 2], [0, hy, 0], [0, 0, h / 2], [1, 0, 0]],
        [[-hx, 0, h / 2], [0, hy, 0], [0, 0, h / 2], [-1, 0, 0]],
        [[0, hy, h / 2], [hx, 0, 0], [0, 0, h / 2], [0, 1, 0]],
        [[0, -hy, h / 2], [hx, 0, 0], [0, 0, h / 2], [0, -1, 0]],
    ])
    weights = np.array([4 * hx * hy] + [wall_density * 2 * hy * h] * 2 + [wall_density * 2 * hx * h] * 2)
    face = np.minimum(np.searchsorted(np.cumsum(weights) / weights.sum(), rng.random(k), side="right"), 4)
    uv = rng.uniform(-1.0, 1.0, (k, 2))
    f = faces[face]
    p = f[:, 0] + uv[:, :1] * f[:, 1] + uv[:, 1:] * f[:, 2] + f[:, 3] * rng.normal(0.0, sigma, (k, 1))
    c, s = math.cos(v.rect.yaw), math.sin(v.rect.yaw)
    return np.column_stack([v.rect.cx + c * p[:, 0] - s * p[:, 1], v.rect.cy + s * p[:, 0] + c * p[:, 1], v.z0 + p[:, 2]])


def _ellipsoid_area(a: float, b: float, c: float) -> float:
    p = 1.6075  # Knud Thomsen's approximation, within about 1 %
    return 4 * math.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3) ** (1 / p)


def _tree_parts(t: _Tree, wall_density: float) -> tuple[float, float]:
    """Sampling weights (crown, trunk)."""
    return _ellipsoid_area(*t.radii), wall_density * 2 * math.pi * t.trunk_r * t.trunk_h


def _sample_tree(rng: np.random.Generator, t: _Tree, k: int, sigma: float, wall_density: float) -> tuple[np.ndarray, int]:
    """k points on a tree: a noisy blob crown (shell plus some inner foliage) and a trunk cylinder.

    Returns ((k, 3) points, how many of them are on the trunk, which come last)."""
    crown_w, trunk_w = _tree_parts(t, wall_density)
    k_trunk = int(rng.binomial(k, trunk_w / (crown_w + trunk_w)))
    k_crown = k - k_trunk
    d = rng.normal(size=(k_crown, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    shape = 1.0 + (t.bump_amps * np.exp(-np.sum((d[:, None, :] - t.bump_dirs) ** 2, axis=2) / 0.5)).sum(axis=1)
    inner = rng.random(k_crown) < 0.3
    radial = np.where(inner, np.cbrt(rng.uniform(0.2, 1.0, k_crown)), 1.0 + 0.06 * rng.standard_normal(k_crown))
    factor = np.clip(shape * radial, 0.05, _CROWN_MAX_FACTOR)
    crown = np.asarray(t.crown_centre) + d * np.asarray(t.radii) * factor[:, None]
    angle = rng.uniform(0.0, 2 * math.pi, k_trunk)
    r = t.trunk_r + rng.normal(0.0, sigma, k_trunk)
    trunk = np.column_stack([t.x + r * np.cos(angle), t.y + r * np.sin(angle), t.z0 + rng.uniform(0, t.trunk_h, k_trunk)])
    return np.concatenate([crown, trunk]), k_trunk


# ----------------------------------------------------------------------------------------------
# public API


def _check_params(params: CityParams) -> None:
    p = params.points
    if isinstance(p, bool) or not isinstance(p, numbers.Integral) or not MIN_POINTS <= p <= MAX_POINTS:
        raise InputError(
            f"points must be an integer from {MIN_POINTS:,} to {MAX_POINTS:,}, got {p!r}; pick a count in that range.",
            code="invalid_points", details={"points": repr(p), "min": MIN_POINTS, "max": MAX_POINTS},
        )
    s = params.seed
    if isinstance(s, bool) or not isinstance(s, numbers.Integral) or s < 0:
        raise InputError(f"seed must be a non-negative integer, got {s!r}.", code="invalid_seed",
                         details={"seed": repr(s)})
    if not (isinstance(params.sigma_m, numbers.Real) and 0.0 <= params.sigma_m <= MAX_SIGMA_M):
        raise InputError(f"sigma_m must be from 0 to {MAX_SIGMA_M} m, got {params.sigma_m!r}.",
                         code="invalid_sigma", details={"sigma_m": repr(params.sigma_m)})
    f = params.outlier_fraction
    if not (isinstance(f, numbers.Real) and 0.0 <= f <= MAX_OUTLIER_FRACTION):
        raise InputError(f"outlier_fraction must be from 0 to {MAX_OUTLIER_FRACTION}, got {f!r}.",
                         code="invalid_outlier_fraction", details={"outlier_fraction": repr(f)})
    if not (isinstance(params.wall_density, numbers.Real) and 0.0 < params.wall_density <= 1.0):
        raise InputError(f"wall_density must be in (0, 1], got {params.wall_density!r}.",
                         code="invalid_wall_density", details={"wall_density": repr(params.wall_density)})
    if not (isinstance(params.rotation_deg, numbers.Real) and math.isfinite(params.rotation_deg)):
        raise InputError(f"rotation_deg must be a finite number, got {params.rotation_deg!r}.",
                         code="invalid_rotation", details={"rotation_deg": repr(params.rotation_deg)})
    size = params.size_m
    ok = len(size) == 2 and all(
        isinstance(v, numbers.Real) and lo <= v <= hi for v, (lo, hi) in zip(size, SIZE_LIMITS_M, strict=True)
    )
    if not ok:
        (xlo, xhi), (ylo, yhi) = SIZE_LIMITS_M
        raise InputError(
            f"size_m must be (x, y) with x in {xlo:g}..{xhi:g} m and y in {ylo:g}..{yhi:g} m, got {size!r}.",
            code="invalid_size", details={"size_m": repr(size)},
        )


class _Progress:
    """Reports monotone fractions to ``callback``, at most about once per percent."""

    def __init__(self, callback: Callable[[float], None] | None, lo: float = 0.0, hi: float = 1.0):
        self.callback, self.lo, self.hi, self.last = callback, lo, hi, -1.0

    def __call__(self, fraction: float) -> None:
        value = self.lo + (self.hi - self.lo) * min(max(fraction, 0.0), 1.0)
        if self.callback is not None and (value - self.last >= 0.01 or (fraction >= 1.0 and value > self.last)):
            self.last = value
            self.callback(value)


def _rotate_xy(xyz: np.ndarray, c: float, s: float) -> None:
    """Turn (K, 3) points about z in place."""
    x = xyz[:, 0].copy()
    xyz[:, 0] = c * x - s * xyz[:, 1]
    xyz[:, 1] = s * x + c * xyz[:, 1]


def generate_city(params: CityParams = CityParams(), progress: Callable[[float], None] | None = None) -> DemoCity:
    """The village of ``params`` as a labelled, coloured point cloud with its ground truth.

    Deterministic for a given ``params``; the geometry depends only on seed and size_m.
    Raises InputError (``invalid_points``, ``invalid_sigma``, ...) for parameters out of range.
    """
    _check_params(params)
    report = _Progress(progress)
    rng = np.random.default_rng(int(params.seed))
    n_total, sigma, wd = int(params.points), float(params.sigma_m), float(params.wall_density)
    size = (float(params.size_m[0]), float(params.size_m[1]))
    layout = _layout(rng, size)
    planes = _planes(layout, wd)
    report(0.02)

    n_out = round(params.outlier_fraction * n_total)
    weights = [p.area * p.density for p in planes]
    weights += [_vehicle_weight(v, wd) for v in layout.vehicles]
    weights += [sum(_tree_parts(t, wd)) for t in layout.trees]
    counts = _allocate(n_total - n_out, np.asarray(weights))
    xyz = np.zeros((n_total, 3), dtype=np.float64)
    base_rgb = np.zeros((n_total, 3), dtype=np.uint8)
    labels = np.full(n_total, LABEL_OUTLIER, dtype=np.int32)
    n_sampled = n_total - n_out
    at = 0
    holes = [b.rect for b in layout.buildings] + [v.rect for v in layout.vehicles]
    for p, k in zip(planes, counts[: len(planes)], strict=True):
        k = int(k)
        if p.kind == "ground":
            pts = _sample_ground(rng, k, layout, holes)
        else:
            pts = _sample_convex(rng, p.polygon, k)
        pts += p.normal * rng.normal(0.0, sigma, (k, 1))
        xyz[at : at + k] = pts
        labels[at : at + k] = p.id
        if p.kind == "ground":
            on_street = np.zeros(k, dtype=bool)
            for s in layout.streets:
                on_street |= s.rect.contains(pts[:, 0], pts[:, 1])
            base_rgb[at : at + k] = np.where(on_street[:, None], np.array(_ASPHALT, np.uint8), np.array(_GRASS, np.uint8))
        else:
            base_rgb[at : at + k] = p.colour
        at += k
        report(0.02 + 0.8 * at / max(n_sampled, 1))
    clutter_counts = counts[len(planes) :]
    for v, k in zip(layout.vehicles, clutter_counts[: len(layout.vehicles)], strict=True):
        k = int(k)
        xyz[at : at + k] = _sample_vehicle(rng, v, k, sigma, wd)
        base_rgb[at : at + k] = v.colour
        labels[at : at + k] = LABEL_CLUTTER
        at += k
    for t, k in zip(layout.trees, clutter_counts[len(layout.vehicles) :], strict=True):
        k = int(k)
        pts, k_trunk = _sample_tree(rng, t, k, sigma, wd)
        xyz[at : at + k] = pts
        base_rgb[at : at + k - k_trunk] = t.colour
        base_rgb[at + k - k_trunk : at + k] = _TRUNK
        labels[at : at + k] = LABEL_CLUTTER
        at += k
    report(0.85)

    theta = math.radians(params.rotation_deg)
    c, s = math.cos(theta), math.sin(theta)
    _rotate_xy(xyz[:at], c, s)
    truth_planes, lo, hi = _truth_geometry(layout, planes, c, s)
    xyz[at:] = rng.uniform(lo, hi, (n_out, 3))
    xyz += np.asarray(FRAME_ORIGIN)
    rgb = np.clip(base_rgb.astype(np.int16) + rng.integers(-9, 10, (n_total, 3), dtype=np.int16), 0, 255).astype(np.uint8)
    rgb[at:] = rng.integers(0, 256, (n_out, 3), dtype=np.uint8)
    report(0.9)
    order = rng.permutation(n_total)
    xyz, rgb, labels = xyz[order], rgb[order], labels[order]
    truth = _truth(params, layout, planes, truth_planes, counts, lo, hi, c, s, n_out, xyz)
    report(1.0)
    return DemoCity(xyz=xyz, rgb=rgb, labels=labels, truth=truth)


def _to_abs(ring: np.ndarray) -> list[list[float]]:
    return (ring + np.asarray(FRAME_ORIGIN)).tolist()


def _truth_geometry(layout: _Layout, planes: list[_Plane], c: float, s: float) -> tuple[list[dict], np.ndarray, np.ndarray]:
    """Planes in the local frame (dicts without counts) and the local bounds of the scene."""
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out, extents = [], []
    for p in planes:
        poly = p.polygon @ rot.T
        holes = [h @ rot.T for h in p.holes]
        n = rot @ p.normal
        d = -float(np.mean(poly @ n))
        extents.append(poly)
        out.append({"poly": poly, "holes": holes, "normal": n, "offset_local": d})
    for v in layout.vehicles:
        ring = np.column_stack([v.rect.corners(), np.full(4, v.z0)])
        extents += [ring @ rot.T, (ring + [0.0, 0.0, v.height]) @ rot.T]
    for t in layout.trees:
        reach = np.array(t.radii) * _CROWN_MAX_FACTOR
        top = np.asarray(t.crown_centre) + reach
        bottom = np.array([t.crown_centre[0] - reach[0], t.crown_centre[1] - reach[1], t.z0])
        box = np.array([[x, y, z] for x in (bottom[0], top[0]) for y in (bottom[1], top[1]) for z in (bottom[2], top[2])])
        extents.append(box @ rot.T)
    allv = np.concatenate(extents)
    return out, allv.min(axis=0), allv.max(axis=0)


def _truth(
    params: CityParams, layout: _Layout, planes: list[_Plane], geometry: list[dict], counts: np.ndarray,
    lo: np.ndarray, hi: np.ndarray, c: float, s: float, n_out: int, xyz: np.ndarray,
) -> dict:
    origin = np.asarray(FRAME_ORIGIN)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def local_xy(x: float, y: float) -> np.ndarray:
        return np.array([c * x - s * y, s * x + c * y])

    plane_rows = []
    for p, g, k in zip(planes, geometry, counts[: len(planes)], strict=True):
        n = g["normal"]
        plane_rows.append({
            "id": p.id, "kind": p.kind, "building": p.building,
            "normal": n.tolist(), "offset": g["offset_local"] - float(n @ origin),
            "polygon": _to_abs(g["poly"]), "holes": [_to_abs(h) for h in g["holes"]],
            "offset_local": g["offset_local"], "polygon_local": g["poly"].tolist(),
            "holes_local": [h.tolist() for h in g["holes"]],
            "area": p.area, "points": int(k),
        })
    buildings = []
    for b in layout.buildings:
        foot = np.array([local_xy(x, y) for x, y in b.rect.corners()]) + origin[:2]
        buildings.append({
            "id": b.id, "row": b.row, "side": b.side, "storeys": b.storeys, "roof": b.roof,
            "ridge_direction": None if b.ridge_axis is None else (rot @ (
                [1.0, 0.0, 0.0] if b.ridge_axis == "x" else [0.0, 1.0, 0.0]))[:2].tolist(),
            "pitch_deg": math.degrees(b.pitch) if b.roof == "gable" else None,
            "footprint": foot.tolist(), "base_z": b.base_z + origin[2], "eave_z": b.eave_z + origin[2],
            "ridge_z": None if b.ridge_z is None else b.ridge_z + origin[2], "planes": b.plane_ids,
        })
    streets = []
    for st in layout.streets:
        ring = _ground_ring(st.rect, layout) @ rot.T
        axis = rot @ ([1.0, 0.0, 0.0] if st.axis == "x" else [0.0, 1.0, 0.0])
        streets.append({"id": st.id, "kind": st.kind, "width_m": st.width, "direction": axis[:2].tolist(),
                        "polygon": _to_abs(ring)})
    main = layout.streets[0]
    sides = [[b.id for b in layout.buildings if b.row == "front" and b.side == side] for side in (0, 1)]
    facing = ([0.0, 1.0, 0.0], [0.0, -1.0, 0.0])  # the street-facing wall normals of the south/north row
    facades = [[pid for bid in ids for pid in layout.buildings[bid].plane_ids
                if planes[pid].kind == "wall" and float(planes[pid].normal @ facing[side]) > 0.999]
               for side, ids in enumerate(sides)]
    clutter, k_clutter = [], counts[len(planes) :]
    for i, (v, k) in enumerate(zip(layout.vehicles, k_clutter[: len(layout.vehicles)], strict=True)):
        centre = np.array([*local_xy(v.rect.cx, v.rect.cy), v.z0 + v.height / 2]) + origin
        clutter.append({"id": i, "kind": "vehicle", "type": v.type, "centre": centre.tolist(),
                        "size": [2 * v.rect.hx, 2 * v.rect.hy, v.height], "yaw_rad": v.rect.yaw + math.atan2(s, c),
                        "points": int(k)})
    for j, (t, k) in enumerate(zip(layout.trees, k_clutter[len(layout.vehicles) :], strict=True)):
        top = t.crown_centre[2] + t.radii[2] * _CROWN_MAX_FACTOR
        centre = np.array([*local_xy(t.x, t.y), (t.z0 + top) / 2]) + origin
        crown = np.array([*local_xy(t.crown_centre[0], t.crown_centre[1]), t.crown_centre[2]]) + origin
        reach = 2 * _CROWN_MAX_FACTOR * max(t.radii[0], t.radii[1])
        clutter.append({"id": len(layout.vehicles) + j, "kind": "tree", "centre": centre.tolist(),
                        "size": [reach, reach, top - t.z0], "crown_centre": crown.tolist(),
                        "crown_radii": list(t.radii), "trunk_radius": t.trunk_r, "trunk_height": t.trunk_h,
                        "points": int(k)})
    n_planes_pts = int(counts[: len(planes)].sum())
    lx, ly = layout.size
    return {
        "schema": TRUTH_SCHEMA,
        "seed": int(params.seed), "points": int(params.points), "sigma_m": float(params.sigma_m),
        "outlier_fraction": float(params.outlier_fraction), "wall_density": float(params.wall_density),
        "rotation_deg": float(params.rotation_deg), "size_m": [lx, ly], "area_m2": lx * ly,
        "crs": CRS, "units": "m", "frame_origin": list(FRAME_ORIGIN),
        "ground_slope": (rot[:2, :2] @ np.array(layout.slope)).tolist(),
        "bounds": {"min": (lo + origin).tolist(), "max": (hi + origin).tolist()},
        "bounds_local": {"min": lo.tolist(), "max": hi.tolist()},
        "cloud_bounds": {"min": xyz.min(axis=0).tolist(), "max": xyz.max(axis=0).tolist()},
        "counts": {"planes": n_planes_pts, "clutter": int(counts[len(planes) :].sum()), "outliers": int(n_out)},
        "labels": {"clutter": LABEL_CLUTTER, "outlier": LABEL_OUTLIER},
        "planes": plane_rows, "buildings": buildings, "streets": streets,
        "canyon": {"street": main.id, "width_m": main.width, "sides": sides, "facade_planes": facades},
        "clutter": clutter,
    }


def truth_path_for(out: Path) -> Path:
    """Where :func:`write_demo_city` puts the truth of the cloud ``out``: ``<stem>.truth.json`` beside it."""
    out = Path(out)
    return out.with_name(out.stem + ".truth.json")


def write_demo_city(out: Path, params: CityParams = CityParams(), progress: Callable[[float], None] | None = None) -> dict:
    """Generate the village and write the cloud to ``out`` (format by extension) and its truth JSON.

    Returns {"points", "planes", "buildings", "path", "truth_path", "area_m2"}.
    Raises InputError for bad parameters or an unsupported extension (before any work is done).
    """
    from workers.io.formats import detect_format
    from workers.io.writers import write_point_cloud

    out = Path(out)
    fmt = detect_format(out.name)
    city = generate_city(params, _Progress(progress, 0.0, 0.8))
    report = _Progress(progress, 0.8, 1.0)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_point_cloud(out, city.xyz, city.rgb, fmt=fmt, units="m")
    report(0.9)
    truth = dict(city.truth, cloud_file=out.name)
    truth_path = truth_path_for(out)
    truth_path.write_text(json.dumps(truth, indent=1))
    report(1.0)
    return {
        "points": int(city.xyz.shape[0]), "planes": len(truth["planes"]), "buildings": len(truth["buildings"]),
        "path": str(out), "truth_path": str(truth_path), "area_m2": truth["area_m2"],
    }
