"""Turn an uploaded file into a map: validate it fully, store the prepared cloud, queue the build job.

Validation happens before anything is stored, so a rejected upload leaves no map, job or file behind.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from schemas.errors import InputError
from schemas.maps import MapCreated
from server.db import Database, utcnow
from server.jobs import enqueue, new_id
from server.scratch import pending, scratch_dir
from server.settings import Settings
from workers.ingest import Limits, prepare_cloud
from workers.io import detect_format, read_point_cloud
from workers.pipeline import save_cloud

MAX_NAME = 200


def clean_name(name: str | None, filename: str) -> str:
    name = (name or "").strip() or Path(filename).stem or "map"
    if len(name) > MAX_NAME:
        raise InputError(f"the map name has {len(name)} characters; use at most {MAX_NAME}", code="name_too_long")
    return name


def parse_sigma(raw: str | float | None) -> float | None:
    """The optional sensor noise σ (m) of an upload: a number in (0, 1]."""
    if raw is None or raw == "":
        return None
    try:
        sigma = float(raw)
    except (TypeError, ValueError):
        sigma = float("nan")
    if not (0.0 < sigma <= 1.0):
        raise InputError(f"sigma_m must be the sensor noise in metres, in (0, 1]; got {raw!r}",
                         code="invalid_sigma", details={"field": "sigma_m"})
    return sigma


def create_map_from_file(
    settings: Settings, db: Database, upload: Path, filename: str, name: str | None, units: str | None,
    sigma_m: float | None = None, crs: str | None = None,
) -> MapCreated:
    """Validate ``upload`` (named ``filename`` by the client), store the map and queue its build.

    crs: the coordinates' CRS when the caller gives one (it wins over the file's; see workers.ingest).

    ``upload`` is the caller's temporary file; it is never moved into the data directory.
    Raises InputError/TooLargeError; on any failure nothing stays behind.
    """
    fmt = detect_format(filename)
    name = clean_name(name, filename)
    size = upload.stat().st_size
    cloud = read_point_cloud(upload, fmt=fmt, max_points=settings.max_points, name=filename)
    local = prepare_cloud(cloud, units, crs=crs, limits=Limits(max_points=settings.max_points))
    del cloud

    map_id = new_id("map")
    staging = scratch_dir(settings) / f"{map_id}.staging"
    final = settings.maps_dir / map_id
    try:
        meta = save_cloud(local, staging)
        settings.maps_dir.mkdir(parents=True, exist_ok=True)
        with pending(settings, final), db.transaction() as conn:
            staging.rename(final)
            conn.execute(
                "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, "
                "origin, bounds, points, dropped_points, params, georef) "
                "VALUES (?, ?, 'processing', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    map_id, name, utcnow(), meta.source_format, size, meta.units, meta.unit_scale,
                    json.dumps(list(meta.origin)),
                    json.dumps({"min": list(meta.bounds_min), "max": list(meta.bounds_max)}),
                    meta.points, meta.dropped,
                    json.dumps({"sigma_m": sigma_m} if sigma_m is not None else {}),
                    json.dumps(meta.georef) if meta.georef is not None else None,
                ),
            )
            job_id = enqueue(conn, "build_map", map_id)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        shutil.rmtree(final, ignore_errors=True)
        raise
    return MapCreated(map_id=map_id, job_id=job_id)
