from __future__ import annotations

import re
import shutil
import uuid
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from schemas.errors import ErrorBody, InputError, TooLargeError
from schemas.maps import UNIT_SCALES, MapCreated, MapPublic, MapsPublic
from schemas.planes import PlanesPublic
from server.dependencies import Admin, DbDep, MapRow, Reader, StateDep
from server.ingest import create_map_from_file, parse_sigma
from server.ratelimit import RATE_LIMITED, RATE_UPLOADS
from server.scratch import scratch_dir
from server.views import map_public
from workers.ingest import given_crs

router = APIRouter(prefix="/api/maps", tags=["maps"])

_ERRORS: dict[int | str, dict[str, Any]] = {400: {"model": ErrorBody}, 401: {"model": ErrorBody}, 403: {"model": ErrorBody}, 413: {"model": ErrorBody}}
_CHUNK = 1 << 20


@router.post(
    "", status_code=202, response_model=MapCreated, responses={**_ERRORS, **RATE_LIMITED}, dependencies=[RATE_UPLOADS],
    openapi_extra={"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
        "type": "object", "required": ["file"], "properties": {
            "file": {"type": "string", "format": "binary",
                     "description": "point cloud: LAS, LAZ, PLY, PCD, XYZ/CSV or NPY"},
            "name": {"type": "string"},
            "units": {"type": "string", "enum": list(UNIT_SCALES),
                      "description": "units of the coordinates; default: the file's CRS units, else m"},
            "crs": {"type": "string",
                    "description": "the coordinates' projected CRS, for files that carry none or carry a wrong "
                                   "one (it wins over the file's): EPSG:28992, 28992, a compound CRS with a "
                                   "vertical datum (EPSG:7415, EPSG:28992+5709), WKT or PROJ JSON; it brings "
                                   "its units, which units may restate but not contradict"},
            "sigma_m": {"type": "number", "exclusiveMinimum": 0, "maximum": 1,
                        "description": "the sensor's noise along surface normals, m (default 0.05); "
                                       "planes take points within 4 sigma"},
        }}}}}},
)
async def create_map(request: Request, state: StateDep, _who: Admin) -> MapCreated:
    """Upload a point cloud; it is validated at once, then built in the background (see the job)."""
    limit = state.settings.max_upload_bytes  # the whole body's limit is enforced as it streams in (server/bodylimit.py)
    form = await request.form(max_files=1, max_fields=10)
    try:
        upload, units, crs = cloud_fields(form)
        name = form.get("name")
        sigma_m = parse_sigma(form.get("sigma_m"))  # type: ignore[arg-type]
        filename = upload.filename or ""
        settings = state.settings
        tmp = staged_upload_path(settings, filename)
        try:
            await run_in_threadpool(_copy_limited, upload, tmp, limit)
            return await run_in_threadpool(
                create_map_from_file, settings, state.db, tmp, filename,
                name if isinstance(name, str) else None, units or None, sigma_m, crs,
            )
        finally:
            tmp.unlink(missing_ok=True)
    finally:
        await form.close()


def cloud_fields(form) -> tuple[UploadFile, str | None, str | None]:
    """(file, units, crs) of a point-cloud upload's form (POST /api/maps and its updates), checked:
    InputError ``missing_file``, ``unknown_units`` and the CRS's codes, before the file is stored."""
    upload = form.get("file")
    if not isinstance(upload, UploadFile):
        raise InputError("send the point cloud as the multipart field 'file'", code="missing_file")
    units = form.get("units")
    if units is not None and (not isinstance(units, str) or units not in UNIT_SCALES):
        raise InputError(f"unknown units {units!r}; use one of {', '.join(UNIT_SCALES)}",
                         code="unknown_units", details={"allowed": list(UNIT_SCALES)})
    crs = form.get("crs")
    crs = crs if isinstance(crs, str) and crs.strip() else None
    given_crs(crs, units)  # a bad CRS is refused before the file is stored
    return upload, units or None, crs


def staged_upload_path(settings, filename: str) -> Path:
    """Where an upload's file is written in this process's scratch space, named by its suffix when plain."""
    suffix = Path(filename).suffix.lower()[:8]
    # the client's suffix names the staged file only if it is plain (a NUL byte in it made open() fail)
    suffix = suffix if re.fullmatch(r"\.[a-z0-9]{1,7}", suffix) else ""
    return scratch_dir(settings) / f"upload_{uuid.uuid4().hex}{suffix}"


def copy_limited(upload: UploadFile, dest: Path, limit: int) -> None:
    """Stream an upload's file to ``dest``; TooLargeError ``file_too_large`` past ``limit`` bytes."""
    _copy_limited(upload, dest, limit)


def _copy_limited(upload: UploadFile, dest: Path, limit: int) -> None:
    upload.file.seek(0)
    written = 0
    with open(dest, "wb") as out:
        while chunk := upload.file.read(_CHUNK):
            written += len(chunk)
            if written > limit:
                raise TooLargeError(f"the upload is over the limit of {limit} bytes", code="file_too_large",
                                    details={"limit": limit})
            out.write(chunk)


@router.get("", response_model=MapsPublic)
def list_maps(db: DbDep, state: StateDep, _who: Reader) -> MapsPublic:
    rows = db.execute("SELECT * FROM maps ORDER BY created_at, id").fetchall()
    return MapsPublic(maps=[map_public(db, r, state.tile_urls) for r in rows])


@router.get("/{map_id}", response_model=MapPublic, responses={404: {"model": ErrorBody}})
def get_map(row: MapRow, db: DbDep, state: StateDep) -> MapPublic:
    """The map; once built, ``tileset_url`` is a signed URL (a token of an hour) when the server signs tile URLs."""
    return map_public(db, row, state.tile_urls)


@router.delete("/{map_id}", status_code=204, response_class=Response, responses={404: {"model": ErrorBody}})
def delete_map(row: MapRow, state: StateDep, _who: Admin) -> Response:
    """Delete the map, its jobs (a running one stops) and all its files."""
    with state.db.transaction() as conn:
        conn.execute("DELETE FROM maps WHERE id = ?", (row["id"],))
    shutil.rmtree(state.store.map_dir(row["id"]), ignore_errors=True)
    return Response(status_code=204)


@router.get("/{map_id}/planes", response_model=PlanesPublic, responses={404: {"model": ErrorBody}, 409: {"model": ErrorBody}})
def get_planes(row: MapRow, state: StateDep) -> Response:
    """The map's planar features with their descriptors (normal, offset, inliers) and support outlines."""
    return Response(state.store.planes_file(row).read_bytes(), media_type="application/json")
