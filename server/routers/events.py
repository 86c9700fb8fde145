"""``GET /api/events`` (keyset pages), ``/api/events.geojson`` and the live ``/api/events/stream``."""

from __future__ import annotations

import re
import threading
from collections.abc import Sequence
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.applications import FastAPI
from fastapi.responses import StreamingResponse

from schemas.errors import ErrorBody, InputError
from schemas.events import (
    DEFAULT_PAGE,
    MAX_PAGE,
    EventFeature,
    EventFeatureCollection,
    EventOrder,
    EventProperties,
    EventPublic,
    EventSource,
    EventsPage,
    PointGeometry,
)
from schemas.reports import ReportType, Rfc3339
from schemas.sensors import GeoPosition
from server.dependencies import DbDep, Reader
from server.events import EventFilter, EventHub, event_stream, query_events, register_hub, to_us
from server.geoframe import events_with_positions

router = APIRouter(prefix="/api", tags=["events"])
_ERRORS: dict[int | str, dict[str, Any]] = {400: {"model": ErrorBody}, 401: {"model": ErrorBody}, 403: {"model": ErrorBody}}
_HUB_GUARD = threading.Lock()


def hub_for(app: FastAPI) -> EventHub:
    """The app's event hub, made on first use (``app.state.events_hub``; tests may set their own)."""
    with _HUB_GUARD:
        hub = getattr(app.state, "events_hub", None)
        if hub is None:
            hub = register_hub(EventHub(app.state.navtiles.db))
            app.state.events_hub = hub
        return hub


Labels = Annotated[list[str] | None, Query(description="any of these labels (repeat the parameter)")]
SensorIds = Annotated[list[str] | None, Query(description="any of these sensors (repeat the parameter)")]
Sources = Annotated[list[EventSource] | None, Query(description="report and/or audio")]
Types = Annotated[list[ReportType] | None, Query(description="acoustic_event and/or radiation")]
MinConfidence = Annotated[float | None, Query(ge=0.0, le=1.0, description="events with confidence ≥ this")]


def _filter(since: datetime | None, until: datetime | None, label: list[str] | None,
            sensor_id: list[str] | None, source: Sequence[str] | None, type_: Sequence[str] | None,
            min_confidence: float | None) -> EventFilter:
    return EventFilter(
        since_us=to_us(since) if since is not None else None, until_us=to_us(until) if until is not None else None,
        labels=tuple(label or ()), sensor_ids=tuple(sensor_id or ()), sources=tuple(source or ()),
        types=tuple(type_ or ()), min_confidence=min_confidence,
    )


@router.get("/events", response_model=EventsPage, responses=_ERRORS)
def list_events(
    db: DbDep, _who: Reader,
    since: Annotated[Rfc3339 | None, Query(description="events at or after this time (RFC 3339)")] = None,
    until: Annotated[Rfc3339 | None, Query(description="events before this time (RFC 3339)")] = None,
    label: Labels = None, sensor_id: SensorIds = None, source: Sources = None,
    type: Types = None, min_confidence: MinConfidence = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = DEFAULT_PAGE,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
    order: Annotated[EventOrder, Query(description="by (time, id): asc (oldest first) or desc")] = "asc",
) -> EventsPage:
    """Events matching every filter, a page at a time in (time, id) order; follow ``next_cursor``.
    An event of a georeferenced map has both ``position_local`` and ``position_wgs84``; of another map,
    the side its position was given in."""
    filt = _filter(since, until, label, sensor_id, source, type, min_confidence)
    events, next_cursor = query_events(db, filt, limit=limit, cursor=cursor, order=order)
    return EventsPage(events=events_with_positions(db, events), next_cursor=next_cursor)


def feature(e: EventPublic) -> EventFeature:
    """An event as a GeoJSON Point: [lon, lat, alt] when its position is (or, on a georeferenced map,
    converts to) WGS 84 (``position_wgs84``), else [x, y, z] in ``map_id``'s local frame."""
    p = e.position
    if p is None:
        geometry, frame = None, None
    elif e.position_wgs84 is not None or isinstance(p, GeoPosition):
        g = e.position_wgs84 if e.position_wgs84 is not None else p
        assert isinstance(g, GeoPosition)
        geometry, frame = PointGeometry(type="Point", coordinates=[g.lon, g.lat, g.alt]), "wgs84"
    else:
        geometry, frame = PointGeometry(type="Point", coordinates=[p.x, p.y, p.z]), "map_local"
    props = e.model_dump(exclude={"position", "map_id", "position_local", "position_wgs84"})
    return EventFeature(type="Feature", id=e.id, geometry=geometry,
                        properties=EventProperties(**props, frame=frame, map_id=e.map_id,
                                                   position_local=e.position_local,
                                                   position_wgs84=e.position_wgs84))


@router.get(
    "/events.geojson", response_model=EventFeatureCollection, responses=_ERRORS,
    response_class=Response,
)
def events_geojson(
    db: DbDep, _who: Reader,
    since: Annotated[Rfc3339 | None, Query()] = None, until: Annotated[Rfc3339 | None, Query()] = None,
    label: Labels = None, sensor_id: SensorIds = None, source: Sources = None,
    type: Types = None, min_confidence: MinConfidence = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = DEFAULT_PAGE,
    cursor: Annotated[str | None, Query()] = None,
    order: Annotated[EventOrder, Query()] = "asc",
) -> Response:
    """The same page as ``GET /api/events`` as a GeoJSON FeatureCollection (``application/geo+json``).
    Each feature's ``properties.frame`` says whether its Point is WGS 84 (RFC 7946: [lon, lat, alt],
    degrees and metres above the WGS 84 ellipsoid) or map-local metres. Every event of a georeferenced
    map is WGS 84, its local position in ``properties.position_local``; events of other maps keep the
    frame they were given in."""
    filt = _filter(since, until, label, sensor_id, source, type, min_confidence)
    events, next_cursor = query_events(db, filt, limit=limit, cursor=cursor, order=order)
    events = events_with_positions(db, events)
    fc = EventFeatureCollection(type="FeatureCollection", features=[feature(e) for e in events],
                                next_cursor=next_cursor)
    return Response(fc.model_dump_json(), media_type="application/geo+json")


_SEQ = re.compile(r"[0-9]{1,19}")


def _after_seq(header: str | None, query: str | None) -> int | None:
    value = header if header is not None else query
    if value is None or value.strip() == "":
        return None
    # ASCII digits only (str.isdigit also takes '²', which int() refuses), and no more than a seq can have
    if _SEQ.fullmatch(value.strip()) is None:
        raise InputError("Last-Event-ID must be the id of an event received from this stream (an integer)",
                         code="invalid_last_event_id", details={"last_event_id": value})
    return int(value.strip())


@router.get(
    "/events/stream", response_class=StreamingResponse, responses={
        **_ERRORS, 200: {"content": {"text/event-stream": {"schema": {"type": "string"}}},
                         "description": "`event: event` messages; `id` is the event's seq, `data` an EventPublic"},
    },
)
async def stream_events(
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
    """New events as Server-Sent Events, one ``event: event`` each, with keep-alive comments while idle.
    With ``Last-Event-ID`` (what EventSource sends when it reconnects) the events stored after that
    one come first, so nothing is lost between connections."""
    filt = _filter(None, None, label, sensor_id, source, type, min_confidence)
    after_seq = _after_seq(last_event_id, after)
    hub = hub_for(request.app)
    return StreamingResponse(
        event_stream(hub, filt, after_seq, timeout_s=timeout_s, max_events=max_events), media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
