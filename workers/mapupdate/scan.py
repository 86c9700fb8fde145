"""A re-survey file brought into a map's local frame, as an upload's cloud is (workers/ingest.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyproj

from schemas.errors import InputError
from workers.geo import Georef, parse_crs
from workers.ingest import column_bounds, resolve_frame, to_local
from workers.io.formats import PointCloud
from workers.pipeline import load_cloud


def scan_to_local(cloud: PointCloud, map_dir: Path, units: str | None = None,
                  crs: str | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float32 map-local metres and the colours of a scan of the map at ``map_dir``.

    The scan's units and CRS are resolved as an upload's (``units``, ``crs``, else the file's). A
    georeferenced map takes a scan in another projected CRS reprojected into its own (horizontally;
    heights are scaled to metres as they are); a scan without a CRS is taken to be in the map's
    frame before the origin is subtracted: ``local = input * unit_scale - origin`` with the map's
    origin (cloud/meta.json). InputError ``scan_crs_without_map_crs`` when the scan names a CRS
    other than a map that has none."""
    _xyz, _rgb, meta = load_cloud(Path(map_dir))
    xyz = np.asarray(cloud.xyz, np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not len(xyz):
        raise InputError("the scan holds no points", code="too_few_points")
    if not np.isfinite(xyz).all():
        raise InputError("the scan has NaN or infinite coordinates: remove them", code="non_finite_coordinates")
    lo, hi = column_bounds(xyz)
    frame = resolve_frame(units, crs, cloud, lo, hi)
    origin = tuple(float(v) for v in meta.origin)
    georef = None if meta.georef is None else Georef.from_json(meta.georef)
    if frame.crs is not None and georef is not None and not frame.crs.equals(georef.pyproj_crs):
        to_map = pyproj.Transformer.from_crs(frame.crs, parse_crs(georef.crs), always_xy=True)
        x, y = to_map.transform(xyz[:, 0], xyz[:, 1])
        moved = np.stack([np.asarray(x), np.asarray(y), xyz[:, 2] * frame.vertical_unit_scale], axis=1)
        scales = np.array([georef.unit_scale, georef.unit_scale, 1.0])
        return to_local(moved, scales, origin), cloud.rgb  # type: ignore[arg-type]
    if frame.crs is not None and georef is None:
        raise InputError("the scan names a CRS but the map has none: give the scan in the map's frame "
                         "(leave --crs out)", code="scan_crs_without_map_crs")
    scales = np.array([frame.unit_scale, frame.unit_scale, frame.vertical_unit_scale])
    return to_local(xyz, scales, origin), cloud.rgb  # type: ignore[arg-type]
