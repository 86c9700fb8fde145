"""The demo city's public constants and records: the frame, the limits, the labels, the parameters."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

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


def check_params(params: CityParams) -> None:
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
