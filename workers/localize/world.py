"""The scenes a localisation flight goes through: geometry to cast rays on, the survey cloud the
map is built from, the flight path and the free space around it.

Two scenes:

- :func:`city_world`: the demo city (workers/democity/). Rays hit its true planes (meshed from the
  truth polygons, holes included), its vehicles (boxes) and tree crowns (low-poly ellipsoids); the
  survey cloud is the city's generated cloud; the path runs down the main street and back.
- :func:`canyon_world`: a long straight street canyon (about a mile by default) between two rows of
  box buildings of random width, depth, height and setback, cut by cross streets and alleys, with
  parked cars along the kerbs. The survey cloud samples the buildings and the ground (not the cars:
  they are transient, and the map must not hold them) with the demo city's noise.

All coordinates are map-local metres, z up. Scenes are deterministic for their parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas.errors import InputError


@dataclass
class World:
    """A scene. triangles: (T, 3, 3) float64 what rays hit; cloud: (N, 3) float64 the survey the map
    is built from; path: (K, 3) the flight's waypoints (a polyline); footprints: building outlines
    (M_i, 2) for figures; sigma_m: the survey's noise along normals; bounds: (2, 3) of the scene."""

    name: str
    triangles: np.ndarray
    cloud: np.ndarray
    path: np.ndarray
    footprints: list[np.ndarray]
    sigma_m: float
    bounds: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# meshes of simple solids


