"""A map's cell, delta and upgrade GLBs as HTTP representations: strong ETags, 304s, the negotiated coding.

The map store (server/mapstore.py) says whether a map's content may be served and holds it and its
bytes; :func:`content_response` answers one entry of it by the rules of server/conditional.py, and
the fast path (server/middleware.py) answers the same bytes and headers from the same caches.
"""

from __future__ import annotations

from fastapi import Request, Response
from starlette.concurrency import run_in_threadpool

from server.conditional import CACHE_CONTROL, select
from server.mapstore import MapContent, MapStore
from tiles.cells import ContentEntry

MEDIA_TYPE = "model/gltf-binary"
_SUFFIX = {"identity": "", "gzip": ".gz", "zstd": ".zst", "br": ".br"}


def etag_of(file: str, encoding: str) -> str:
    """Strong ETag of one representation: the content hash (the file's name), plus the coding for coded ones."""
    return f'"{file}{_SUFFIX[encoding]}"'


async def content_response(store: MapStore, content: MapContent, entry: ContentEntry, request: Request) -> Response:
    """200 with the negotiated bytes (headers only for HEAD), or 304 when ``If-None-Match`` matches."""
    chosen = select(request.headers.get("accept-encoding"), request.headers.get("if-none-match"),
                    lambda coding: etag_of(entry.file, coding))
    headers = chosen.headers()
    if chosen.not_modified:
        return Response(status_code=304, headers=headers)
    data = store.cached_bytes(content.index, entry, chosen.coding)
    if data is None:  # a file read or an encoding: off the event loop
        data = await run_in_threadpool(store.content_bytes, content.index, entry, chosen.coding)
    if chosen.coding != "identity":
        headers["Content-Encoding"] = chosen.coding
    if request.method == "HEAD":
        headers["Content-Length"] = str(len(data))
        return Response(b"", media_type=MEDIA_TYPE, headers=headers)
    return Response(data, media_type=MEDIA_TYPE, headers=headers)


__all__ = ["CACHE_CONTROL", "MEDIA_TYPE", "content_response", "etag_of"]
