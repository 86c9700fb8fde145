"""Validation of a read cloud and its move into the map-local frame (metres, float32).

``local = input * unit_scale - origin`` with the origin's x, y the floor of the bounding-box centre
and z the floor of the lowest point, all in metres (see the public contract, "Frames"); z scales by the
vertical unit, which differs from the horizontal one only for a georeferenced map whose CRS says so.

Units and CRS (:func:`resolve_frame`):

- a ``crs`` given with the upload wins over the file's and brings its own units: x, y in its axis
  unit, z in its vertical part's (a compound CRS such as ``EPSG:7415``), else in the horizontal unit.
  ``units`` may restate the CRS's horizontal unit; one that contradicts it is refused
  (``units_contradict_crs``): both came from the caller and cannot both be true.
- else the file's CRS places the map when it is projected, its unit has a name (m, ft, us-ft) and the
  cloud lies within its area of use (:func:`workers.geo.crs_fits`); the file's units (from that CRS)
  apply. ``units`` that contradict them override the file's header as they always did, and then the
  file's CRS, which they contradict, is not used: the map is not georeferenced.
- else no CRS: ``units``, else the file's, else metres, on every axis.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyproj

from schemas.errors import InputError, TooLargeError
from schemas.maps import UNIT_SCALES
from workers.geo import Georef, crs_fits, crs_label, crs_units, parse_crs
from workers.io import PointCloud, read_point_cloud


@dataclass(frozen=True)
class Limits:
    """What an upload may hold. Coordinates and extents are checked after unit scaling."""

    max_points: int = 50_000_000
    min_points: int = 10
    max_abs_coordinate_m: float = 1e8
    max_extent_m: float = 100_000.0
    min_extent_m: float = 0.01


@dataclass(frozen=True)
class LocalCloud:
    """A validated cloud in the map-local frame.

    xyz: (N, 3) float32 metres, ``input * unit_scale - origin``; rgb: (N, 3) uint8 or None.
    origin: metres (x, y: floor of the bbox centre; z: floor of the minimum z).
    bounds_min / bounds_max: axis-aligned bounds of ``xyz`` (local frame).
    """

    xyz: np.ndarray
    rgb: np.ndarray | None
    origin: tuple[float, float, float]
    unit_scale: float
    units: str
    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    dropped: int
    source_format: str
    #: where the local frame lies, when the input's CRS is known
    georef: Georef | None = None
    #: metres per input unit of z, when it differs from ``unit_scale`` (a georeferenced map only)
    vertical_unit_scale: float | None = None

    def __len__(self) -> int:
        return int(self.xyz.shape[0])


def resolve_units(requested: str | None, from_file: str | None) -> tuple[str, float]:
    """The units to apply and their scale (metres per unit): ``requested`` wins, then the file's, then "m".

    Raises InputError ``unknown_units`` (details ``{"allowed": [...]}``) for a name not in UNIT_SCALES.
    """
    allowed = list(UNIT_SCALES)
    for value in (requested, from_file):
        if value is None or (isinstance(value, str) and not value.strip()):
            continue
        name = value.strip().lower()
        if name not in UNIT_SCALES:
            raise InputError(
                f"Unknown units '{value}'; use one of {', '.join(allowed)}.",
                code="unknown_units",
                details={"allowed": allowed, "units": value},
            )
        return name, UNIT_SCALES[name]
    return "m", UNIT_SCALES["m"]


@dataclass(frozen=True)
class Frame:
    """How an input's coordinates become map-local metres: the horizontal and vertical units and
    their scales (metres per unit), and the CRS that places the map (None: not georeferenced) with its
    label (:func:`workers.geo.crs_label`)."""

    units: str
    unit_scale: float
    vertical_units: str
    vertical_unit_scale: float
    crs: pyproj.CRS | None = None
    label: str | None = None


def given_crs(crs: str | None, units: str | None = None) -> pyproj.CRS | None:
    """The CRS a caller gave (None for none or blank), checked: InputError ``unknown_crs``,
    ``crs_not_projected``, ``unsupported_crs_units`` (a unit other than m, ft, us-ft) or
    ``units_contradict_crs`` (``units`` given too and naming another unit than the CRS's)."""
    if crs is None or not crs.strip():
        return None
    parsed = parse_crs(crs)
    horizontal, _vertical = crs_units(parsed)
    if horizontal is None:
        raise InputError(f"the CRS {parsed.name!r} is in a unit navtiles does not take; use one in "
                         f"{', '.join(UNIT_SCALES)}", code="unsupported_crs_units",
                         details={"crs": crs.strip()[:200], "allowed": list(UNIT_SCALES)})
    requested = resolve_units(units, None)[0] if units is not None and units.strip() else None
    if requested is not None and requested != horizontal:
        raise InputError(f"units={requested} contradicts the CRS {parsed.name!r}, whose coordinates are in "
                         f"{horizontal}; leave units out (the CRS states them) or give the CRS the data is in",
                         code="units_contradict_crs",
                         details={"units": requested, "crs_units": horizontal, "crs": crs.strip()[:200]})
    return parsed


def resolve_frame(units: str | None, crs: str | None, cloud: PointCloud,
                  lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> Frame:
    """The :class:`Frame` of ``cloud`` given the caller's ``units`` and ``crs`` (rules: module doc).

    lo, hi: the cloud's bounds in its own units (x, y), to check that the file's CRS fits them
    (without them the file's CRS is taken as it is). Raises what :func:`given_crs` and
    :func:`resolve_units` raise.
    """
    given = given_crs(crs, units)
    if given is not None:
        horizontal, vertical = crs_units(given)
        assert horizontal is not None
        vertical = vertical or horizontal
        return Frame(horizontal, UNIT_SCALES[horizontal], vertical, UNIT_SCALES[vertical], given, crs_label(given))
    name, scale = resolve_units(units, cloud.units)
    placed = _file_crs(cloud, name, lo, hi)
    if placed is None:
        return Frame(name, scale, name, scale)
    vertical = cloud.vertical_units if cloud.vertical_units in UNIT_SCALES else name
    assert vertical is not None
    if lo is not None and hi is not None:
        scales = np.array([scale, scale, UNIT_SCALES[vertical]])
        try:  # pyproj places every corner of the cloud (the fit over its bounds would fail later otherwise)
            Georef(crs=cloud.crs, origin=(0.0, 0.0, 0.0), unit_scale=scale,  # type: ignore[arg-type]
                   vertical_unit_scale=UNIT_SCALES[vertical]).ecef_transform(np.asarray(lo) * scales,
                                                                             np.asarray(hi) * scales)
        except InputError:
            return Frame(name, scale, name, scale)
    return Frame(name, scale, vertical, UNIT_SCALES[vertical], placed, cloud.crs)


def _file_crs(cloud: PointCloud, units: str, lo: np.ndarray | None, hi: np.ndarray | None) -> pyproj.CRS | None:
    """The file's CRS when it places the map (projected, in ``units``, fitting the cloud), else None."""
    if not cloud.crs:
        return None
    try:
        crs = parse_crs(cloud.crs)
    except InputError:
        return None
    if crs_units(crs)[0] != units:
        return None
    if lo is not None and hi is not None and not crs_fits(crs, lo, hi):
        return None
    return crs


def _axis_names(mask: np.ndarray) -> list[str]:
    return [a for a, bad in zip("xyz", mask, strict=True) if bad]


def check_count(n: int, limits: Limits) -> None:
    """TooLargeError ``too_many_points`` / InputError ``too_few_points`` for a cloud of ``n`` points."""
    if n > limits.max_points:
        raise TooLargeError(
            f"The cloud has {n} points, more than the limit of {limits.max_points}; thin or split it.",
            code="too_many_points",
            details={"points": n, "limit": limits.max_points},
        )
    if n < limits.min_points:
        raise InputError(
            f"The cloud has {n} point(s); at least {limits.min_points} are needed to build a map.",
            code="too_few_points",
            details={"points": n, "minimum": limits.min_points},
        )


def non_finite(bad: int, first: int) -> InputError:
    """The InputError ``non_finite_coordinates`` of ``bad`` rows, the first at index ``first``."""
    return InputError(
        f"{bad} point(s) have NaN or infinite coordinates (first at index {first}); "
        "remove them before uploading.",
        code="non_finite_coordinates",
        details={"count": bad, "first_index": first},
    )


def frame_of(cloud: PointCloud, units: str | None, crs: str | None, lo: np.ndarray, hi: np.ndarray,
             limits: Limits) -> tuple[Frame, np.ndarray, tuple[float, float, float]]:
    """The frame, per-axis scales and origin of a cloud whose finite coordinates (file units) span
    [lo, hi] (``cloud`` gives the file's units and CRS; its points are not read). Raises InputError
    ``coordinates_out_of_range`` or ``degenerate_cloud`` (see :func:`prepare_cloud`)."""
    frame = resolve_frame(units, crs, cloud, lo, hi)
    scales = np.array([frame.unit_scale, frame.unit_scale, frame.vertical_unit_scale])
    lo, hi = lo * scales, hi * scales
    extent = hi - lo
    biggest = np.maximum(np.abs(lo), np.abs(hi))
    if (biggest > limits.max_abs_coordinate_m).any():
        axes = _axis_names(biggest > limits.max_abs_coordinate_m)
        raise InputError(
            f"Coordinates reach {float(biggest.max()):.6g} m on {', '.join(axes)}, beyond the limit of "
            f"{limits.max_abs_coordinate_m:.6g} m; check the units or reproject the cloud.",
            code="coordinates_out_of_range",
            details={"max_abs_coordinate_m": float(biggest.max()), "limit_m": limits.max_abs_coordinate_m,
                     "axes": axes},
        )
    if (extent > limits.max_extent_m).any():
        axes = _axis_names(extent > limits.max_extent_m)
        raise InputError(
            f"The cloud spans {float(extent.max()):.6g} m on {', '.join(axes)}, more than the "
            f"{limits.max_extent_m:.6g} m a map may cover; check the units or split the cloud.",
            code="coordinates_out_of_range",
            details={"extent_m": [float(e) for e in extent], "limit_m": limits.max_extent_m, "axes": axes},
        )
    if (extent < limits.min_extent_m).all():
        raise InputError(
            f"All points lie within {float(extent.max()):.3g} m of each other (below "
            f"{limits.min_extent_m} m in every axis); the cloud has no shape to map.",
            code="degenerate_cloud",
            details={"extent_m": [float(e) for e in extent], "min_extent_m": limits.min_extent_m},
        )
    origin = (
        float(math.floor((lo[0] + hi[0]) / 2.0)),
        float(math.floor((lo[1] + hi[1]) / 2.0)),
        float(math.floor(lo[2])),
    )
    return frame, scales, origin


def prepare_cloud(cloud: PointCloud, units: str | None = None, *, crs: str | None = None,
                  limits: Limits = Limits()) -> LocalCloud:
    """Validate ``cloud`` and move it into the map-local frame; georeference it when a CRS is known
    (``crs``, else the file's: see the module doc).

    cloud.xyz: (N, 3) in file units. Returns LocalCloud with xyz (N, 3) float32.
    Raises TooLargeError ``too_many_points``; InputError ``unknown_units``, the CRS's codes
    (:func:`given_crs`, ``crs_transform_failed``), ``too_few_points``, ``non_finite_coordinates``,
    ``coordinates_out_of_range`` or ``degenerate_cloud``.
    """
    resolve_units(units, cloud.units)
    given_crs(crs, units)
    xyz = np.asarray(cloud.xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"cloud.xyz must have shape (N, 3), got {xyz.shape}")
    n = int(xyz.shape[0])
    check_count(n, limits)
    if not np.isfinite(xyz).all():
        finite_rows = np.isfinite(xyz).all(axis=1)
        raise non_finite(int(n - np.count_nonzero(finite_rows)), int(np.argmin(finite_rows)))
    lo, hi = column_bounds(xyz)
    frame, scales, origin = frame_of(cloud, units, crs, lo, hi, limits)
    local = to_local(xyz, scales, origin)
    bmin, bmax = column_bounds(local)
    georef = None
    if frame.crs is not None and frame.label is not None:
        georef = Georef(crs=frame.label, origin=origin, unit_scale=frame.unit_scale,
                        vertical_unit_scale=frame.vertical_unit_scale)
        georef.ecef_transform(bmin, bmax)  # InputError crs_transform_failed where pyproj cannot place it
    rgb = cloud.rgb
    if rgb is not None:
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        if rgb.shape != xyz.shape:
            raise ValueError(f"cloud.rgb must have shape {xyz.shape}, got {rgb.shape}")
    return LocalCloud(
        xyz=local,
        rgb=rgb,
        origin=origin,
        unit_scale=frame.unit_scale,
        units=frame.units,
        bounds_min=(float(bmin[0]), float(bmin[1]), float(bmin[2])),
        bounds_max=(float(bmax[0]), float(bmax[1]), float(bmax[2])),
        dropped=int(cloud.dropped),
        source_format=cloud.source_format,
        georef=georef,
        vertical_unit_scale=None if frame.vertical_unit_scale == frame.unit_scale else frame.vertical_unit_scale,
    )


def column_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis (min, max) of points (N, 3) as two (3,) float64 arrays.

    Column by column: numpy's ``min(axis=0)`` over an (N, 3) C-order array is many times slower.
    """
    lo = np.array([float(points[:, i].min()) for i in range(points.shape[1])])
    hi = np.array([float(points[:, i].max()) for i in range(points.shape[1])])
    return lo, hi


def to_local(xyz: np.ndarray, unit_scale: float | np.ndarray, origin: tuple[float, float, float]) -> np.ndarray:
    """(N, 3) input coordinates to (N, 3) float32 local metres; scaling and subtraction in float64.

    unit_scale: metres per unit, one for every axis or (3,) per axis."""
    out = np.zeros((xyz.shape[0], 3), dtype=np.float32)
    scales = np.broadcast_to(np.asarray(unit_scale, dtype=np.float64), (3,))
    for axis in range(3):
        column = np.asarray(xyz[:, axis], dtype=np.float64) * float(scales[axis])
        column -= origin[axis]
        out[:, axis] = column
    return out


def load_cloud(
    path: Path,
    units: str | None = None,
    *,
    crs: str | None = None,
    fmt: str | None = None,
    limits: Limits = Limits(),
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> LocalCloud:
    """Read ``path`` (format from ``fmt`` or the extension) and :func:`prepare_cloud` it.

    ``units`` and ``crs`` are checked before the file is read, and the point limit before its body is.
    name: the file's name for error messages (default: the path's name).
    """
    resolve_units(units, None)
    given_crs(crs, units)
    cloud = read_point_cloud(Path(path), fmt=fmt, max_points=limits.max_points, progress=progress, name=name)
    return prepare_cloud(cloud, units, crs=crs, limits=limits)


def load_las_chunked(
    path: Path,
    out_dir: Path,
    units: str | None = None,
    *,
    crs: str | None = None,
    limits: Limits = Limits(),
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
    chunk_points: int = 1_000_000,
) -> LocalCloud:
    """:func:`load_cloud` of a LAS / LAZ (or COPC) file without holding its arrays in memory: two passes,
    the first for the bounds (hence the frame and origin) and the colour depth (over the raw records of
    an uncompressed file: ``LasChunks.raw_scan``; else over laspy's chunk iterator), the second writing ``out_dir/xyz.npy`` ((N, 3) float32, an ``np.lib.format.open_memmap``)
    and ``out_dir/rgb.npy`` ((N, 3) uint8, when the file has colour) chunk by chunk. The result equals
    ``load_cloud(path, ...)`` bit for bit (the same float64 operations on every coordinate); its
    ``xyz`` and ``rgb`` are the memmaps. Memory: a few chunks of ``chunk_points`` points.
    Raises what :func:`load_cloud` raises.
    """
    from workers.io.las import LasChunks

    resolve_units(units, None)
    given_crs(crs, units)
    las = LasChunks(Path(path), max_points=limits.max_points, name=name)
    n = las.count
    check_count(n, limits)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    wide_max = 0
    seen = 0
    fast = las.raw_scan(chunk_points)
    if fast is not None and not (np.isfinite(fast[0]).all() and np.isfinite(fast[1]).all()):
        fast = None  # a non-finite scale or offset: the decoded pass below names the first bad point
    if fast is not None:
        lo, hi, wide_max = fast
        if progress is not None:
            progress(0.5)
    decoded = las.chunks(chunk_points) if fast is None else ()
    for xyz, wide in decoded:
        finite_rows = np.isfinite(xyz).all(axis=1)
        if not finite_rows.all():
            bad = int(len(xyz) - np.count_nonzero(finite_rows))  # counted in this chunk
            first = seen + int(np.argmin(finite_rows))
            raise non_finite(bad, first)
        c_lo, c_hi = column_bounds(xyz)
        lo, hi = np.minimum(lo, c_lo), np.maximum(hi, c_hi)
        if wide is not None and wide.size:
            wide_max = max(wide_max, int(wide.max()))
        seen += len(xyz)
        if progress is not None:
            progress(0.5 * seen / n)
    cloud = PointCloud(xyz=np.zeros((0, 3)), rgb=None, units=las.units, source_format=las.fmt,
                       vertical_units=las.vertical_units, crs=las.crs)
    frame, scales, origin = frame_of(cloud, units, crs, lo, hi, limits)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    local = np.lib.format.open_memmap(out_dir / "xyz.npy", mode="w+", dtype=np.float32, shape=(n, 3))
    rgb = (np.lib.format.open_memmap(out_dir / "rgb.npy", mode="w+", dtype=np.uint8, shape=(n, 3))
           if las.has_rgb else None)
    bmin = np.full(3, np.inf)
    bmax = np.full(3, -np.inf)
    done = 0
    for xyz, wide in las.chunks(chunk_points):
        k = len(xyz)
        part = to_local(xyz, scales, origin)
        local[done:done + k] = part
        p_lo, p_hi = column_bounds(part)
        bmin, bmax = np.minimum(bmin, p_lo), np.maximum(bmax, p_hi)
        if rgb is not None:
            rgb[done:done + k] = wide.astype(np.uint8) if wide_max <= 255 else (wide >> 8).astype(np.uint8)
        done += k
        if progress is not None:
            progress(0.5 + 0.5 * done / n)
    local.flush()
    if rgb is not None:
        rgb.flush()
    georef = None
    if frame.crs is not None and frame.label is not None:
        georef = Georef(crs=frame.label, origin=origin, unit_scale=frame.unit_scale,
                        vertical_unit_scale=frame.vertical_unit_scale)
        georef.ecef_transform(bmin, bmax)
    return LocalCloud(
        xyz=local, rgb=rgb, origin=origin, unit_scale=frame.unit_scale, units=frame.units,
        bounds_min=(float(bmin[0]), float(bmin[1]), float(bmin[2])),
        bounds_max=(float(bmax[0]), float(bmax[1]), float(bmax[2])),
        dropped=0, source_format=las.fmt, georef=georef,
        vertical_unit_scale=None if frame.vertical_unit_scale == frame.unit_scale else frame.vertical_unit_scale,
    )