def box_triangles(lo: np.ndarray, hi: np.ndarray, yaw: float = 0.0, bottom: bool = False) -> np.ndarray:
    """(10 or 12, 3, 3) triangles of the box [lo, hi] turned by ``yaw`` about its vertical axis;
    outward normals ((v1 - v0) × (v2 - v0)); the bottom face only when ``bottom``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = (lo + hi) / 2
    h = (hi - lo) / 2
    corners = np.array([[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], float) * h
    cs, sn = math.cos(yaw), math.sin(yaw)
    rot = np.array([[cs, -sn, 0.0], [sn, cs, 0.0], [0.0, 0.0, 1.0]])
    v = corners @ rot.T + c
    # vertex index = 4*z + 2*y + x
    quads = [(4, 5, 7, 6),  # top
             (0, 1, 5, 4),  # -y
             (2, 6, 7, 3),  # +y
             (0, 4, 6, 2),  # -x
             (1, 3, 7, 5)]  # +x
    if bottom:
        quads.append((0, 2, 3, 1))
    faces = []
    for a, b, c_, d in quads:
        faces += [(a, b, c_), (a, c_, d)]
    return v[np.array(faces)]


def ellipsoid_triangles(centre: np.ndarray, radii: np.ndarray, rings: int = 5, segments: int = 8) -> np.ndarray:
    """(2·segments·(rings - 1), 3, 3) triangles of a low-poly ellipsoid (a tree crown)."""
    theta = np.linspace(0, math.pi, rings + 1)
    phi = np.linspace(0, 2 * math.pi, segments + 1)[:-1]
    pts = np.array([[math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)] for t in theta for p in phi])
    pts = pts * np.asarray(radii, float) + np.asarray(centre, float)
    tris = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            if i > 0:
                tris.append((a, b, d))
            if i < rings - 1:
                tris.append((a, d, c))
    return pts[np.array(tris)]


def _rect_ring(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


# ----------------------------------------------------------------------------------------------
# the demo city


def city_world(city: Any, turn_m: float = 0.0, altitude_m: float = 6.0) -> World:
    """The demo city (a :class:`workers.democity.DemoCity`) as a scene, in its local frame.

    The path runs along the main street's centre line ``altitude_m`` above the ground, 6 m short of
    each end, there and back (``turn_m`` across the street between the two legs).
    """
    from workers.meshes import plane_meshes, truth_planes
    from workers.pipeline import triangles_of

    truth = city.truth
    origin = np.asarray(truth["frame_origin"], float)
    planes = truth_planes(truth)
    meshes = plane_meshes(planes)
    tri, _ = triangles_of({fid: (m["fine"].vertices, m["fine"].faces) for fid, m in meshes.items()})
    parts = [tri]
    for obj in truth["clutter"]:
        if obj["kind"] == "vehicle":
            c = np.asarray(obj["centre"]) - origin
            size = np.asarray(obj["size"])
            parts.append(box_triangles(c - size / 2, c + size / 2, yaw=float(obj["yaw_rad"])))
        else:
            crown = np.asarray(obj["crown_centre"]) - origin
            parts.append(ellipsoid_triangles(crown, np.asarray(obj["crown_radii"])))
    triangles = np.concatenate(parts).astype(np.float64)
    ground = next(p for p in truth["planes"] if p["kind"] == "ground")
    gn, gd = np.asarray(ground["normal"]), float(ground["offset_local"])

    def ground_z(x: float, y: float) -> float:
        return -(gn[0] * x + gn[1] * y + gd) / gn[2]

    main = next(s for s in truth["streets"] if s["kind"] == "main")
    ring = np.asarray(main["polygon"])[:, :2] - origin[:2]
    d = np.asarray(main["direction"], float)
    perp = np.array([-d[1], d[0]])
    along, across = ring @ d, ring @ perp
    mid = (across.min() + across.max()) / 2
    a0, a1 = along.min() + 6.0, along.max() - 6.0
    legs = [(a0, mid - turn_m / 2), (a1, mid - turn_m / 2), (a1, mid + turn_m / 2), (a0, mid + turn_m / 2)]
    path = []
    for a, c in legs:
        xy = a * d + c * perp
        path.append([xy[0], xy[1], ground_z(*xy) + altitude_m])
    footprints = [np.asarray(b["footprint"]) - origin[:2] for b in truth["buildings"]]
    cloud = np.asarray(city.xyz, float) - origin
    lo, hi = np.asarray(truth["bounds_local"]["min"]), np.asarray(truth["bounds_local"]["max"])
    return World(name="demo_city", triangles=triangles, cloud=cloud, path=np.asarray(path), footprints=footprints,
                 sigma_m=float(truth["sigma_m"]), bounds=np.stack([lo, hi]),
                 info={"street_width_m": float(main["width_m"]), "length_m": float(a1 - a0)})


# ----------------------------------------------------------------------------------------------
# a long street canyon


@dataclass(frozen=True)
class CanyonParams:
    """A straight street canyon along x. Lengths in metres.

    length_m: the flown length (buildings continue ``margin_m`` beyond each end); street_m: facade to
    facade where both setbacks are 0; width_m, depth_m, height_m: ranges of a building's frontage,
    depth and height; setback_p, setback_m: chance that a facade is set back from the building line
    and the range of its setback (the steps of a facade are the only planes facing along the street
    between cross streets and alleys); alley_p, alley_m: chance of an alley after a building and its
    width; cross_every_m, cross_m: spacing range and width of the cross streets; cars_per_100m: parked
    cars per 100 m of kerb on each side; points_per_m2: density of the survey; altitude_m: flight
    height above the street.
    """

    seed: int = 3
    length_m: float = 1609.0
    margin_m: float = 60.0
    street_m: float = 16.0
    width_m: tuple[float, float] = (12.0, 40.0)
    depth_m: tuple[float, float] = (12.0, 22.0)
    height_m: tuple[float, float] = (9.0, 36.0)
    setback_p: float = 0.25
    setback_m: tuple[float, float] = (0.5, 2.5)
    alley_p: float = 0.1
    alley_m: tuple[float, float] = (2.0, 5.0)
    cross_every_m: tuple[float, float] = (140.0, 240.0)
    cross_m: float = 12.0
    cars_per_100m: float = 3.0
    points_per_m2: float = 2.0
    sigma_m: float = 0.03
    altitude_m: float = 8.0


def _check_canyon(p: CanyonParams) -> None:
    ok = (20.0 <= p.length_m <= 10_000.0 and p.margin_m >= 0 and 6.0 <= p.street_m <= 60.0
          and 0 < p.points_per_m2 <= 50 and 0 <= p.setback_p <= 1 and 0 <= p.alley_p <= 1 and 0 <= p.sigma_m <= 0.5 and 1.0 <= p.altitude_m < p.height_m[0]
          and all(r[0] <= r[1] for r in (p.width_m, p.depth_m, p.height_m, p.setback_m, p.alley_m, p.cross_every_m)))
    if not ok:
        raise InputError("canyon parameters out of range (see CanyonParams)", code="invalid_canyon_params")


def canyon_world(params: CanyonParams = CanyonParams()) -> World:
    """A long street canyon (see :class:`CanyonParams`); the path is the street's centre line."""
    _check_canyon(params)
    p = params
    rng = np.random.default_rng(p.seed)
    x_lo, x_hi = -p.margin_m, p.length_m + p.margin_m
    half = p.street_m / 2
    crosses: list[tuple[float, float]] = []
    x = float(rng.uniform(*p.cross_every_m)) / 2
    while x < x_hi:
        crosses.append((x - p.cross_m / 2, x + p.cross_m / 2))
        x += float(rng.uniform(*p.cross_every_m))
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    for side in (-1, 1):
        x = x_lo
        while x < x_hi:
            w = float(rng.uniform(*p.width_m))
            x0, x1 = x, min(x + w, x_hi)
            blocked = [c for c in crosses if c[0] < x1 and c[1] > x0]
            if blocked:  # the building stops at the cross street; the next one starts after it
                x1 = blocked[0][0]
                if x1 - x0 >= 6.0:
                    boxes.append(_building(rng, p, side, half, x0, x1))
                x = blocked[0][1]
                continue
            boxes.append(_building(rng, p, side, half, x0, x1))
            x = x1 + (float(rng.uniform(*p.alley_m)) if rng.random() < p.alley_p else 0.0)
    y_out = half + p.setback_m[1] + p.depth_m[1] + 4.0
    ground = np.array([[x_lo - 5, -y_out, 0.0], [x_hi + 5, -y_out, 0.0], [x_hi + 5, y_out, 0.0], [x_lo - 5, y_out, 0.0]])
    tris = [ground[[0, 1, 2]][None], ground[[0, 2, 3]][None]]
    for lo, hi in boxes:
        tris.append(box_triangles(lo, hi))
    cars = []
    n_cars = int(round(p.cars_per_100m * (x_hi - x_lo) / 100.0))
    for side in (-1, 1):
        for cx in rng.uniform(x_lo, x_hi, n_cars):
            if any(c[0] - 3 < cx < c[1] + 3 for c in crosses):
                continue
            cy = side * (half - 1.6)
            lo = np.array([cx - 2.3, cy - 0.9, 0.0])
            hi = np.array([cx + 2.3, cy + 0.9, float(rng.uniform(1.4, 1.9))])
            cars.append((lo, hi))
            tris.append(box_triangles(lo, hi, yaw=float(rng.normal(0, 0.03))))
    triangles = np.concatenate(tris).astype(np.float64)
    cloud = _survey(rng, p, boxes, ground)
    path = np.array([[0.0, 0.0, p.altitude_m], [p.length_m, 0.0, p.altitude_m]])
    footprints = [_rect_ring(lo[0], hi[0], lo[1], hi[1]) for lo, hi in boxes]
    top = max(float(hi[2]) for _, hi in boxes)
    bounds = np.array([[x_lo - 5, -y_out, 0.0], [x_hi + 5, y_out, top]])
    return World(name="canyon", triangles=triangles, cloud=cloud, path=path, footprints=footprints,
                 sigma_m=p.sigma_m, bounds=bounds,
                 info={"street_width_m": p.street_m, "length_m": p.length_m, "buildings": len(boxes),
                       "cross_streets": len(crosses), "cars": len(cars)})


