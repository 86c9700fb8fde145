"""Writing events: the one write path for reports and audio detections.

Writers call :func:`insert_events` inside a :func:`~server.events.writers.durable_transaction`, then
:func:`~server.events.hub.publish_committed` after the commit; :func:`store_events` does all three.
"""

from __future__ import annotations

import hashlib
import sqlite3
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from schemas.errors import InputError, NotFoundError
from schemas.events import EventPublic
from schemas.sensors import GeoPosition, LocalPosition
from server.db import Database, utcnow
from server.events.hub import publish_committed
from server.events.rows import events_from_rows, position_columns, to_us
from server.events.writers import durable_transaction


@dataclass(slots=True)
class NewEvent:
    """An event to store. ``position`` None takes the sensor's; ``usv_h`` comes from ``cpm`` and the
    sensor's ``cpm_per_usv_h``. ``time`` must be timezone-aware."""

    sensor_id: str
    time: datetime
    type: str
    source: str
    label: str | None = None
    confidence: float | None = None
    cpm: float | None = None
    position: LocalPosition | GeoPosition | None = None
    onset_s: float | None = None
    offset_s: float | None = None
    report_id: str | None = None
    report_hash: bytes | None = None
    clip_id: str | None = None
    id: str | None = None


def event_id_for_report(report_id: str) -> str:
    """The event id of a report: derived from the report id, so the same report always gets the same id."""
    return "ev_" + hashlib.blake2b(report_id.encode("utf-8"), digest_size=10).hexdigest()


_INSERT = (
    "INSERT INTO events (id, sensor_id, time_us, type, label, confidence, cpm, usv_h, frame, px, py, pz, "
    "map_id, source, onset_s, offset_s, report_id, report_hash, clip_id, received_at) "
    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
)


def insert_events(conn: sqlite3.Connection, events: Sequence[NewEvent]) -> list[EventPublic]:
    """Store ``events`` inside the caller's write transaction; returns them as the API shows them.

    Raises NotFoundError (``sensor_not_found``) when a sensor is not registered, and InputError for a
    ``report`` event without ``report_id`` or an ``audio`` event with one. The events reach live
    streams once the caller has committed and called :func:`publish_committed` (or, from another
    process, at the next poll).
    """
    if not events:
        return []
    rows = event_rows(events, sensor_frames(conn, {e.sensor_id for e in events}), utcnow())
    return events_from_rows(write_rows(conn, rows), rows)


SensorFrame = tuple[str, float, float, float, "str | None", float]
"""(frame, px, py, pz, map_id, cpm_per_usv_h) of a sensor: what its events inherit."""


def sensor_frames(conn: sqlite3.Connection, ids: set[str]) -> dict[str, SensorFrame]:
    found: dict[str, SensorFrame] = {}
    ordered = sorted(ids)
    for i in range(0, len(ordered), 500):
        chunk = ordered[i:i + 500]
        q = f"SELECT id, frame, px, py, pz, map_id, cpm_per_usv_h FROM sensors WHERE id IN ({','.join('?' * len(chunk))})"
        for r in conn.execute(q, chunk):
            found[r[0]] = (r[1], r[2], r[3], r[4], r[5], r[6])
    return found


def event_rows(events: Sequence[NewEvent], sensors: dict[str, SensorFrame], received: str) -> list[tuple]:
    """The ``events`` table rows of ``events`` (no database access): positions default to the sensor's,
    ``usv_h = cpm / cpm_per_usv_h``, ids derived from the report id (or random for other sources)."""
    rows = []
    for e in events:
        s = sensors.get(e.sensor_id)
        if s is None:
            raise NotFoundError(f"there is no sensor {e.sensor_id!r}; register it with POST /api/sensors",
                                code="sensor_not_found", details={"sensor_id": e.sensor_id})
        if (e.source == "report") != (e.report_id is not None):
            raise InputError("events from reports carry their report_id, others none", code="invalid_event_source",
                             details={"source": e.source, "report_id": e.report_id})
        if e.time.tzinfo is None:
            raise InputError("event times must be timezone-aware", code="naive_time")
        frame: str | None
        a: float | None
        b: float | None
        c: float | None
        if e.position is None:
            frame, a, b, c = s[0], s[1], s[2], s[3]
        else:
            frame, a, b, c = position_columns(e.position)
        event_id = e.id or (event_id_for_report(e.report_id) if e.report_id else "ev_" + uuid.uuid4().hex[:20])
        usv_h = e.cpm / s[5] if e.cpm is not None else None
        rows.append((event_id, e.sensor_id, to_us(e.time), e.type, e.label, e.confidence, e.cpm, usv_h,
                     frame, a, b, c, s[4], e.source, e.onset_s, e.offset_s, e.report_id, e.report_hash,
                     e.clip_id, received))
    return rows


def write_rows(conn: sqlite3.Connection, rows: Sequence[tuple]) -> int:
    """Insert rows made by :func:`event_rows` (inside a write transaction); returns the first row's seq."""
    if not rows:
        return 0
    conn.executemany(_INSERT, rows)
    last = conn.execute("SELECT last_insert_rowid()").fetchone()[0]
    return last - len(rows) + 1  # one writer at a time: the rows of one statement get consecutive seqs
    # (on PostgreSQL too: durable_transaction's lock serialises the only callers of the seq sequence)


def store_events(db: Database, events: Sequence[NewEvent]) -> list[EventPublic]:
    """Insert, commit durably and publish: for jobs (e.g. audio detection) that write events on their own."""
    with durable_transaction(db) as conn:
        stored = insert_events(conn, events)
    publish_committed(db.path, stored)
    return stored
