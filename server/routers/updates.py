"""Map updates: a new scan builds a new version (``POST /api/maps/{map_id}/updates``), and what changed
between two versions (``GET /api/maps/{map_id}/changes``, ``/changes.geojson``). docs/updates.md."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from starlette.concurrency import run_in_threadpool

from schemas.errors import ErrorBody
from schemas.maps import UNIT_SCALES
from schemas.updates import ChangeFeatureCollection, ChangeReport, UpdateCreated
from server.dependencies import Admin, DbDep, MapRow, StateDep
from server.mapstore import georef_of
from server.ratelimit import RATE_LIMITED, RATE_UPLOADS
from server.routers.maps import cloud_fields, copy_limited, staged_upload_path
from server.updates import compose, create_update_from_file, geojson, span, update_refusal

router = APIRouter(prefix="/api/maps", tags=["updates"])

_ERRORS: dict[int | str, dict[str, Any]] = {s: {"model": ErrorBody} for s in (400, 401, 403, 404, 409, 413, 422)}


@router.post(
    "/{map_id}/updates", status_code=202, response_model=UpdateCreated, responses={**_ERRORS, **RATE_LIMITED},
    dependencies=[RATE_UPLOADS],
    openapi_extra={"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
        "type": "object", "required": ["file"], "properties": {
            "file": {"type": "string", "format": "binary",
                     "description": "the new scan of part of the map (or all of it): LAS, LAZ, PLY, PCD, XYZ/CSV "
                                    "or NPY, in the map's own coordinates (its units and CRS), or in a CRS given "
                                    "by the file or by crs"},
            "units": {"type": "string", "enum": list(UNIT_SCALES),
                      "description": "units of the coordinates; default: the file's CRS units, else the map's"},
            "crs": {"type": "string", "description": "the scan's projected CRS (a georeferenced map only), when "
                                                     "the file carries none or a wrong one"},
        }}}}}},
)
async def create_update(map_id: str, request: Request, state: StateDep, _who: Admin) -> UpdateCreated:
    """Upload a new scan of the map: validated at once, then registered to the map, compared with it and
    built into a new version by a job (follow it at /api/jobs/{job_id}). The map keeps serving its
    current version until the new one is complete, then switches to it. 409 ``map_busy`` while a build
    or another update of the map is queued or running, ``map_not_ready`` before the map is built; the
    upload's 4xx as for POST /api/maps."""
    store = state.store
    row = store.row(store.reader(), map_id)
    with state.db.connect() as conn:
        refused = update_refusal(conn, row)  # before the body is stored (checked again as the job is queued)
    if refused is not None:
        raise refused
    form = await request.form(max_files=1, max_fields=10)
    try:
        upload, units, crs = cloud_fields(form)
        filename = upload.filename or ""
        tmp = staged_upload_path(state.settings, filename)
        try:
            await run_in_threadpool(copy_limited, upload, tmp, state.settings.max_upload_bytes)
            return await run_in_threadpool(create_update_from_file, state.settings, state.db, row, tmp, filename,
                                           units, crs)
        finally:
            tmp.unlink(missing_ok=True)
    finally:
        await form.close()


VersionQuery = Annotated[int | None, Query(ge=1, description="a version of the map")]


def _report(row, db, state, from_: int | None, to: int | None) -> dict:
    a, b = span(db, row, from_, to)
    return compose(state.store.map_dir(row["id"]), a, b)


@router.get("/{map_id}/changes", response_model=ChangeReport, response_model_exclude_none=True,
            responses={**_ERRORS, 200: {"content": {"application/json": {}, "application/geo+json": {}}}})
def get_changes(row: MapRow, db: DbDep, state: StateDep,
                from_: Annotated[int | None, Query(alias="from", ge=1, description="the earlier version "
                                                   "(default: the one before to)")] = None,
                to: Annotated[int | None, Query(ge=1, description="the later version (default: the newest)")] = None,
                format: Annotated[Literal["json", "geojson"], Query(description="geojson: the footprints "
                                                                    "(as /changes.geojson)")] = "json",
                all: Annotated[bool, Query(description="geojson: kept features too")] = False) -> Any:
    """What changed from version ``from`` to version ``to`` (default: the last two): per feature kept,
    moved (``moved_m``), reshaped, removed or new; the cells whose content changed; the registration of
    the update's scan (``transform``, ``registration``); totals and free space gained or lost. Over
    more than one update the updates are composed (``steps`` lists them; docs/updates.md says how).
    404 ``no_updates`` (a single version), ``version_not_found``; 422 ``invalid_version_range``."""
    report = _report(row, db, state, from_, to)
    if format == "geojson":
        from fastapi.responses import JSONResponse

        doc = geojson(report, state.store.map_dir(row["id"]), georef_of(row), all)
        return JSONResponse(ChangeFeatureCollection.model_validate(doc).model_dump(mode="json", by_alias=True),
                            media_type="application/geo+json")
    return ChangeReport.model_validate(report)


@router.get("/{map_id}/changes.geojson", response_model=ChangeFeatureCollection, responses=_ERRORS)
def get_changes_geojson(row: MapRow, db: DbDep, state: StateDep,
                        from_: Annotated[int | None, Query(alias="from", ge=1)] = None,
                        to: Annotated[int | None, Query(ge=1)] = None,
                        all: Annotated[bool, Query(description="kept features too")] = False) -> Any:
    """The change report's features as GeoJSON footprints (RFC 7946): one Feature per changed feature
    (``all``: every one), the XY outline of its plane (a wall's segment buffered to 0.5 m wide) in
    version ``to`` (a removed one's in ``from``), in WGS 84 for a georeferenced map, else map-local
    metres (``frame``); ``properties: {id, change, moved_m}``."""
    from fastapi.responses import JSONResponse

    report = _report(row, db, state, from_, to)
    doc = geojson(report, state.store.map_dir(row["id"]), georef_of(row), all)
    return JSONResponse(ChangeFeatureCollection.model_validate(doc).model_dump(mode="json", by_alias=True),
                        media_type="application/geo+json")
