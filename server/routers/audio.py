"""Audio clips of acoustic sensors: upload (queued for detection + classification) and playback."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import FileResponse
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from schemas.audio import AudioAccepted, ClipPublic
from schemas.auth import Identity
from schemas.errors import ErrorBody, ForbiddenError, InputError, NotFoundError, TooLargeError
from server.db import utcnow
from server.dependencies import DbDep, Reader, StateDep, require
from server.events import durable_transaction
from server.jobs import new_id
from server.ratelimit import RATE_AUDIO, RATE_LIMITED
from server.scratch import pending, scratch_dir
from workers.acoustic.audio import load_audio

router = APIRouter(tags=["audio"])
Uploader = Annotated[Identity, Depends(require("admin", "ingest"))]

MEDIA_TYPES = {".wav": "audio/wav", ".flac": "audio/flac", ".ogg": "audio/ogg"}
_ERRORS: dict[int | str, dict[str, Any]] = {400: {"model": ErrorBody}, 401: {"model": ErrorBody}, 403: {"model": ErrorBody},
           404: {"model": ErrorBody}, 413: {"model": ErrorBody}}


def parse_start_time(raw: object) -> str:
    if raw is None or raw == "":
        return utcnow()
    try:
        t = datetime.fromisoformat(str(raw).replace("Z", "+00:00"))
        utc = t.astimezone(UTC) if t.tzinfo is not None else None
    except (ValueError, OverflowError):  # OverflowError: a time in years 1..9999 whose UTC time is not
        utc = None
    if utc is None:
        raise InputError(f"start_time must be an RFC 3339 time with a zone, e.g. 2026-05-01T12:00:00Z; got {raw!r}",
                         code="invalid_start_time", details={"field": "start_time"})
    return utc.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def clip_public(row) -> ClipPublic:
    return ClipPublic(
        id=row["id"], sensor_id=row["sensor_id"], filename=row["filename"], media_type=row["media_type"],
        bytes=row["bytes"], duration_s=row["duration_s"], sample_rate=row["sample_rate"],
        start_time=row["start_time"], created_at=row["created_at"], audio_url=f"/api/clips/{row['id']}/audio",
        job=row["job_id"] if "job_id" in row.keys() else None,
    )


@router.post(
    "/api/sensors/{sensor_id}/audio", status_code=202, response_model=AudioAccepted,
    responses={**_ERRORS, **RATE_LIMITED}, dependencies=[RATE_AUDIO],
    openapi_extra={"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
        "type": "object", "required": ["file"], "properties": {
            "file": {"type": "string", "format": "binary", "description": "WAV, FLAC or OGG"},
            "start_time": {"type": "string", "format": "date-time",
                           "description": "time of the clip's first sample (default: receipt)"},
        }}}}}},
)
async def upload_audio(sensor_id: str, request: Request, state: StateDep, who: Uploader) -> AudioAccepted:
    """Store a clip and queue its analysis; each detected, classified event appears in /api/events (source audio)."""
    if who.role == "ingest" and sensor_id not in who.sensor_ids:
        raise ForbiddenError(f"this ingest key may send audio only for its own sensors ({', '.join(who.sensor_ids)})",
                             code="foreign_sensor", details={"sensor_ids": [sensor_id], "allowed": who.sensor_ids})
    with state.db.connect() as conn:
        sensor = conn.execute("SELECT kind FROM sensors WHERE id = ?", (sensor_id,)).fetchone()
    if sensor is None:
        raise NotFoundError(f"there is no sensor {sensor_id!r}; register it with POST /api/sensors",
                            code="sensor_not_found")
    if "acoustic" not in sensor["kind"]:
        raise InputError(f"sensor {sensor_id!r} is a {sensor['kind']} sensor; audio needs an acoustic one",
                         code="not_acoustic")
    limit = state.settings.max_audio_bytes  # also enforced while the body streams in (server/bodylimit.py)
    form = await request.form(max_files=1, max_fields=5)
    try:
        upload = form.get("file")
        if not isinstance(upload, UploadFile):
            raise InputError("send the clip as the multipart field 'file'", code="missing_file")
        filename = Path(upload.filename or "clip").name
        suffix = Path(filename).suffix.lower()
        if suffix not in MEDIA_TYPES:
            raise InputError(f"{filename!r} is not a WAV, FLAC or OGG file", code="unsupported_audio_format",
                             details={"supported": sorted(MEDIA_TYPES)})
        start_time = parse_start_time(form.get("start_time"))
        data = await upload.read(limit + 1)
        if len(data) > limit:
            raise TooLargeError(f"the clip is over {limit} bytes", code="file_too_large", details={"limit": limit})
        return await run_in_threadpool(_store, state, sensor_id, filename, suffix, data, start_time)
    finally:
        await form.close()


def _store(state, sensor_id: str, filename: str, suffix: str, data: bytes, start_time: str) -> AudioAccepted:
    samples, sr = load_audio(data, name=filename)  # validates before anything is stored
    clip_id = new_id("clip")
    clips = state.settings.data_dir / "clips"
    clips.mkdir(parents=True, exist_ok=True)
    final = clips / f"{clip_id}{suffix}"
    tmp = scratch_dir(state.settings) / f"{clip_id}{suffix}.partial"
    tmp.write_bytes(data)
    job_id = new_id("job")
    now = utcnow()
    try:
        with pending(state.settings, final), durable_transaction(state.db) as conn:
            tmp.rename(final)
            conn.execute(
                "INSERT INTO clips (id, sensor_id, filename, media_type, bytes, duration_s, sample_rate, start_time, "
                "created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (clip_id, sensor_id, filename, MEDIA_TYPES[suffix], len(data), len(samples) / sr, sr, start_time, now),
            )
            conn.execute(
                "INSERT INTO jobs (id, map_id, clip_id, kind, state, stage, progress, created_at) "
                "VALUES (?, NULL, ?, 'analyze_audio', 'queued', 'queued', 0, ?)", (job_id, clip_id, now),
            )
    except BaseException:
        tmp.unlink(missing_ok=True)
        final.unlink(missing_ok=True)
        raise
    return AudioAccepted(job_id=job_id, clip_id=clip_id)


def _clip_row(db, clip_id: str):
    row = db.execute(
        "SELECT c.*, (SELECT id FROM jobs WHERE clip_id = c.id ORDER BY created_at DESC LIMIT 1) AS job_id "
        "FROM clips c WHERE c.id = ?", (clip_id,)).fetchone()
    if row is None:
        raise NotFoundError(f"there is no clip {clip_id!r}", code="clip_not_found")
    return row


@router.get("/api/clips/{clip_id}", response_model=ClipPublic, responses=_ERRORS)
def get_clip(clip_id: str, db: DbDep, _who: Reader) -> ClipPublic:
    return clip_public(_clip_row(db, clip_id))


@router.get("/api/clips/{clip_id}/audio", responses={200: {"content": {"audio/wav": {}, "audio/ogg": {}}}, **_ERRORS})
def get_clip_audio(clip_id: str, db: DbDep, state: StateDep, _who: Reader) -> FileResponse:
    row = _clip_row(db, clip_id)
    path = state.settings.data_dir / "clips" / f"{row['id']}{Path(row['filename']).suffix.lower()}"
    return FileResponse(path, media_type=row["media_type"], filename=row["filename"])

