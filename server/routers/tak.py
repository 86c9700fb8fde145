"""Events as Cursor-on-Target for TAK clients: ``GET /api/events.cot`` (a page), ``GET
/api/events/cot/stream`` (live, SSE), and the push to ``NAVTILES_TAK_URL`` started with the app."""

from __future__ import annotations

import re
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.applications import FastAPI
from fastapi.responses import StreamingResponse

from schemas.errors import ErrorBody, InputError
from schemas.events import DEFAULT_PAGE, MAX_PAGE, EventOrder
from schemas.reports import Rfc3339
from server.dependencies import DbDep, Reader, StateDep
from server.events import EventFilter, query_events, to_us
from server.events.cot import CotConfig, cot_frames, page_document
from server.events.tak import TakPusher, TakTarget, cot_stream
from server.routers.events import Labels, MinConfidence, SensorIds, Sources, Types, hub_for

router = APIRouter(prefix="/api", tags=["events"])
_ERRORS: dict[int | str, dict[str, Any]] = {400: {"model": ErrorBody}, 401: {"model": ErrorBody}, 403: {"model": ErrorBody}}


def _filter(since: datetime | None, until: datetime | None, label, sensor_id, source, type_, min_confidence
            ) -> EventFilter:
    """The filter of ``GET /api/events`` with the same parameters (so its cursors work here too)."""
    return EventFilter(
        since_us=to_us(since) if since is not None else None, until_us=to_us(until) if until is not None else None,
        labels=tuple(label or ()), sensor_ids=tuple(sensor_id or ()), sources=tuple(source or ()),
        types=tuple(type_ or ()), min_confidence=min_confidence,
    )


@router.get(
    "/events.cot", response_class=Response, responses={
        **_ERRORS, 200: {"content": {"application/xml": {"schema": {"type": "string"}}},
                         "description": "an `<events count left_out next_cursor>` document of CoT `<event>`s "
                                        "(schemas/cot/navtiles.xsd); headers X-Left-Out and X-Next-Cursor"},
    },
)
def events_cot(
    db: DbDep, state: StateDep, _who: Reader,
    since: Annotated[Rfc3339 | None, Query(description="events at or after this time (RFC 3339)")] = None,
    until: Annotated[Rfc3339 | None, Query(description="events before this time (RFC 3339)")] = None,
    label: Labels = None, sensor_id: SensorIds = None, source: Sources = None,
    type: Types = None, min_confidence: MinConfidence = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = DEFAULT_PAGE,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
    order: Annotated[EventOrder, Query(description="by (time, id): asc (oldest first) or desc")] = "asc",
) -> Response:
    """The page ``GET /api/events`` answers, as Cursor-on-Target XML: one ``<event>`` for each event
    with a WGS 84 position (as stored, or map-local on a georeferenced map); ``left_out`` (and the
    ``X-Left-Out`` header) counts the others. Follow ``next_cursor`` (``X-Next-Cursor``)."""
    filt = _filter(since, until, label, sensor_id, source, type, min_confidence)
    events, next_cursor = query_events(db, filt, limit=limit, cursor=cursor, order=order)
    frames, left_out = cot_frames(db, events, CotConfig.from_settings(state.settings))
    headers = {"X-Left-Out": str(left_out)}
    if next_cursor:
        headers["X-Next-Cursor"] = next_cursor
    return Response(page_document(frames, left_out, next_cursor), media_type="application/xml", headers=headers)


_SEQ = re.compile(r"[0-9]{1,19}")


def _after_seq(header: str | None, query: str | None) -> int | None:
    value = header if header is not None else query
    if value is None or value.strip() == "":
        return None
    if _SEQ.fullmatch(value.strip()) is None:
        raise InputError("Last-Event-ID must be the id of an event received from this stream (an integer)",
                         code="invalid_last_event_id", details={"last_event_id": value})
    return int(value.strip())


@router.get(
    "/events/cot/stream", response_class=StreamingResponse, responses={
        **_ERRORS, 200: {"content": {"text/event-stream": {"schema": {"type": "string"}}},
                         "description": "`event: cot` messages; `id` is the event's seq, `data` one CoT `<event>`"},
    },
)
async def stream_cot(
    request: Request, _who: Reader,
    label: Labels = None, sensor_id: SensorIds = None, source: Sources = None,
    type: Types = None, min_confidence: MinConfidence = None,
    last_event_id: Annotated[str | None, Header(description="resume after this event (seq)")] = None,
    after: Annotated[str | None, Query(description="resume after this seq, for clients that cannot set headers")] = None,
    timeout_s: Annotated[float | None, Query(gt=0, le=86_400, description="end the stream after this many "
                                                                          "seconds (reconnect to go on)")] = None,
    max_events: Annotated[int | None, Query(ge=1, le=1_000_000, description="end the stream once this many "
                                                                           "events are sent")] = None,
) -> StreamingResponse:
    """New events as Server-Sent Events, one ``event: cot`` each whose data is the CoT ``<event>`` on
    one line, like ``/api/events/stream`` (same filters, ``Last-Event-ID``, keep-alives). Events
    without a WGS 84 position are left out (a comment counts them)."""
    filt = _filter(None, None, label, sensor_id, source, type, min_confidence)
    after_seq = _after_seq(last_event_id, after)
    state = request.app.state.navtiles
    body = cot_stream(hub_for(request.app), state.db, CotConfig.from_settings(state.settings), filt, after_seq,
                      timeout_s=timeout_s, max_events=max_events)
    return StreamingResponse(body, media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


def start_tak_pusher(app: FastAPI) -> TakPusher | None:
    """The push to ``NAVTILES_TAK_URL`` (None when unset), following the app's event hub; stop it at shutdown."""
    state = app.state.navtiles
    s = state.settings
    if not s.tak_url:
        return None
    pusher = TakPusher(hub_for(app), state.db, TakTarget.parse(s.tak_url), CotConfig.from_settings(s),
                       queue_max=s.tak_queue, backoff_s=s.tak_backoff_s, backoff_max_s=s.tak_backoff_max_s,
                       write_timeout_s=s.tak_write_timeout_s)
    app.state.tak_pusher = pusher
    return pusher.start()
