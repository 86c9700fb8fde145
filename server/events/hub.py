"""The live stream's broadcaster: committed events fanned out, from any thread, to the open streams
of each database in this process."""

from __future__ import annotations

import asyncio
import threading
import weakref
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from schemas.events import EventPublic
from server.db import Database
from server.events.query import events_after, last_seq
from server.events.writers import db_key


@dataclass(eq=False)
class _Subscriber:
    loop: asyncio.AbstractEventLoop
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    pending: list[EventPublic] = field(default_factory=list)
    overflow: bool = False


class EventHub:
    """Fans committed events out to the open streams of one database, from any thread.

    A subscriber whose backlog passes ``max_pending`` events drops it and catches up from the
    database instead, so a slow client never holds unbounded memory.
    """

    def __init__(self, db: Database, *, poll_s: float = 1.0, keepalive_s: float = 15.0,
                 max_pending: int = 10_000, max_stream_s: float | None = None):
        self.db = db
        self.poll_s = poll_s
        self.keepalive_s = keepalive_s
        self.max_pending = max_pending
        self.max_stream_s = max_stream_s
        self.closed = False
        self._lock = threading.Lock()
        self._subscribers: set[_Subscriber] = set()

    @property
    def subscribers(self) -> int:
        with self._lock:
            return len(self._subscribers)

    def publish(self, events: Sequence[EventPublic]) -> None:
        if not events:
            return
        with self._lock:
            targets = list(self._subscribers)
            for s in targets:
                if s.overflow:
                    continue
                if len(s.pending) + len(events) > self.max_pending:
                    s.overflow = True
                    s.pending = []
                else:
                    s.pending.extend(events)
        for s in targets:
            _wake(s)

    def close(self) -> None:
        """End every open stream (at its next wake-up) and refuse new ones."""
        self.closed = True
        with self._lock:
            targets = list(self._subscribers)
        for s in targets:
            _wake(s)

    @contextmanager
    def subscribe(self) -> Iterator[_Subscriber]:
        sub = _Subscriber(asyncio.get_running_loop())
        with self._lock:
            self._subscribers.add(sub)
        try:
            yield sub
        finally:
            with self._lock:
                self._subscribers.discard(sub)

    def take(self, sub: _Subscriber) -> tuple[list[EventPublic], bool]:
        with self._lock:
            items, overflow = sub.pending, sub.overflow
            sub.pending, sub.overflow = [], False
        return items, overflow

    def read_after(self, seq: int, limit: int) -> list[EventPublic]:
        with self.db.connect() as conn:
            return events_after(conn, seq, limit)

    def last_seq(self) -> int:
        with self.db.connect() as conn:
            return last_seq(conn)


def _wake(sub: _Subscriber) -> None:
    try:
        sub.loop.call_soon_threadsafe(sub.wake.set)
    except RuntimeError:  # the subscriber's loop has closed; it is gone
        pass


_HUBS: dict[str, weakref.WeakSet[EventHub]] = {}
_HUBS_GUARD = threading.Lock()


def register_hub(hub: EventHub) -> EventHub:
    with _HUBS_GUARD:
        _HUBS.setdefault(db_key(hub.db.path), weakref.WeakSet()).add(hub)
    return hub


def _hubs(db_path: Path) -> list[EventHub]:
    with _HUBS_GUARD:
        return list(_HUBS.get(db_key(db_path), ()))


def has_subscribers(db_path: Path) -> bool:
    """Whether a stream of this database is open in this process. A writer that sees none may skip
    building events to publish: a stream opening later starts after the writer's commit."""
    return any(hub.subscribers for hub in _hubs(db_path))


def publish_committed(db_path: Path, events: Sequence[EventPublic]) -> None:
    """Hand committed events to every stream of this database in this process (after COMMIT only)."""
    if not events:
        return
    for hub in _hubs(db_path):
        hub.publish(events)
