"""The body of ``GET /api/events/stream``: server-sent events from a hub, caught up from the database
after ``Last-Event-ID``, polled for other processes' writes, ended before the server exits."""

from __future__ import annotations

import asyncio
import signal
import time
from collections.abc import AsyncIterator, Callable, Iterable

from starlette.concurrency import run_in_threadpool

from schemas.events import EventPublic
from server.events.hub import EventHub
from server.events.query import EventFilter
from server.geoframe import georefs, with_positions
from workers.geo import Georef

STREAM_PAGE = 500


def server_exiting() -> bool:
    """True once uvicorn, serving in this process, was told to exit (SIGINT or SIGTERM).

    uvicorn waits for open responses before it shuts down, so endless streams watch this and end
    themselves. uvicorn's handler is its server's bound ``handle_exit``; reading it changes nothing.
    """
    for sig in (signal.SIGTERM, signal.SIGINT):
        server = getattr(signal.getsignal(sig), "__self__", None)
        if getattr(server, "should_exit", False):
            return True
    return False


def sse_frame(e: EventPublic) -> bytes:
    return f"id: {e.seq}\nevent: event\ndata: {e.model_dump_json()}\n\n".encode()


async def event_stream(hub: EventHub, filt: EventFilter, after_seq: int | None, *,
                       should_stop: Callable[[], bool] = server_exiting, timeout_s: float | None = None,
                       max_events: int | None = None) -> AsyncIterator[bytes]:
    """The body of ``GET /api/events/stream``: every event stored after ``after_seq`` (None, or a seq
    this database never had: from now on) that passes ``filt``, as ``event: event`` messages whose ``id`` is the event's seq, with
    keep-alive comments while idle. Ends when the hub closes, ``should_stop()`` turns true, after
    the hub's ``max_stream_s`` or ``timeout_s`` (the shorter), or once ``max_events`` events are sent; a
    client then reconnects with ``Last-Event-ID`` and loses nothing.
    """
    started = time.monotonic()
    limit_s = min((v for v in (hub.max_stream_s, timeout_s) if v is not None), default=None)
    left = [max_events]
    maps: dict[str, Georef | None] = {}  # the georeferences of the events' maps, read once per stream

    def positioned(events: list[EventPublic]) -> list[EventPublic]:
        new = {e.map_id for e in events if e.map_id is not None and e.map_id not in maps}
        if new:
            with hub.db.connect() as conn:
                found = georefs(conn, new)
            maps.update({m: found.get(m) for m in new})
        return with_positions(events, {m: g for m, g in maps.items() if g is not None})

    def frames(events: Iterable[EventPublic]) -> bytes:
        """The SSE frames of the events passing the filter, at most the events still allowed."""
        chosen = [e for e in events if filt.matches(e)]
        if left[0] is not None:
            chosen = chosen[:left[0]]
            left[0] -= len(chosen)
        return b"".join(sse_frame(e) for e in positioned(chosen))

    def done() -> bool:
        return left[0] is not None and left[0] <= 0
    with hub.subscribe() as sub:
        # subscribed first: an event committed meanwhile is both in the database and published
        newest = await run_in_threadpool(hub.last_seq)
        # seqs only grow, so an id past the newest one comes from another database: start from now
        resume = after_seq is not None and after_seq <= newest
        cursor = after_seq if after_seq is not None and resume else newest
        yield f"retry: 2000\n: stream open after seq {cursor}\n\n".encode()
        last_sent = time.monotonic()
        catch_up = resume
        while True:
            if catch_up:
                while not hub.closed:
                    page = await run_in_threadpool(hub.read_after, cursor, STREAM_PAGE)
                    out = frames(page)
                    if page:
                        cursor = page[-1].seq
                    if out:
                        yield out
                        last_sent = time.monotonic()
                    if done():
                        return
                    if len(page) < STREAM_PAGE:
                        break
                catch_up = False
            if hub.closed or should_stop() or done():
                return
            if limit_s is not None and time.monotonic() - started >= limit_s:
                return
            now = time.monotonic()
            if now - last_sent >= hub.keepalive_s:
                yield b": keep-alive\n\n"
                last_sent = now
            timeout = max(0.0, min(hub.poll_s, hub.keepalive_s - (time.monotonic() - last_sent)))
            if limit_s is not None:
                timeout = min(timeout, max(0.0, limit_s - (time.monotonic() - started)))
            try:
                await asyncio.wait_for(sub.wake.wait(), timeout)
            except TimeoutError:
                catch_up = True  # the poll: events of other processes are only in the database
            sub.wake.clear()
            items, overflow = hub.take(sub)
            if overflow:
                catch_up = True
                continue
            fresh = sorted((e for e in items if e.seq > cursor), key=lambda e: e.seq)
            if not fresh:
                continue
            if any(e.seq != cursor + 1 + k for k, e in enumerate(fresh)):
                catch_up = True  # a gap: another process (or a publish still on its way) holds the missing seqs
                continue
            out = frames(fresh)
            cursor = fresh[-1].seq
            if out:
                yield out
                last_sent = time.monotonic()
