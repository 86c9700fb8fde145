"""Points sampled on the village's surfaces in the site frame: planes, the ground around the
footprints, vehicles as boxes and trees as trunk and crown."""

from __future__ import annotations

import math

import numpy as np

from workers.democity.layout import CROWN_MAX_FACTOR, Layout, Rect, Tree, Vehicle

_GROUND_CELL_M = 0.5


def allocate(total: int, weights: np.ndarray) -> np.ndarray:
    """Split ``total`` into integer parts proportional to ``weights`` (K,) by largest remainder."""
    share = total * weights / weights.sum()
    counts = np.floor(share).astype(np.int64)
    order = np.argsort(-(share - counts), kind="stable")
    counts[order[: total - int(counts.sum())]] += 1
    return counts


def sample_convex(rng: np.random.Generator, poly: np.ndarray, k: int) -> np.ndarray:
    """k uniform points on a convex planar polygon (M, 3) -> (k, 3), by fan triangles."""
    a, b, c = poly[0], poly[1:-1], poly[2:]
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    cum = np.cumsum(areas) / areas.sum()
    tri = np.minimum(np.searchsorted(cum, rng.random(k), side="right"), len(areas) - 1)
    u, v = rng.random(k), rng.random(k)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    return a + u[:, None] * (b - a)[tri] + v[:, None] * (c - a)[tri]


def sample_ground(rng: np.random.Generator, k: int, layout: Layout, holes: list[Rect]) -> np.ndarray:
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


def vehicle_weight(v: Vehicle, wall_density: float) -> float:
    length, width = 2 * v.rect.hx, 2 * v.rect.hy
    return length * width + wall_density * 2 * (length + width) * v.height


def sample_vehicle(rng: np.random.Generator, v: Vehicle, k: int, sigma: float, wall_density: float) -> np.ndarray:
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


def tree_parts(t: Tree, wall_density: float) -> tuple[float, float]:
    """Sampling weights (crown, trunk)."""
    return _ellipsoid_area(*t.radii), wall_density * 2 * math.pi * t.trunk_r * t.trunk_h


def sample_tree(rng: np.random.Generator, t: Tree, k: int, sigma: float, wall_density: float) -> tuple[np.ndarray, int]:
    """k points on a tree: a noisy blob crown (shell plus some inner foliage) and a trunk cylinder.

    Returns ((k, 3) points, how many of them are on the trunk, which come last)."""
    crown_w, trunk_w = tree_parts(t, wall_density)
    k_trunk = int(rng.binomial(k, trunk_w / (crown_w + trunk_w)))
    k_crown = k - k_trunk
    d = rng.normal(size=(k_crown, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    shape = 1.0 + (t.bump_amps * np.exp(-np.sum((d[:, None, :] - t.bump_dirs) ** 2, axis=2) / 0.5)).sum(axis=1)
    inner = rng.random(k_crown) < 0.3
    radial = np.where(inner, np.cbrt(rng.uniform(0.2, 1.0, k_crown)), 1.0 + 0.06 * rng.standard_normal(k_crown))
    factor = np.clip(shape * radial, 0.05, CROWN_MAX_FACTOR)
    crown = np.asarray(t.crown_centre) + d * np.asarray(t.radii) * factor[:, None]
    angle = rng.uniform(0.0, 2 * math.pi, k_trunk)
    r = t.trunk_r + rng.normal(0.0, sigma, k_trunk)
    trunk = np.column_stack([t.x + r * np.cos(angle), t.y + r * np.sin(angle), t.z0 + rng.uniform(0, t.trunk_h, k_trunk)])
    return np.concatenate([crown, trunk]), k_trunk
