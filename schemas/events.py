"""Events: what sensors reported or the server detected in their audio, queried, exported and streamed."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import WireModel
from schemas.reports import ReportType
from schemas.sensors import GeoPosition, LocalPosition, Position, PositionFrame

EventSource = Literal["report", "audio"]
EventOrder = Literal["asc", "desc"]

DEFAULT_PAGE = 100
MAX_PAGE = 1000


class EventFields(WireModel):
    """The fields of an event that its JSON and its GeoJSON properties share (all but where it is)."""

    id: str
    seq: int = Field(ge=1, description="insertion order on this server: the stream's event id (Last-Event-ID)")
    sensor_id: str
    time: str = Field(description="when it happened (RFC 3339, UTC)")
    type: ReportType
    label: str | None
    confidence: float | None
    cpm: float | None = Field(description="radiation counts per minute")
    usv_h: float | None = Field(description="dose rate in µSv/h: cpm / the sensor's cpm_per_usv_h")
    source: EventSource
    onset_s: float | None = Field(None, description="start within the audio clip (source audio)")
    offset_s: float | None = Field(None, description="end within the audio clip (source audio)")
    report_id: str | None = Field(None, description="the report it came from (source report)")
    clip_id: str | None = Field(None, description="the audio clip it was detected in (source audio)")
    received_at: str = Field(description="when the server stored it")


class EventPublic(EventFields):
    """One event. Radiation readings carry ``cpm`` and ``usv_h``; acoustic events a ``label``."""

    position: Position | None = Field(description="where: the report's position, else the sensor's")
    map_id: str | None = Field(description="the map whose local frame an {x, y, z} position is in")
    position_local: LocalPosition | None = Field(
        None, description="the position in map_id's local frame: as given, or converted from WGS 84 when map_id "
                          "is georeferenced; null otherwise")
    position_wgs84: GeoPosition | None = Field(
        None, description="the position in WGS 84: as given, or converted from the map-local frame when map_id "
                          "is georeferenced; null otherwise")


class EventsPage(WireModel):
    events: list[EventPublic]
    next_cursor: str | None = Field(description="pass as cursor for the next page; null on the last page")


class PointGeometry(WireModel):
    type: Literal["Point"]
    coordinates: list[float] = Field(
        min_length=3, max_length=3,
        description="[lon, lat, alt] (degrees, metres above the WGS 84 ellipsoid) for wgs84, [x, y, z] in metres "
                    "for map_local (see properties.frame)",
    )


class EventProperties(EventFields):
    """An event's fields except its position (``position_local`` and ``position_wgs84`` included), plus the
    frame the geometry is in."""

    frame: PositionFrame | None = Field(description="wgs84 (RFC 7946 coordinates) or map_local (map_id's frame). "
                                                    "Every event of a georeferenced map is wgs84")
    map_id: str | None
    position_local: LocalPosition | None = Field(
        None, description="the position in map_id's local frame when known (given so, or converted)")
    position_wgs84: GeoPosition | None = Field(
        None, description="the position in WGS 84 when known (given so, or converted): the geometry's")


class EventFeature(WireModel):
    type: Literal["Feature"]
    id: str
    geometry: PointGeometry | None
    properties: EventProperties


class EventFeatureCollection(WireModel):
    """GeoJSON (RFC 7946) of a page of events; ``next_cursor`` is a foreign member for paging."""

    type: Literal["FeatureCollection"]
    features: list[EventFeature]
    next_cursor: str | None
