"""uvicorn's httptools HTTP/1.1 protocol, answering the tile fast path's GETs as soon as their headers parse.

:class:`server.middleware.TileFastPath` already skips routing for successful cell, delta and upgrade
requests, but each still costs uvicorn's per-request machinery: a scope, an ``asyncio.Event``, a
task, the ASGI messages through every middleware. :class:`TileHttpProtocol` asks the same fast path
(:meth:`~server.middleware.TileFastPath.entry`, :meth:`~server.middleware.TileFastPath.response`)
when a request's headers are complete, and when it has the whole answer at hand (admitted key and
map, or a signed URL's good token for the map; bytes cached or a 304) writes it to the socket at once,
with the same status line, uvicorn's ``date`` and ``server`` headers and the route's headers in the same
order. Everything else goes to uvicorn unchanged and so to the app: a request it does not answer here
(any other path or method, a query other than a token, an escape in the path, an ``Origin`` (CORS) header, HTTP/1.0, ``Connection: close``, a
request pipelined behind one still running, bytes not cached yet, access logging on) is a plain
uvicorn request, and its answer comes from the middleware or the routes.

``navtiles serve`` runs uvicorn with it (``http=`` :data:`PROTOCOL`).
"""

from __future__ import annotations

import time

from uvicorn.protocols.http.httptools_impl import STATUS_LINE, HttpToolsProtocol

from server.dependencies import AppState
from server.middleware import tile_headers, wire_headers

#: what ``uvicorn.run(..., http=PROTOCOL)`` takes
PROTOCOL = "server.protocol:TileHttpProtocol"
#: the uvicorn releases this subclass is tested with, as (lowest, first one not tested): it reads the
#: protocol's internals (its ``cycle``, ``pipeline``, ``flow``, ``deadline`` from uvicorn 0.56's connection
#: max age, ``server_state.default_headers``, ``STATUS_LINE``), which any release may change.
#: pyproject.toml pins uvicorn to this range; tests/test_project.py fails on another.
UVICORN_RANGE = ("0.56", "0.59")


class _Set:
    def set(self) -> None:
        pass


class _Answered:
    """Stands for uvicorn's request cycle of a request answered here: complete, nothing to wait for."""

    response_started = True
    response_complete = True
    keep_alive = True
    disconnected = False
    message_event = _Set()


_ANSWERED = _Answered()


def _app_state(app: object) -> AppState | None:
    """The navtiles state of the app uvicorn runs, through the ASGI wrappers uvicorn puts around it."""
    for _ in range(16):
        state = getattr(getattr(app, "state", None), "navtiles", None)
        if isinstance(state, AppState):
            return state
        app = getattr(app, "app", None)
        if app is None:
            return None
    return None


class TileHttpProtocol(HttpToolsProtocol):
    """uvicorn's ``httptools`` protocol with the tile fast path answered in the parser callback."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._defaults: list | None = None
        self._defaults_block = b""
        self._state = None if self.access_log or self.limit_concurrency is not None else _app_state(self.app)

    def on_headers_complete(self) -> None:
        if self._state is not None and self._answer(self._state):
            return
        # an answer written above, earlier in the same bytes, armed the keep-alive timer (uvicorn
        # cancels it only when bytes arrive): a request starting now must not be cut off by it
        self._unset_keepalive_if_required()
        super().on_headers_complete()

    def _answer(self, state: AppState) -> bool:
        fast = state.tile_fast_path
        cycle = self.cycle
        if fast is None or (cycle is not None and not cycle.response_complete) or self.pipeline:
            return False
        parser = self.parser
        method = parser.get_method()
        if (method != b"GET" and method != b"HEAD") or parser.get_http_version() != "1.1" \
                or not parser.should_keep_alive() or time.monotonic() >= self.deadline \
                or self.flow.write_paused or parser.should_upgrade():
            return False
        url = self.url
        if b"%" in url:
            return False
        path, _, query = url.partition(b"?")  # a signed URL's token (server/tileurls.py) is the fast path's too
        if query and not fast.is_token(query):
            return False
        authorization, accept, inm, origin = tile_headers(self.headers)
        if origin is not None:  # CORS is the app's
            return False
        found = fast.entry(path.decode("latin-1"), authorization, query)
        if found is None:
            return False
        status, headers, data = fast.response(found[0], found[1], accept, inm)
        if data is None:  # bytes to read or encode: off the event loop, by the middleware
            return False
        head = (STATUS_LINE[status], wire_headers(headers))
        defaults = self.server_state.default_headers
        if defaults is not self._defaults:  # uvicorn replaces the list when its date changes (each second)
            self._defaults = defaults
            self._defaults_block = b"".join(b"%s: %s\r\n" % h for h in defaults)
        if method == b"GET" and data:
            self.transport.writelines((self._defaults_block.join(head), data))
        else:
            self.transport.write(self._defaults_block.join(head))
        self.cycle = _ANSWERED  # type: ignore[assignment]  # stands for the cycle: the attributes uvicorn reads
        self.on_response_complete()
        return True