def _building(rng: np.random.Generator, p: CanyonParams, side: int, half: float, x0: float, x1: float
              ) -> tuple[np.ndarray, np.ndarray]:
    setback = float(rng.uniform(*p.setback_m)) if rng.random() < p.setback_p else 0.0
    depth = float(rng.uniform(*p.depth_m))
    height = float(rng.uniform(*p.height_m))
    front = half + setback
    y0, y1 = (front, front + depth) if side > 0 else (-front - depth, -front)
    return np.array([x0, y0, 0.0]), np.array([x1, y1, height])


def _sample_rect(rng: np.random.Generator, corner: np.ndarray, e1: np.ndarray, e2: np.ndarray, k: int) -> np.ndarray:
    a, b = rng.random((2, k))
    return corner + a[:, None] * e1 + b[:, None] * e2


def _survey(rng: np.random.Generator, p: CanyonParams, boxes: list[tuple[np.ndarray, np.ndarray]],
            ground: np.ndarray) -> np.ndarray:
    """Points on the ground (outside footprints) and on every wall and roof, ``points_per_m2`` on
    average, with Gaussian noise of ``sigma_m`` along each surface's normal."""
    parts = []
    g_lo, g_hi = ground.min(axis=0), ground.max(axis=0)
    area = float(np.prod((g_hi - g_lo)[:2]))
    pts = _sample_rect(rng, g_lo, np.array([g_hi[0] - g_lo[0], 0, 0]), np.array([0, g_hi[1] - g_lo[1], 0]),
                       int(area * p.points_per_m2))
    keep = np.ones(len(pts), bool)
    for lo, hi in boxes:
        keep &= ~((pts[:, 0] > lo[0]) & (pts[:, 0] < hi[0]) & (pts[:, 1] > lo[1]) & (pts[:, 1] < hi[1]))
    pts = pts[keep]
    pts[:, 2] += rng.normal(0, p.sigma_m, len(pts))
    parts.append(pts)
    for lo, hi in boxes:
        d = hi - lo
        faces = [  # corner, e1, e2, normal axis
            (np.array([lo[0], lo[1], hi[2]]), np.array([d[0], 0, 0]), np.array([0, d[1], 0]), 2),
            (lo, np.array([d[0], 0, 0]), np.array([0, 0, d[2]]), 1),
            (np.array([lo[0], hi[1], lo[2]]), np.array([d[0], 0, 0]), np.array([0, 0, d[2]]), 1),
            (lo, np.array([0, d[1], 0]), np.array([0, 0, d[2]]), 0),
            (np.array([hi[0], lo[1], lo[2]]), np.array([0, d[1], 0]), np.array([0, 0, d[2]]), 0),
        ]
        for corner, e1, e2, axis in faces:
            k = rng.poisson(np.linalg.norm(e1) * np.linalg.norm(e2) * p.points_per_m2)
            q = _sample_rect(rng, corner, e1, e2, k)
            q[:, axis] += rng.normal(0, p.sigma_m, k)
            parts.append(q)
    return np.concatenate(parts)


