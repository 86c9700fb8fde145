"""How events are stored in and read from their table: times as integer microseconds, positions as
(frame, px, py, pz) columns, and rows turned into the API's :class:`EventPublic`."""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta

from schemas.events import EventPublic
from schemas.sensors import GeoPosition, LocalPosition

_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def to_us(t: datetime) -> int:
    """An aware datetime as integer microseconds since the Unix epoch (exact, no float rounding)."""
    d = t - _EPOCH
    return (d.days * 86_400 + d.seconds) * 1_000_000 + d.microseconds


def format_us(us: int) -> str:
    """Microseconds since the epoch as RFC 3339 in UTC: ``...T12:00:00Z``, ``.250Z`` or ``.250001Z``."""
    t = _EPOCH + timedelta(microseconds=us)
    base = f"{t.year:04d}-{t.month:02d}-{t.day:02d}T{t.hour:02d}:{t.minute:02d}:{t.second:02d}"
    micro = t.microsecond
    if micro == 0:
        return base + "Z"
    if micro % 1000 == 0:
        return f"{base}.{micro // 1000:03d}Z"
    return f"{base}.{micro:06d}Z"


def position_columns(p: LocalPosition | GeoPosition | None) -> tuple[str | None, float | None, float | None, float | None]:
    """(frame, px, py, pz) as stored: x, y, z for map_local, lat, lon, alt for wgs84."""
    if p is None:
        return None, None, None, None
    if isinstance(p, GeoPosition):
        return "wgs84", p.lat, p.lon, p.alt
    return "map_local", p.x, p.y, p.z


def given_sides(p: LocalPosition | GeoPosition | None) -> tuple[LocalPosition | None, GeoPosition | None]:
    """(position_local, position_wgs84) as far as the position itself tells (the side it was given in);
    the other side needs its map's georeference (:func:`server.geoframe.with_positions`)."""
    return (p if isinstance(p, LocalPosition) else None), (p if isinstance(p, GeoPosition) else None)


def position_from_columns(frame: str | None, a: float | None, b: float | None, c: float | None
                          ) -> LocalPosition | GeoPosition | None:
    if a is None or b is None or c is None:  # position_columns writes all four columns or none
        return None
    if frame == "wgs84":
        return GeoPosition.model_construct(lat=a, lon=b, alt=c)
    if frame == "map_local":
        return LocalPosition.model_construct(x=a, y=b, z=c)
    return None


COLUMNS = ("seq, id, sensor_id, time_us, type, label, confidence, cpm, usv_h, frame, px, py, pz, map_id, "
           "source, onset_s, offset_s, report_id, clip_id, received_at")
"""The columns queries select, in the order :func:`event_from_row` reads them."""


def events_from_rows(first_seq: int, rows: Sequence[tuple]) -> list[EventPublic]:
    """Rows made by :func:`server.events.store.event_rows` as the API shows them, once inserted with
    consecutive seqs from ``first_seq``."""
    return [_inserted(first_seq + i, r) for i, r in enumerate(rows)]


def _inserted(seq: int, r: tuple) -> EventPublic:
    position = position_from_columns(r[8], r[9], r[10], r[11])
    local, wgs84 = given_sides(position)
    return EventPublic.model_construct(
        id=r[0], seq=seq, sensor_id=r[1], time=format_us(r[2]), type=r[3], label=r[4], confidence=r[5],
        cpm=r[6], usv_h=r[7], position=position, map_id=r[12],
        source=r[13], onset_s=r[14], offset_s=r[15], report_id=r[16], clip_id=r[18], received_at=r[19],
        position_local=local, position_wgs84=wgs84,
    )


def event_from_row(r: sqlite3.Row | tuple) -> EventPublic:
    """A row selected with :data:`COLUMNS` (in that order) as the API shows it (the position's other side,
    which needs the map's georeference, not yet: :func:`server.geoframe.with_positions`)."""
    position = position_from_columns(r[9], r[10], r[11], r[12])
    local, wgs84 = given_sides(position)
    return EventPublic.model_construct(
        seq=r[0], id=r[1], sensor_id=r[2], time=format_us(r[3]), type=r[4], label=r[5], confidence=r[6],
        cpm=r[7], usv_h=r[8], position=position, map_id=r[13],
        source=r[14], onset_s=r[15], offset_s=r[16], report_id=r[17], clip_id=r[18], received_at=r[19],
        position_local=local, position_wgs84=wgs84,
    )
