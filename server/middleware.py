"""The hot path of the cell, delta and upgrade tile routes, as plain ASGI in front of FastAPI's router.

``GET``/``HEAD /tiles/{map_id}/cells/{id}.glb``, ``.../cells/{from}/to/{to}.glb`` and
``.../cells/{from}/upgrade/{to}.glb`` are most of a flight's requests. :class:`TileFastPath`
answers the ones that succeed (200, or 304 when ``If-None-Match`` matches) without routing,
dependency injection or validation; it hands every other request on unchanged, so errors (401, 403,
404, 409, the unknown cell or pair) and everything else come from the routes of
server/routers/tiles.py, which stay the documented interface (OpenAPI) and answer exactly the same
headers and bytes on the same requests (of a header sent twice, both read the first).

What it keeps between requests, and when it drops it:

- **Admission** of an ``(Authorization, map)`` pair (or of a signed URL's token for the map, checked on
  every request: server/tileurls.py): the key is valid with role admin or operator,
  the map exists and is ready, no navigation job of it is queued or running, and its content index
  is loaded (the map store, :meth:`server.mapstore.MapStore.admitted_content`, says so by the rules
  the routes raise their 409s by). Kept until the database changes: every request
  compares the WAL-index header that all sqlite connections share (:class:`server.db.ChangeWatch`,
  a 48-byte memory compare; ``PRAGMA data_version`` on a database not in WAL mode; on PostgreSQL a
  count of the change notifications every commit sends, :class:`server.db.PgChangeWatch`), which moves
  whenever any other connection, in this process or another, commits. A deleted map, a revoked key
  or a new navigation job therefore takes effect on the next request (on PostgreSQL, once the commit's
  notification has arrived: milliseconds).
- **Headers** of each representation (ETag from the content hash, Content-Length, Content-Encoding)
  and the negotiated coding of each ``Accept-Encoding`` value, in bounded LRU caches.
- **Bytes** in the map store's ``bytes`` (bounded LRU, shared with the routes). A 304 needs
  none: the ETag comes from the index. A miss (a file read, a zstd encoding) runs in a thread.
"""

from __future__ import annotations

import re
import time
from functools import lru_cache

from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Receive, Scope, Send

from schemas.errors import NavtilesError
from server import auth
from server.conditional import CACHE_CONTROL, etag_matches, negotiate
from server.db import ChangeWatch, PgChangeWatch
from server.dependencies import AppState
from server.mapstore import MapContent
from server.navcontent import MEDIA_TYPE, etag_of
from server.tileurls import check, token_args
from tiles.cells import CellContentIndex, ContentEntry

#: the three routes' paths; ids of other shapes (a sign, not digits) go to the routes and their errors
_PATH = re.compile(r"/tiles/([^/]+)/cells/([0-9]{1,9})(?:/(to|upgrade)/([0-9]{1,9}))?\.glb")
_ADMITTED_MAX = 4096
#: stands for the Authorization header of a request whose token checked out (no header can hold a NUL)
_SIGNED = b"\x00signed"
_SIGNED_STR = _SIGNED.decode("latin-1")

_CACHE_CONTROL = CACHE_CONTROL.encode()
_MEDIA = MEDIA_TYPE.encode()
_VARY = b"Accept-Encoding"


@lru_cache(maxsize=1024)
def _asks_since(query: bytes) -> bool:
    """Whether a query string has a ``since`` parameter (the cell route's, docs/updates.md)."""
    return bool(query) and any(p.split(b"=", 1)[0] == b"since" for p in query.split(b"&"))


@lru_cache(maxsize=256)
def _coding(accept_encoding: bytes | None) -> str:
    return negotiate(None if accept_encoding is None else accept_encoding.decode("latin-1"))


Headers = tuple[tuple[bytes, bytes], ...]


@lru_cache(maxsize=4096)
def _token_of(query: bytes) -> tuple[str, str] | None:
    """The (md5, expires) of a query string that is a token (server/tileurls.py), else None."""
    return token_args(query.decode("latin-1"))


@lru_cache(maxsize=4096)
def _hash_ok(secret: str, map_id: str, md5: str, expires: str) -> bool:
    """Whether a token's hash is right for the map (its expiry is checked on every request)."""
    try:
        check(secret, map_id, md5, expires, now=0)
    except NavtilesError:
        return False
    return True


@lru_cache(maxsize=65536)
def _not_modified(file: str, encoding: str) -> tuple[str, Headers]:
    """(ETag, headers of a 304) of one representation, in the order the routes send them."""
    tag = etag_of(file, encoding)
    return tag, ((b"etag", tag.encode()), (b"cache-control", _CACHE_CONTROL), (b"vary", _VARY))


@lru_cache(maxsize=65536)
def _ok(file: str, encoding: str, length: int) -> Headers:
    """Headers of a 200 (or of its HEAD) of one representation, in the order the routes send them."""
    coded = () if encoding == "identity" else ((b"content-encoding", encoding.encode()),)
    return (*_not_modified(file, encoding)[1], *coded, (b"content-length", str(length).encode()),
            (b"content-type", _MEDIA))


