"""The village's layout in the site frame (streets, buildings, vehicles, trees) and its planes: every
wall, roof facet and the ground as a planar polygon."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tiles.tolerance import tol
from workers.democity.model import STOREY_M

_SITE_MARGIN_M = 4.0
_FRONT_MAX_DEPTH_M = 14.0
CROWN_MAX_FACTOR = 1.25  # the largest radial factor of a crown's blob shape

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
GRASS = (96, 128, 72)


@dataclass(frozen=True)
class Rect:
    """A rectangle in the site plane: centre, half extents along its own axes, yaw (rad, about z)."""

    cx: float
    cy: float
    hx: float
    hy: float
    yaw: float = 0.0

    @staticmethod
    def span(x0: float, y0: float, x1: float, y1: float) -> Rect:
        return Rect((x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2)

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
class Building:
    id: int
    rect: Rect  # axis-aligned footprint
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
class Street:
    id: str
    kind: str  # "main" | "cross"
    rect: Rect
    width: float
    axis: str  # "x" | "y": the direction the street runs in the site frame


@dataclass(frozen=True)
class Vehicle:
    type: str
    rect: Rect  # footprint; hx along the length
    z0: float
    height: float
    colour: tuple[int, int, int]


@dataclass(frozen=True)
class Tree:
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
class Layout:
    size: tuple[float, float]
    slope: tuple[float, float]  # dz/dx, dz/dy of the ground
    streets: list[Street]
    buildings: list[Building]
    vehicles: list[Vehicle]
    trees: list[Tree]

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


def make_layout(rng: np.random.Generator, size: tuple[float, float]) -> Layout:
    lx, ly = size
    grade, heading = rng.uniform(0.003, 0.015), rng.uniform(0.0, 2.0 * math.pi)
    slope = (grade * math.cos(heading), grade * math.sin(heading))

    width = rng.uniform(12.5, 15.5)
    yc = ly / 2 + rng.uniform(-0.03, 0.03) * ly
    streets = [Street("main", "main", Rect.span(0.0, yc - width / 2, lx, yc + width / 2), width, "x")]
    n_blocks = max(1, round(lx / 57.0))
    for k in range(1, n_blocks):
        xc, wc = lx * k / n_blocks + rng.uniform(-4.0, 4.0), rng.uniform(8.0, 11.0)
        streets.append(Street(f"cross-{k}", "cross", Rect.span(xc - wc / 2, 0.0, xc + wc / 2, ly), wc, "y"))
    starts, ends = [_SITE_MARGIN_M], []
    for s in streets[1:]:
        x0, _, x1, _ = s.rect.bbox()
        ends.append(x0 - rng.uniform(1.0, 2.0))
        starts.append(x1 + rng.uniform(1.0, 2.0))
    ends.append(lx - _SITE_MARGIN_M)

    buildings: list[Building] = []

    def add(x0: float, x1: float, y0: float, y1: float, row: str, side: int, storeys: int, gable_p: float):
        rect = Rect.span(x0, y0, x1, y1)
        gable = rng.random() < gable_p
        if row == "front":
            axis = ("x" if rng.random() < 0.6 else "y") if gable else None
        else:
            axis = ("x" if rect.hx >= rect.hy else "y") if gable else None
        buildings.append(Building(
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
    flats = [bd for bd in buildings if bd.roof == "flat" and bd.row == "front"]
    for bd in flats[: max(0, 4 - sum(bd.roof == "gable" for bd in buildings))]:
        bd.roof, bd.ridge_axis = "gable", "x"
        bd.pitch = math.radians(rng.uniform(25.0, 40.0))
        bd.roof_colour = _pick(rng, _GABLE_COLOURS)
    layout = Layout(size, slope, streets, buildings, [], [])
    for bd in buildings:
        bd.base_z = float(max(layout.ground_z(c[0], c[1]) for c in bd.rect.corners()))
    layout.vehicles = _place_vehicles(rng, layout)
    layout.trees = _place_trees(rng, layout)
    return layout


def _place_vehicles(rng: np.random.Generator, layout: Layout) -> list[Vehicle]:
    """Vehicles in the lanes of the main street and the cross streets, never overlapping."""
    lx, ly = layout.size
    main = layout.streets[0]
    vehicles: list[Vehicle] = []
    lanes: dict[tuple[str, int], list[tuple[float, float]]] = {}

    def try_place(street: Street, lane: int, lo: float, hi: float, avoid: tuple[float, float] | None) -> bool:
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
        rect = Rect(cx, cy, length / 2, width / 2, yaw)
        vehicles.append(Vehicle(name, rect, float(layout.ground_z(cx, cy)), height, _pick(rng, _VEHICLE_COLOURS)))
        return True

    band = (main.rect.cy - main.width / 2 - 4.0, main.rect.cy + main.width / 2 + 4.0)
    plan: list[tuple[Street, float, float, tuple[float, float] | None, int]]
    plan = [(main, 6.0, lx - 6.0, None, int(rng.integers(6, 11)))]
    plan += [(street, 6.0, ly - 6.0, band, int(rng.integers(1, 3))) for street in layout.streets[1:]]
    for street, lo, hi, avoid, wanted in plan:
        placed = 0
        for _ in range(8 * wanted):
            if placed == wanted:
                break
            placed += try_place(street, int(rng.integers(2)), lo, hi, avoid)
    return vehicles


def _place_trees(rng: np.random.Generator, layout: Layout) -> list[Tree]:
    """Trees on open ground: clear of buildings (>= 1 m from the crown), streets and each other."""
    lx, ly = layout.size
    target = round(rng.uniform(24, 36) * lx * ly / 20_400.0)
    trees: list[Tree] = []
    for _ in range(60 * target):
        if len(trees) >= target:
            break
        r = rng.uniform(1.6, 3.2)
        reach = r * CROWN_MAX_FACTOR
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
        trees.append(Tree(
            x=x, y=y, z0=z0, trunk_r=rng.uniform(0.12, 0.25), trunk_h=base + 0.5 * rz,
            crown_centre=(x, y, z0 + base + rz), radii=(r, ry, rz), bump_dirs=dirs,
            bump_amps=rng.uniform(-0.15, 0.2, 6),
            colour=(int(rng.integers(40, 76)), int(rng.integers(95, 136)), int(rng.integers(30, 56))),
        ))
    return trees


# ----------------------------------------------------------------------------------------------
# planes (site frame)


@dataclass
class SitePlane:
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


def _building_planes(b: Building, layout: Layout, next_id: int) -> list[SitePlane]:
    """The walls and roof facets of one building (its walls reach down to the sloped ground)."""
    corners = b.rect.corners()  # CCW seen from above: (x0,y0) (x1,y0) (x1,y1) (x0,y1)
    x0, y0 = corners[0]
    x1, y1 = corners[2]
    ze, ridge = b.eave_z, b.ridge_z
    zr = ze if ridge is None else ridge  # a flat roof has no ridge (zr is only used for gables)
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    planes: list[SitePlane] = []

    def plane(kind: str, ring: list, outward: tuple, colour, density: float) -> None:
        poly = _oriented(np.asarray(ring, dtype=np.float64), np.asarray(outward, dtype=np.float64))
        planes.append(SitePlane(next_id + len(planes), kind, b.id, poly, [], colour, density))

    for i in range(4):
        (ax, ay), (bx, by) = corners[i], corners[(i + 1) % 4]
        ga, gb = float(layout.ground_z(ax, ay)), float(layout.ground_z(bx, by))
        ring = [(ax, ay, ga), (bx, by, gb), (bx, by, ze), (ax, ay, ze)]
        along_x = abs(by - ay) < tol.zero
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


def ground_ring(rect: Rect, layout: Layout) -> np.ndarray:
    c = rect.corners()
    return np.column_stack([c, layout.ground_z(c[:, 0], c[:, 1])])


def site_planes(layout: Layout, wall_density: float) -> list[SitePlane]:
    lx, ly = layout.size
    up = np.array([0.0, 0.0, 1.0])
    holes = [_oriented(ground_ring(r, layout), up, ccw=False)
             for r in [b.rect for b in layout.buildings] + [v.rect for v in layout.vehicles]]
    ground = SitePlane(0, "ground", None, ground_ring(Rect.span(0.0, 0.0, lx, ly), layout), holes, GRASS, 1.0)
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
