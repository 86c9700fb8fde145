"""Georeferencing: where a map-local frame lies on the Earth, through pyproj.

A map's local frame is ``local = input * scale - origin`` (per axis: the horizontal unit's scale for x
and y, the vertical unit's for z). When the input's CRS is known, :class:`Georef` carries it and turns
map-local metres into the CRS's coordinates, WGS 84 (EPSG:4979: lon, lat in degrees, ellipsoidal
height in metres) and ECEF (EPSG:4978), and back. Heights follow pyproj's transformation from the CRS
as given: a compound CRS (``EPSG:7415``, ``EPSG:28992+5709``) applies its vertical datum where pyproj
can; a 2D projected CRS passes heights through as heights above the ellipsoid, in metres whatever the
horizontal unit (PROJ reads a 2D CRS's third coordinate as metres, so a height in feet is turned into
metres before it reaches pyproj).

:meth:`Georef.ecef_transform` is the affine map (a 4 × 4 matrix) that places the local frame in ECEF
over a map's bounds, fitted by least squares to pyproj's transformation of points spread over the
bounds; it carries the projection's scale and the grid's convergence, so it holds to millimetres over
a few hundred metres (the Earth's curvature bends a plane away by d² / 2R: 2 cm at 500 m from the
origin; :meth:`Georef.ecef_transform` returns its largest residual over the bounds too).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyproj
from pyproj.exceptions import CRSError, ProjError

from schemas.errors import InputError
from schemas.maps import UNIT_SCALES
from tiles.layout import MapLayout

#: WGS 84 geographic 3D: lon, lat (degrees), ellipsoidal height (m)
WGS84_3D = "EPSG:4979"
#: WGS 84 geocentric (Earth-centred, Earth-fixed), metres
ECEF = "EPSG:4978"
#: how far (degrees) a cloud may reach beyond its CRS's area of use and still count as lying in it
AREA_MARGIN_DEG = 1.0


def parse_crs(text: str) -> pyproj.CRS:
    """A projected (or compound projected + vertical) CRS from ``EPSG:n``, ``n``, WKT or PROJ JSON.

    Raises InputError ``unknown_crs`` for text pyproj does not know, ``crs_not_projected`` for a
    geographic or geocentric CRS (a map needs planar coordinates in a linear unit).
    """
    text = text.strip()
    try:
        crs = pyproj.CRS.from_user_input(int(text) if text.isdigit() else text)
    except CRSError as e:
        raise InputError(f"unknown CRS {text[:80]!r}: give an EPSG code such as EPSG:28992, or WKT ({e})",
                         code="unknown_crs", details={"crs": text[:200]}) from e
    horizontal = horizontal_crs(crs)
    if horizontal is None or not horizontal.is_projected:
        raise InputError(f"the CRS {crs.name!r} is not projected: a map needs x, y in a linear unit "
                         "(reproject the cloud, or give the projected CRS it is in)",
                         code="crs_not_projected", details={"crs": text[:200], "name": crs.name})
    return crs


def horizontal_crs(crs: pyproj.CRS) -> pyproj.CRS | None:
    """The horizontal part of ``crs`` (itself unless compound)."""
    if crs.is_compound:
        parts = [c for c in crs.sub_crs_list if not c.is_vertical]
        return parts[0] if parts else None
    return None if crs.is_vertical else crs


def vertical_crs(crs: pyproj.CRS) -> pyproj.CRS | None:
    """The vertical part of a compound ``crs``, else None."""
    if crs.is_compound:
        return next((c for c in crs.sub_crs_list if c.is_vertical), None)
    return None


def crs_unit_scales(crs: pyproj.CRS) -> tuple[float, float | None]:
    """Metres per unit of the horizontal axes and of the vertical axis (None when the CRS has none:
    a 2D CRS). The vertical axis is a compound CRS's vertical part, or a 3D CRS's third axis."""
    horizontal = horizontal_crs(crs)
    if horizontal is None or not horizontal.axis_info:
        raise InputError(f"the CRS {crs.name!r} has no horizontal axes", code="crs_not_projected")
    h = float(horizontal.axis_info[0].unit_conversion_factor)
    vertical = vertical_crs(crs)
    if vertical is not None and vertical.axis_info:
        return h, float(vertical.axis_info[0].unit_conversion_factor)
    if len(horizontal.axis_info) >= 3:
        return h, float(horizontal.axis_info[2].unit_conversion_factor)
    return h, None


def unit_name(metres_per_unit: float | None) -> str | None:
    """The name in :data:`schemas.maps.UNIT_SCALES` ("m", "ft", "us-ft") of a linear unit, None for any
    other (a link, a Clarke foot, a degree)."""
    if metres_per_unit is None:
        return None
    for name, scale in UNIT_SCALES.items():
        if abs(metres_per_unit - scale) <= 1e-9 * scale:
            return name
    return None


def crs_units(crs: pyproj.CRS) -> tuple[str | None, str | None]:
    """The unit names (see :func:`unit_name`) of a projected CRS's horizontal axes and of its vertical
    axis; (None, None) for a CRS that is not projected, None for a unit without a name or no vertical axis."""
    horizontal = horizontal_crs(crs)
    if horizontal is None or not horizontal.is_projected:
        return None, None
    h, v = crs_unit_scales(crs)
    return unit_name(h), unit_name(v)


def crs_fits(crs: pyproj.CRS, lo: Sequence[float] | np.ndarray, hi: Sequence[float] | np.ndarray) -> bool:
    """Whether coordinates spanning [lo, hi] (x, y in the CRS's units) lie where the CRS is meant for:
    every corner and the centre project back to finite longitudes and latitudes of its geodetic datum,
    within its area of use grown by :data:`AREA_MARGIN_DEG` (a CRS without an area of use, as a custom
    WKT, only needs the finite, on-Earth part)."""
    horizontal = horizontal_crs(crs)
    if horizontal is None or not horizontal.is_projected or horizontal.geodetic_crs is None:
        return False
    xs = [lo[0], hi[0], lo[0], hi[0], (lo[0] + hi[0]) / 2]
    ys = [lo[1], lo[1], hi[1], hi[1], (lo[1] + hi[1]) / 2]
    try:  # a CRS pyproj parses may still not make a transformation (a WKT with broken parameters)
        transformer = pyproj.Transformer.from_crs(horizontal, horizontal.geodetic_crs, always_xy=True)
        lon, lat = (np.asarray(v, dtype=np.float64) for v in transformer.transform(xs, ys, errcheck=False))
    except ProjError:
        return False
    if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat)) and np.all(np.abs(lat) <= 90.0)):
        return False
    area = crs.area_of_use or horizontal.area_of_use
    if area is None:
        return True
    m = AREA_MARGIN_DEG
    west, east = area.west - m, area.east + m
    lon_ok = (lon >= west) & (lon <= east) if west <= east else (lon >= west) | (lon <= east)
    return bool(np.all(lon_ok) and np.all(lat >= area.south - m) and np.all(lat <= area.north + m))


def crs_label(crs: pyproj.CRS) -> str:
    """``EPSG:n`` when pyproj identifies the CRS with confidence, else its WKT2."""
    code = crs.to_authority(min_confidence=90)
    if code is not None:
        return f"{code[0]}:{code[1]}"
    return crs.to_wkt()


@dataclass(frozen=True)
class Georef:
    """Where a map-local frame lies: ``crs`` (as :func:`crs_label` writes it, or any text
    :func:`parse_crs` takes), the local ``origin`` (metres: ``local = input * scale - origin``),
    metres per horizontal (``unit_scale``) and vertical (``vertical_unit_scale``) input unit."""

    crs: str
    origin: tuple[float, float, float]
    unit_scale: float
    vertical_unit_scale: float

    def to_json(self) -> dict:
        return {"crs": self.crs, "origin": list(self.origin), "unit_scale": self.unit_scale,
                "vertical_unit_scale": self.vertical_unit_scale}

    @classmethod
    def from_json(cls, raw: dict) -> Georef:
        return cls(crs=str(raw["crs"]), origin=tuple(float(v) for v in raw["origin"]),  # type: ignore[arg-type]
                   unit_scale=float(raw["unit_scale"]), vertical_unit_scale=float(raw["vertical_unit_scale"]))

    @property
    def pyproj_crs(self) -> pyproj.CRS:
        return _crs(self.crs)

    @property
    def name(self) -> str:
        return self.pyproj_crs.name

    def _scales(self) -> np.ndarray:
        return np.array([self.unit_scale, self.unit_scale, self.vertical_unit_scale], dtype=np.float64)

    def local_to_crs(self, xyz: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(N, 3) map-local metres → (N, 3) coordinates in the CRS's own units."""
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        return (p + np.asarray(self.origin, dtype=np.float64)) / self._scales()

    def crs_to_local(self, xyz: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(N, 3) coordinates in the CRS's units → (N, 3) map-local metres."""
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        return p * self._scales() - np.asarray(self.origin, dtype=np.float64)

    def _pyproj_in(self, crs_xyz: np.ndarray) -> np.ndarray:
        """CRS coordinates as pyproj takes them: heights in the CRS's vertical unit, or in metres (as
        heights above the ellipsoid) when the CRS has no vertical axis."""
        p = np.array(crs_xyz, dtype=np.float64)
        p[:, 2] *= self.vertical_unit_scale / _height_unit(self.crs)
        return p

    def _pyproj_out(self, pyproj_xyz: np.ndarray) -> np.ndarray:
        p = np.array(pyproj_xyz, dtype=np.float64)
        p[:, 2] *= _height_unit(self.crs) / self.vertical_unit_scale
        return p

    def local_to_wgs84(self, xyz: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(N, 3) map-local metres → (N, 3) lon, lat (degrees), ellipsoidal height (m)."""
        return _apply(_transformer(self.crs, WGS84_3D), self._pyproj_in(self.local_to_crs(xyz)))

    def wgs84_to_local(self, lonlath: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(N, 3) lon, lat (degrees), ellipsoidal height (m) → (N, 3) map-local metres."""
        p = np.asarray(lonlath, dtype=np.float64).reshape(-1, 3)
        return self.crs_to_local(self._pyproj_out(_apply(_transformer(WGS84_3D, self.crs), p)))

    def local_to_ecef(self, xyz: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(N, 3) map-local metres → (N, 3) ECEF metres."""
        return _apply(_transformer(self.crs, ECEF), self._pyproj_in(self.local_to_crs(xyz)))

    def origin_wgs84(self) -> tuple[float, float, float]:
        """lon, lat (degrees), ellipsoidal height (m) of the local frame's origin."""
        lon, lat, h = self.local_to_wgs84([[0.0, 0.0, 0.0]])[0]
        return float(lon), float(lat), float(h)

    def ecef_transform(self, bounds_min: Sequence[float] | np.ndarray,
                       bounds_max: Sequence[float] | np.ndarray) -> tuple[np.ndarray, float]:
        """(4 × 4 affine matrix taking map-local metres to ECEF, its largest residual in m over the bounds).

        Fitted by least squares to pyproj's ECEF of a 5 × 5 × 3 lattice spanning the bounds (grown to
        at least 1 m along each axis), relative to the origin's ECEF so that the fit keeps millimetres.
        """
        lo = np.asarray(bounds_min, dtype=np.float64)
        hi = np.asarray(bounds_max, dtype=np.float64)
        mid = (lo + hi) / 2.0
        half = np.maximum((hi - lo) / 2.0, 0.5)
        lo, hi = mid - half, mid + half
        axes = [np.linspace(lo[i], hi[i], n) for i, n in enumerate((5, 5, 3))]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        ecef = self.local_to_ecef(grid)
        base = self.local_to_ecef([[0.0, 0.0, 0.0]])[0]
        design = np.hstack([grid, np.ones((len(grid), 1))])
        coef, *_ = np.linalg.lstsq(design, ecef - base, rcond=None)  # (4, 3): rows x, y, z, 1
        m = np.eye(4)
        m[:3, :3] = coef[:3].T
        m[:3, 3] = coef[3] + base
        residual = float(np.max(np.linalg.norm(design @ coef - (ecef - base), axis=1)))
        return m, residual


def load_georef(map_dir: Path) -> Georef | None:
    """The :class:`Georef` a map's ingest stage recorded (``cloud/meta.json``), None when the map has none."""
    raw = json.loads(MapLayout(map_dir).cloud_meta.read_text()).get("georef")
    return Georef.from_json(raw) if raw else None


def tileset_transform(matrix: np.ndarray) -> list[float]:
    """A 4 × 4 matrix as 3D Tiles and glTF write it: 16 numbers, column-major."""
    return [float(v) for v in np.asarray(matrix, dtype=np.float64).T.reshape(16)]


def georef_for(crs_text: str, origin: Sequence[float], unit_scale: float,
               vertical_unit_scale: float | None = None) -> Georef:
    """The :class:`Georef` of a map whose input is in ``crs_text`` (checked by :func:`parse_crs`)."""
    crs = parse_crs(crs_text)
    return Georef(crs=crs_label(crs), origin=tuple(float(v) for v in origin),  # type: ignore[arg-type]
                  unit_scale=float(unit_scale),
                  vertical_unit_scale=float(unit_scale if vertical_unit_scale is None else vertical_unit_scale))


@functools.lru_cache(maxsize=64)
def _crs(text: str) -> pyproj.CRS:
    return pyproj.CRS.from_user_input(int(text) if text.isdigit() else text)


@functools.lru_cache(maxsize=64)
def _height_unit(text: str) -> float:
    """Metres per unit of the heights pyproj reads and writes in the CRS ``text``: its vertical axis's
    unit, metres when it has none (PROJ takes a 2D CRS's third coordinate as metres whatever its
    horizontal unit)."""
    vertical = crs_unit_scales(_crs(text))[1]
    return 1.0 if vertical is None else vertical


@functools.lru_cache(maxsize=64)
def _transformer(src: str, dst: str) -> pyproj.Transformer:
    try:
        return pyproj.Transformer.from_crs(_crs(src), _crs(dst), always_xy=True)
    except (ProjError, CRSError) as e:
        raise InputError(f"pyproj cannot transform from this CRS ({e})", code="crs_transform_failed") from e


def _apply(transformer: pyproj.Transformer, p: np.ndarray) -> np.ndarray:
    x, y, z = transformer.transform(p[:, 0], p[:, 1], p[:, 2])
    out = np.stack([np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64),
                    np.asarray(z, dtype=np.float64)], axis=1)
    if not np.all(np.isfinite(out)):
        raise InputError("pyproj cannot transform these coordinates (outside the CRS's area of use?)",
                         code="crs_transform_failed")
    return out