# ----------------------------------------------------------------------------------------------
# ray casting and free space


class Raycaster:
    """Open3D's RaycastingScene (Embree) on a triangle set: distances to the first hit."""

    def __init__(self, triangles: np.ndarray):
        import open3d as o3d

        tri = np.ascontiguousarray(np.asarray(triangles, np.float32).reshape(-1, 3))
        self.scene = o3d.t.geometry.RaycastingScene()
        # open3d's generated stubs list no numpy overload for Tensor, which takes numpy arrays at run time
        self.scene.add_triangles(o3d.core.Tensor(tri),  # type: ignore[call-overload]
                                 o3d.core.Tensor(np.arange(len(tri), dtype=np.uint32).reshape(-1, 3)))  # type: ignore[call-overload]
        self._o3d = o3d

    def cast(self, origins: np.ndarray, dirs: np.ndarray, threads: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(t_hit (N,) float64, inf for no hit; unit normals (N, 3) of the hit triangles). dirs: unit (N, 3)."""
        rays = np.concatenate([np.broadcast_to(origins, dirs.shape), dirs], axis=1).astype(np.float32)
        ans = self.scene.cast_rays(self._o3d.core.Tensor(rays), nthreads=threads)  # type: ignore[call-overload]  # as above
        return ans["t_hit"].numpy().astype(np.float64), ans["primitive_normals"].numpy().astype(np.float64)


class FreeSpace:
    """The navigable free space of a scene from its navigation cells' voxel fields
    (:func:`workers.navcells.decompose_grid`): a point is free when its voxel is in the ground or
    aerial band (reachable from the sky, not touched by geometry)."""

    def __init__(self, triangles: np.ndarray, voxel_m: float = 1.0):
        from workers.navcells import CellParams, decompose_grid

        dec = decompose_grid(triangles, None, CellParams(voxel_m=voxel_m, clearance_m=0.0))
        self.origin = dec.grid.origin
        self.voxel = dec.grid.voxel
        self.kind = dec.kind

    def contains(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) bool for points (N, 3); points beyond the grid's footprint count as free."""
        ijk = np.floor((np.asarray(xyz, float) - self.origin) / self.voxel).astype(np.int64)
        shape = np.asarray(self.kind.shape)
        inside = ((ijk >= 0) & (ijk < shape)).all(axis=1)
        out = np.ones(len(ijk), bool)
        i = ijk[inside]
        out[inside] = self.kind[i[:, 0], i[:, 1], i[:, 2]] > 0
        below = (ijk[:, 2] < 0)
        out[below] = False
        return out
