"""A district: a street grid of villages laid side by side over a square kilometre or more.

The site (``DistrictParams.size_m``) is cut into a grid of blocks of about ``block_m``; each block is
a village of :func:`workers.democity.layout.make_layout` (its main street along x, cross streets,
front and rear rows, vehicles, trees) laid out with its own random stream ``(seed, i, j)`` and
moved to its place. The district's ground is one level plane (z = 0), so every block's buildings,
vehicles and trees stand on it; the block's own slope is not used. Neighbouring blocks' main
streets line up to within the villages' jitter (±3 % of the block depth), so a main street runs
across the whole district, and the site margins of two blocks make an 8 m lane between them.
Points are then sampled exactly as for the village (:func:`workers.democity.city.sample_layout`),
with the truth in the same schema. Deterministic for a given ``params``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from schemas.errors import InputError
from workers.democity.city import sample_layout
from workers.democity.layout import Building, Layout, Rect, Street, Tree, Vehicle, make_layout
from workers.democity.model import MAX_OUTLIER_FRACTION, MAX_SIGMA_M, SIZE_LIMITS_M, DemoCity

DISTRICT_SIZE_LIMITS_M = ((200.0, 5000.0), (200.0, 5000.0))
DISTRICT_MIN_POINTS, DISTRICT_MAX_POINTS = 100_000, 100_000_000


@dataclass(frozen=True)
class DistrictParams:
    """What to generate. ``size_m``: the site (x, y), 1 km x 1 km by default; ``block_m``: the wanted
    size of one village block (the site is cut into round(size / block) blocks per axis, each within
    the village's own size limits). 10 M points over 1 km² is 10 points per m² (the village's default
    is 49). The other fields are the village's (:class:`workers.democity.CityParams`)."""

    seed: int = 7
    points: int = 10_000_000
    sigma_m: float = 0.03
    outlier_fraction: float = 0.02
    size_m: tuple[float, float] = (1000.0, 1000.0)
    block_m: tuple[float, float] = (200.0, 125.0)
    wall_density: float = 0.6
    rotation_deg: float = 0.0

    def blocks(self) -> tuple[int, int]:
        """Blocks along x and y."""
        return (max(1, round(self.size_m[0] / self.block_m[0])), max(1, round(self.size_m[1] / self.block_m[1])))


def check_district(params: DistrictParams) -> None:
    p = params.points
    if isinstance(p, bool) or not isinstance(p, numbers.Integral) or not DISTRICT_MIN_POINTS <= p <= DISTRICT_MAX_POINTS:
        raise InputError(f"points must be an integer from {DISTRICT_MIN_POINTS:,} to {DISTRICT_MAX_POINTS:,}, "
                         f"got {p!r}.", code="invalid_points", details={"points": repr(p)})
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
    if not (len(size) == 2 and all(isinstance(v, numbers.Real) and lo <= v <= hi
                                   for v, (lo, hi) in zip(size, DISTRICT_SIZE_LIMITS_M, strict=True))):
        (xlo, xhi), (ylo, yhi) = DISTRICT_SIZE_LIMITS_M
        raise InputError(f"size_m must be (x, y) with x in {xlo:g}..{xhi:g} m and y in {ylo:g}..{yhi:g} m, "
                         f"got {size!r}.", code="invalid_size", details={"size_m": repr(size)})
    nb = params.blocks()
    block = (size[0] / nb[0], size[1] / nb[1])
    if not all(lo <= v <= hi for v, (lo, hi) in zip(block, SIZE_LIMITS_M, strict=True)):
        (xlo, xhi), (ylo, yhi) = SIZE_LIMITS_M
        raise InputError(f"block_m gives blocks of {block[0]:.1f} x {block[1]:.1f} m; a block must be "
                         f"{xlo:g}..{xhi:g} m by {ylo:g}..{yhi:g} m.", code="invalid_block",
                         details={"block_m": repr(params.block_m)})


def _shift(r: Rect, dx: float, dy: float) -> Rect:
    return Rect(r.cx + dx, r.cy + dy, r.hx, r.hy, r.yaw)


def make_district_layout(params: DistrictParams) -> Layout:
    """Every block's village layout moved to its place in one level layout (buildings renumbered)."""
    nbx, nby = params.blocks()
    bx, by = params.size_m[0] / nbx, params.size_m[1] / nby
    streets: list[Street] = []
    buildings: list[Building] = []
    vehicles: list[Vehicle] = []
    trees: list[Tree] = []
    for j in range(nby):
        for i in range(nbx):
            block = make_layout(np.random.default_rng([int(params.seed), i, j]), (bx, by))
            dx, dy = i * bx, j * by
            streets += [dataclasses.replace(s, id=f"{i}-{j}-{s.id}", rect=_shift(s.rect, dx, dy))
                        for s in block.streets]
            for b in block.buildings:
                b.id, b.rect, b.base_z = len(buildings), _shift(b.rect, dx, dy), 0.0
                buildings.append(b)
            vehicles += [dataclasses.replace(v, rect=_shift(v.rect, dx, dy), z0=0.0) for v in block.vehicles]
            trees += [dataclasses.replace(t, x=t.x + dx, y=t.y + dy, z0=0.0,
                                          crown_centre=(t.crown_centre[0] + dx, t.crown_centre[1] + dy,
                                                        t.crown_centre[2] - t.z0))
                      for t in block.trees]
    # main streets first (the truth's canyon is the first one), then the cross streets
    streets.sort(key=lambda s: s.kind != "main")
    return Layout((float(params.size_m[0]), float(params.size_m[1])), (0.0, 0.0), streets, buildings, vehicles, trees)


def generate_district(params: DistrictParams = DistrictParams(),
                      progress: Callable[[float], None] | None = None) -> DemoCity:
    """The district of ``params`` as a labelled, coloured point cloud with its ground truth (the
    village's schema: planes, buildings, streets, clutter). Raises InputError for bad parameters."""
    check_district(params)
    return sample_layout(params, np.random.default_rng(int(params.seed)), make_district_layout(params),  # type: ignore[arg-type]
                         progress)
