"""Reading events: the filters of ``GET /api/events``, keyset paging with opaque cursors, and reads
by seq for the live stream."""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import sqlite3
from dataclasses import dataclass
from datetime import datetime

from schemas.errors import InputError
from schemas.events import EventPublic
from server.events.rows import COLUMNS, event_from_row, to_us


@dataclass(frozen=True)
class EventFilter:
    """The filters of ``GET /api/events``: ``since`` inclusive, ``until`` exclusive (microseconds);
    ``min_confidence`` keeps only events with a confidence at least that high; each tuple is "any of"."""

    since_us: int | None = None
    until_us: int | None = None
    labels: tuple[str, ...] = ()
    sensor_ids: tuple[str, ...] = ()
    sources: tuple[str, ...] = ()
    types: tuple[str, ...] = ()
    min_confidence: float | None = None

    def where(self) -> tuple[list[str], list]:
        """SQL conditions (ANDed) and their parameters."""
        sql: list[str] = []
        params: list = []
        if self.since_us is not None:
            sql.append("time_us >= ?")
            params.append(self.since_us)
        if self.until_us is not None:
            sql.append("time_us < ?")
            params.append(self.until_us)
        for column, values in (("label", self.labels), ("sensor_id", self.sensor_ids),
                               ("source", self.sources), ("type", self.types)):
            if values:
                # one JSON parameter whatever the list's length: SQLite caps the variables of a statement
                sql.append(f"{column} IN (SELECT value FROM json_each(?))")
                params.append(json.dumps(sorted(set(values))))
        if self.min_confidence is not None:
            sql.append("confidence >= ?")
            params.append(self.min_confidence)
        return sql, params

    def matches(self, e: EventPublic) -> bool:
        """The same predicate as :meth:`where`, on an event in memory (for the live stream)."""
        if self.labels and e.label not in self.labels:
            return False
        if self.sensor_ids and e.sensor_id not in self.sensor_ids:
            return False
        if self.sources and e.source not in self.sources:
            return False
        if self.types and e.type not in self.types:
            return False
        if self.min_confidence is not None and (e.confidence is None or e.confidence < self.min_confidence):
            return False
        if self.since_us is not None or self.until_us is not None:
            t = to_us(datetime.fromisoformat(e.time))
            if self.since_us is not None and t < self.since_us:
                return False
            if self.until_us is not None and t >= self.until_us:
                return False
        return True

    def fingerprint(self) -> str:
        """A short digest of the filters, so a cursor is not reused with other filters."""
        text = json.dumps([self.since_us, self.until_us, sorted(self.labels), sorted(self.sensor_ids),
                           sorted(self.sources), sorted(self.types), self.min_confidence])
        return hashlib.blake2b(text.encode(), digest_size=6).hexdigest()


def encode_cursor(time_us: int, event_id: str, filt: EventFilter, order: str) -> str:
    raw = json.dumps({"t": time_us, "i": event_id, "f": filt.fingerprint(), "o": order}, separators=(",", ":"))
    return base64.urlsafe_b64encode(raw.encode()).decode().rstrip("=")


def decode_cursor(cursor: str, filt: EventFilter, order: str) -> tuple[int, str]:
    """(time_us, id) after which the next page starts. InputError when the cursor is not one of ours or
    was made with other filters or another order."""
    try:
        data = json.loads(base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)))
        t, i, f, o = data["t"], data["i"], data["f"], data["o"]
        if not (type(t) is int and isinstance(i, str) and isinstance(f, str) and isinstance(o, str)):  # not a bool
            raise TypeError
    except (ValueError, TypeError, KeyError, binascii.Error, UnicodeDecodeError, RecursionError):  # deep nesting
        raise InputError("the cursor is not valid; pass next_cursor from the previous page unchanged",
                         code="invalid_cursor") from None
    if f != filt.fingerprint() or o != order:
        raise InputError("the cursor belongs to a query with other filters or order; keep them while paging",
                         code="cursor_mismatch")
    return t, i


def query_events(conn: sqlite3.Connection, filt: EventFilter, *, limit: int, cursor: str | None = None,
                 order: str = "asc") -> tuple[list[EventPublic], str | None]:
    """One page of events ordered by (time, id) (``asc`` or ``desc``) and the cursor of the next page.

    Keyset paging: a page starts strictly after the previous page's last (time, id), so pages never
    repeat or skip an event that existed while paging. ``limit`` ≥ 1.
    """
    sql, params = filt.where()
    desc = order == "desc"
    if cursor:  # an empty cursor (`?cursor=`) is the first page
        t, i = decode_cursor(cursor, filt, order)
        sql.append("(time_us, id) < (?, ?)" if desc else "(time_us, id) > (?, ?)")
        params += [t, i]
    where = f"WHERE {' AND '.join(sql)}" if sql else ""
    direction = "DESC" if desc else "ASC"
    rows = conn.execute(
        f"SELECT {COLUMNS} FROM events {where} ORDER BY time_us {direction}, id {direction} LIMIT ?",
        [*params, limit + 1],
    ).fetchall()
    more = len(rows) > limit
    rows = rows[:limit]
    events = [event_from_row(r) for r in rows]
    next_cursor = encode_cursor(rows[-1][3], rows[-1][1], filt, order) if more else None
    return events, next_cursor


def events_after(conn: sqlite3.Connection, seq: int, limit: int) -> list[EventPublic]:
    """Events stored after ``seq``, in insertion order."""
    rows = conn.execute(f"SELECT {COLUMNS} FROM events WHERE seq > ? ORDER BY seq LIMIT ?", (seq, limit))
    return [event_from_row(r) for r in rows]


def last_seq(conn: sqlite3.Connection) -> int:
    return conn.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()[0]
