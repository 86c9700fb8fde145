"""CoT events live: the body of ``GET /api/events/cot/stream`` and the push to a TAK receiver
(``NAVTILES_TAK_URL``), both following the event hub the way ``/api/events/stream`` does.

The push runs in a thread of its own with its own event loop. Writers only hand committed events to
the hub (a list append and a wake-up), so a slow or absent receiver never holds up ingest: CoT
events wait in a bounded queue (the oldest dropped past ``NAVTILES_TAK_QUEUE``), and those already
stale when their turn comes are dropped. UDP sends one datagram per event (with its XML
declaration); TCP writes the events back to back, without declarations or newlines between them, as
TAK servers read a stream, reconnecting with exponential backoff when the receiver goes away.
Delivery is at most once: what a TCP receiver had not read when it died is lost.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from urllib.parse import urlsplit

from starlette.concurrency import run_in_threadpool

from schemas.events import EventPublic
from server.db import Database
from server.events.cot import XML_DECLARATION, CotConfig, CotFrame, cot_each
from server.events.hub import EventHub
from server.events.query import EventFilter
from server.events.rows import to_us
from server.events.sse import STREAM_PAGE, server_exiting

log = logging.getLogger("navtiles.tak")


async def follow(hub: EventHub, after_seq: int | None, *, should_stop: Callable[[], bool],
                 limit_s: float | None = None) -> AsyncIterator[tuple[int, list[EventPublic]]]:
    """(cursor, events stored after the previous cursor) in seq order, as the hub and the database
    give them: first (the start cursor, []), then a batch for each wake-up, empty when idle (at least
    every ``hub.poll_s``). The same catch-up rules as ``/api/events/stream``: events published by
    this process come from the hub, gaps, overflows and other processes' writes from the database.
    Ends when the hub closes, ``should_stop()`` turns true or after ``limit_s``."""
    started = time.monotonic()
    with hub.subscribe() as sub:
        newest = await run_in_threadpool(hub.last_seq)
        resume = after_seq is not None and after_seq <= newest
        cursor = after_seq if after_seq is not None and resume else newest
        yield cursor, []
        catch_up = resume
        while True:
            if catch_up:
                while not hub.closed:
                    page = await run_in_threadpool(hub.read_after, cursor, STREAM_PAGE)
                    if page:
                        cursor = page[-1].seq
                        yield cursor, page
                    if len(page) < STREAM_PAGE:
                        break
                catch_up = False
            if hub.closed or should_stop():
                return
            timeout = min(hub.poll_s, hub.keepalive_s)
            if limit_s is not None:
                left = limit_s - (time.monotonic() - started)
                if left <= 0:
                    return
                timeout = min(timeout, left)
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
            if fresh and any(e.seq != cursor + 1 + k for k, e in enumerate(fresh)):
                catch_up = True  # a gap: another process (or a publish still on its way) holds the missing seqs
                continue
            if fresh:
                cursor = fresh[-1].seq
            yield cursor, fresh


LIVE_CHUNK = 32
"""Events converted between two yields of the GIL on the live paths: a writer's request thread then
waits at most a chunk's worth (about a millisecond), not the interpreter's 5 ms switch interval,
each time it wants the GIL back (after every sqlite call, the commit's fsync included)."""


def _each(db: Database, events: Sequence[EventPublic], cfg: CotConfig) -> list[CotFrame | None]:
    out: list[CotFrame | None] = []
    with db.connect() as conn:
        for k in range(0, len(events), LIVE_CHUNK):
            if k:
                time.sleep(0)  # let a waiting thread take the GIL
            out += cot_each(conn, events[k:k + LIVE_CHUNK], cfg)
    return out


def _frames(db: Database, events: Sequence[EventPublic], cfg: CotConfig) -> tuple[list[CotFrame], int]:
    each = _each(db, events, cfg)
    frames = [f for f in each if f is not None]
    return frames, len(each) - len(frames)


async def cot_stream(hub: EventHub, db: Database, cfg: CotConfig, filt: EventFilter, after_seq: int | None, *,
                     should_stop: Callable[[], bool] = server_exiting, timeout_s: float | None = None,
                     max_events: int | None = None) -> AsyncIterator[bytes]:
    """The body of ``GET /api/events/cot/stream``: each new event that passes ``filt`` and has a WGS 84
    position as one ``event: cot`` message whose ``data`` is the CoT ``<event>`` (one line) and whose
    ``id`` is the event's seq; events without one are counted in a comment. Keep-alive comments while
    idle; ends as ``/api/events/stream`` does (hub closed, server exiting, ``timeout_s``, ``max_events``)."""
    limit_s = min((v for v in (hub.max_stream_s, timeout_s) if v is not None), default=None)
    left = max_events
    last_sent = time.monotonic()
    first = True
    async for cursor, events in follow(hub, after_seq, should_stop=should_stop, limit_s=limit_s):
        if first:
            first = False
            yield f"retry: 2000\n: stream open after seq {cursor}\n\n".encode()
            last_sent = time.monotonic()
            continue
        chosen = [e for e in events if filt.matches(e)]
        out: list[bytes] = []
        if chosen:
            left_out = 0
            for f in await run_in_threadpool(_each, db, chosen, cfg):
                if left is not None and left <= 0:
                    break
                if f is None:
                    left_out += 1
                    continue
                out.append(f"id: {f.seq}\nevent: cot\ndata: {f.xml}\n\n".encode())
                if left is not None:
                    left -= 1
            if left_out:
                out.append(f": left out {left_out} events without a WGS 84 position\n\n".encode())
        if out:
            yield b"".join(out)
            last_sent = time.monotonic()
        if left is not None and left <= 0:
            return
        if time.monotonic() - last_sent >= hub.keepalive_s:
            yield b": keep-alive\n\n"
            last_sent = time.monotonic()


# ------------------------------------------------------------------ push to a TAK receiver


@dataclass(frozen=True)
class TakTarget:
    scheme: str
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> TakTarget:
        """``udp://host:port`` or ``tcp://host:port`` (checked by server.settings)."""
        split = urlsplit(url)
        if split.scheme not in ("udp", "tcp") or not split.hostname or not split.port:
            raise ValueError(f"not a TAK URL (udp://host:port or tcp://host:port): {url!r}")
        return cls(split.scheme, split.hostname, split.port)


@dataclass
class TakStats:
    """What the pusher did since it started (read from any thread)."""

    events: int = 0  # CoT events made (queued)
    left_out: int = 0  # events without a WGS 84 position
    sent: int = 0  # handed to the socket
    dropped_stale: int = 0  # stale before their turn came
    dropped_full: int = 0  # pushed out of a full queue
    send_errors: int = 0
    connects: int = 0  # TCP connections made
    connect_failures: int = 0  # TCP connection attempts that failed (each followed by a backoff wait)
    connected: bool = False


def _now_us() -> int:
    return to_us(datetime.now(UTC))


class TakPusher:
    """Pushes the CoT form of every new event of ``hub`` to ``target`` (see the module doc)."""

    def __init__(self, hub: EventHub, db: Database, target: TakTarget, cfg: CotConfig, *, queue_max: int = 10_000,
                 backoff_s: float = 0.5, backoff_max_s: float = 30.0, write_timeout_s: float = 10.0,
                 connect_timeout_s: float = 5.0):
        self.hub, self.db, self.target, self.cfg = hub, db, target, cfg
        self.queue_max = queue_max
        self.backoff_s, self.backoff_max_s = backoff_s, max(backoff_s, backoff_max_s)
        self.write_timeout_s, self.connect_timeout_s = write_timeout_s, connect_timeout_s
        self.stats = TakStats()
        self._queue: deque[tuple[int, bytes]] = deque()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._stopping = False
        self._wake: asyncio.Event | None = None

    def start(self, timeout_s: float = 10.0) -> TakPusher:
        """Start the pusher's thread; returns once it follows the hub (events committed after this are pushed)."""
        self._thread = threading.Thread(target=self._run_thread, name="navtiles-tak", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            log.warning("the TAK pusher did not subscribe to the event hub within %.0f s", timeout_s)
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stopping = True
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:  # the loop has ended already
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _run_thread(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception:  # never take the server down; the log says why pushing stopped
            log.exception("the TAK pusher stopped")
        finally:
            self._ready.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._wake = asyncio.Event()
        if self._stopping:
            return
        send = self._send_udp if self.target.scheme == "udp" else self._send_tcp
        tasks = [asyncio.create_task(self._read()), asyncio.create_task(send())]
        stopper = asyncio.create_task(self._stop.wait())
        await asyncio.wait([stopper, *tasks], return_when=asyncio.FIRST_COMPLETED)
        for t in [stopper, *tasks]:
            t.cancel()
        for t in tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
            except Exception:
                log.exception("a TAK pusher task failed")

    async def _read(self) -> None:
        udp = self.target.scheme == "udp"
        first = True
        async for _cursor, events in follow(self.hub, None, should_stop=lambda: self._stopping):
            if first:
                first = False
                self._ready.set()
                continue
            if not events:
                continue
            frames, left_out = await run_in_threadpool(_frames, self.db, events, self.cfg)
            self.stats.left_out += left_out
            for f in frames:
                data = (f"{XML_DECLARATION}\n{f.xml}" if udp else f.xml).encode("utf-8")
                if len(self._queue) >= self.queue_max:
                    self._queue.popleft()
                    self.stats.dropped_full += 1
                self._queue.append((f.stale_us, data))
                self.stats.events += 1
            if frames and self._wake is not None:
                self._wake.set()

    def _next(self, now_us: int) -> bytes | None:
        """The next queued event that is not stale yet (dropping the stale ones before it)."""
        while self._queue:
            stale, data = self._queue[0]
            if stale > now_us:
                return data
            self._queue.popleft()
            self.stats.dropped_stale += 1
        return None

    async def _send_udp(self) -> None:
        assert self._wake is not None
        delay = self.backoff_s
        while True:  # a name that does not resolve yet (the receiver's host not up): try again later
            try:
                infos = await asyncio.get_running_loop().getaddrinfo(self.target.host, self.target.port,
                                                                     type=socket.SOCK_DGRAM)
                break
            except OSError:
                self.stats.send_errors += 1
                await asyncio.sleep(delay)
                delay = min(delay * 2, self.backoff_max_s)
        family, _, _, _, addr = infos[0]
        with socket.socket(family, socket.SOCK_DGRAM) as sock:
            sock.setblocking(False)
            while True:
                await self._wake.wait()
                self._wake.clear()
                while (data := self._next(_now_us())) is not None:
                    self._queue.popleft()
                    try:
                        sock.sendto(data, addr)
                        self.stats.sent += 1
                    except OSError:  # a full send buffer, an ICMP error of an earlier datagram: this one is lost
                        self.stats.send_errors += 1

    async def _send_tcp(self) -> None:
        assert self._wake is not None
        delay = self.backoff_s
        while True:
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.target.host, self.target.port), self.connect_timeout_s)
            except (OSError, TimeoutError):
                self.stats.connect_failures += 1
                await asyncio.sleep(delay)
                delay = min(delay * 2, self.backoff_max_s)
                continue
            delay = self.backoff_s
            self.stats.connects += 1
            self.stats.connected = True
            log.info("TAK receiver %s:%d connected", self.target.host, self.target.port)
            try:
                await self._write_while_open(reader, writer)
            except (OSError, TimeoutError, ConnectionError) as exc:
                log.info("TAK receiver %s:%d lost: %s", self.target.host, self.target.port, exc or type(exc).__name__)
            finally:
                self.stats.connected = False
                writer.close()
                try:
                    await asyncio.wait_for(writer.wait_closed(), 1.0)
                except (OSError, TimeoutError, ConnectionError):
                    pass

    async def _write_while_open(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        assert self._wake is not None

        async def until_eof() -> None:  # a TAK server may send (pings, its own events): read and drop
            while await reader.read(65536):
                pass

        eof = asyncio.create_task(until_eof())
        try:
            while True:
                batch: list[bytes] = []
                size = 0
                while size < 256 * 1024 and (data := self._next(_now_us())) is not None:
                    self._queue.popleft()
                    batch.append(data)
                    size += len(data)
                if batch:
                    writer.write(b"".join(batch))
                    await asyncio.wait_for(writer.drain(), self.write_timeout_s)
                    self.stats.sent += len(batch)
                    if eof.done():
                        raise ConnectionError("the receiver closed the connection")
                    continue
                woken = asyncio.create_task(self._wake.wait())
                await asyncio.wait([woken, eof], return_when=asyncio.FIRST_COMPLETED)
                woken.cancel()
                if eof.done():
                    raise ConnectionError("the receiver closed the connection")
                self._wake.clear()
        finally:
            eof.cancel()
            if eof.done() and not eof.cancelled():
                eof.exception()  # retrieved: a reset connection is why this one ended