@lru_cache(maxsize=65536)
def wire_headers(headers: Headers) -> bytes:
    """The HTTP/1.1 header lines of ``headers`` and the blank line that ends them."""
    return b"".join(b"%s: %s\r\n" % h for h in headers) + b"\r\n"


def tile_headers(headers) -> tuple[bytes | None, bytes | None, bytes | None, bytes | None]:
    """(Authorization, Accept-Encoding, If-None-Match, Origin) of lower-cased request headers, the
    first of each when one is sent twice (as the routes read them)."""
    authorization = accept = inm = origin = None
    for name, value in headers:
        if name == b"authorization":
            authorization = value if authorization is None else authorization
        elif name == b"accept-encoding":
            accept = value if accept is None else accept
        elif name == b"if-none-match":
            inm = value if inm is None else inm
        elif name == b"origin":
            origin = value if origin is None else origin
    return authorization, accept, inm, origin


class TileFastPath:
    """ASGI middleware answering successful cell, delta and upgrade GETs/HEADs (see the module doc)."""

    def __init__(self, app: ASGIApp, state: AppState):
        self.app = app
        self.state = state
        self.store = state.store
        self._bootstrap = state.bootstrap()
        self._secret = state.tile_urls.secret
        self._version: bytes | int | tuple[int, int] | None = None
        self._watch: ChangeWatch | PgChangeWatch | None = None
        self._admitted: dict[tuple[bytes, str], MapContent] = {}
        state.tile_fast_path = self  # server/protocol.py answers through it before ASGI

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in ("GET", "HEAD"):
            return await self.app(scope, receive, send)
        if _asks_since(scope["query_string"]):  # ?since=: what a held version lacks, the route's
            return await self.app(scope, receive, send)
        authorization, accept, inm, _origin = tile_headers(scope["headers"])
        found = self.entry(scope["path"], authorization, scope["query_string"])
        if found is None:
            return await self.app(scope, receive, send)
        index, entry = found
        status, headers, data = self.response(index, entry, accept, inm)
        if data is None:
            data = await run_in_threadpool(self.store.content_bytes, index, entry, _coding(accept))
            headers = _ok(entry.file, _coding(accept), len(data))
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": b"" if scope["method"] == "HEAD" else data})

    def entry(self, path: str, authorization: bytes | None,
              query: bytes = b"") -> tuple[CellContentIndex, ContentEntry] | None:
        """The index and entry a tile path names, when this key (or the query's token, when the server signs
        tile URLs: server/tileurls.py) may read it now; None: the routes answer."""
        m = _PATH.fullmatch(path)
        if m is None:
            return None
        if query and self._secret is not None:
            token = _token_of(query)
            if token is not None:  # judged by the token alone; a bad or expired one: the routes' 403 or 410
                if not _hash_ok(self._secret, m[1], *token) or int(token[1]) < time.time():
                    return None
                authorization = _SIGNED
        content = self.admitted(authorization, m[1])
        if content is None:
            return None
        # content built before the upgrades has none: the route's 409
        entry = content.entry(m[3], int(m[2]), None if m[4] is None else int(m[4]))
        return None if entry is None else (content.index, entry)

    def is_token(self, query: bytes) -> bool:
        """True when a query string asks to be judged by a signed URL's token (and this server signs them)."""
        return self._secret is not None and _token_of(query) is not None

    def response(self, index: CellContentIndex, entry: ContentEntry, accept: bytes | None,
                 inm: bytes | None) -> tuple[int, Headers, bytes | None]:
        """(status, headers, body) of a GET of ``entry``; the body is None when its bytes are not cached
        (a file read or an encoding to do, off the event loop), and the headers then still to be made."""
        encoding = _coding(accept)
        if inm is not None:
            tag, headers = _not_modified(entry.file, encoding)
            if etag_matches(inm.decode("latin-1"), tag):
                return 304, headers, b""
        data = self.store.cached_bytes(index, entry, encoding)
        if data is None:
            return 200, (), None
        return 200, _ok(entry.file, encoding, len(data)), data

    def admitted(self, authorization: bytes | None, map_id: str) -> MapContent | None:
        """The map's content when this key may read its tiles now, else None (the routes answer)."""
        if authorization is None:
            return None
        watch = self._watch
        if watch is None:
            watch = self._watch = self.state.db.watch(self.store.reader())
        version = watch.token()
        if version != self._version:
            self._admitted.clear()
            self._version = version
        key = (authorization, map_id)
        hit = self._admitted.get(key)
        if hit is not None:
            return hit
        content = self._admit(authorization.decode("latin-1"), map_id)
        if content is not None:
            if len(self._admitted) >= _ADMITTED_MAX:
                self._admitted.clear()
            self._admitted[key] = content
        return content

    def _admit(self, authorization: str, map_id: str) -> MapContent | None:
        conn = self.store.reader()
        if authorization != _SIGNED_STR:  # a checked token admits without a key
            try:
                auth.require_role(auth.identify(conn, authorization, self._bootstrap), ("admin", "operator"))
            except NavtilesError:
                return None
        return self.store.admitted_content(conn, map_id)
