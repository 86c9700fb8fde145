"""The map's tiles as plain cacheable files: ETag/If-None-Match → 304, a negotiated content coding.

Besides the tileset (gzip or identity), every navigation cell's GLB and the delta GLB between two
neighbouring cells (docs/streaming.md): files with strong ETags, revalidated by every client (their URLs
name a cell, not its bytes). One set of rules for both: server/conditional.py.

Every route here takes an admin or operator key, or instead a signed URL's query for the map
(``?md5=...&expires=...``, from ``POST /api/maps/{map_id}/tile-token``: server/tileurls.py).
"""

from __future__ import annotations

import gzip
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse

from schemas.errors import ErrorBody, NotFoundError
from server.conditional import select
from server.dependencies import StateDep, TileMapRow
from server.mapstore import MapContent
from server.navcontent import MEDIA_TYPE, content_response, etag_of

router = APIRouter(prefix="/tiles", tags=["tiles"])

_TYPES = {".json": "application/json", ".glb": "model/gltf-binary", ".subtree": "application/octet-stream"}
_COMPRESSIBLE = {".json", ".glb", ".subtree"}
#: the codings of the tileset's files: a gzip copy made once beside each (:func:`_gzipped`), or the file
_CODINGS = ("gzip", "identity")


def _etag(path: Path, encoding: str) -> str:
    st = path.stat()
    digest = hashlib.sha1(f"{st.st_ino}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:20]
    return f'"{digest}{"-gz" if encoding == "gzip" else ""}"'


def _gzipped(path: Path) -> Path:
    """A gzip copy of ``path`` beside it, made once (atomically) and reused while the file is unchanged."""
    gz = path.with_name(path.name + ".gz")
    if not gz.exists() or gz.stat().st_mtime_ns < path.stat().st_mtime_ns:
        # a temporary name of its own per writer: two threads (or processes) compressing the same file at
        # once each rename a whole copy into place, never one cut short by the other
        fd, tmp = tempfile.mkstemp(prefix=f".{gz.name}.", suffix=".tmp", dir=gz.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(gzip.compress(path.read_bytes(), compresslevel=6, mtime=0))
            os.replace(tmp, gz)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return gz


def _not_found(map_id: str, rel: str) -> NotFoundError:
    return NotFoundError(f"map {map_id!r} has no tile {rel!r}; its tileset.json lists the tiles",
                         code="tile_not_found")


_CELL_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {MEDIA_TYPE: {}}, "description": "the GLB (Content-Encoding as negotiated)"},
    304: {"description": "the client's copy (If-None-Match) is current"},
    401: {"model": ErrorBody}, 403: {"model": ErrorBody}, 404: {"model": ErrorBody}, 409: {"model": ErrorBody},
    410: {"model": ErrorBody, "description": "a signed URL's token (server/tileurls.py) is past its expiry"},
}


async def tile_content(row, request: Request) -> MapContent:
    """The map's cell content for a tile route (the map store's 409s while it cannot be served)."""
    return await request.app.state.navtiles.store.tile_content(row)


async def _respond(content: MapContent, entry, request: Request) -> Response:
    return await content_response(request.app.state.navtiles.store, content, entry, request)


@router.get("/{map_id}/cells/{cell_id}.glb", response_class=Response, responses=_CELL_RESPONSES)
@router.head("/{map_id}/cells/{cell_id}.glb", response_class=Response, responses=_CELL_RESPONSES)
async def get_cell_tile(cell_id: int, row: TileMapRow, request: Request,
                        since: Annotated[int | None, Query(ge=1, description=(
                            "a version of the map whose content of this cell the client holds: the answer is "
                            "only what that content lacks for the current version, its root extras.removed "
                            "the feature ids to drop (docs/updates.md)"))] = None) -> Response:
    """Everything potentially visible from anywhere in the cell, each feature at the cell's LOD: one glTF
    node per feature with ``extras: {"feature", "lod"}``. 404 ``cell_not_found``; 409 while the map's
    navigation job runs.

    With ``since=v``: what a client holding version v's content of the cell lacks for the current
    version, in one GLB: the items new to the cell's set and the items of features whose geometry
    changed since v; the glTF's root ``extras`` is ``{"removed": [feature ids], "since": v, "version":
    current}``, ``removed`` naming the held features to drop (removed, or replaced by the geometry
    sent). Its ETag names both versions and the content. 404 ``version_not_found``."""
    content = await tile_content(row, request)
    if since is not None:
        return await _since_response(content, cell_id, since, row, request)
    return await _respond(content, content.cell(cell_id), request)


async def _since_response(content: MapContent, cell_id: int, since: int, row, request: Request) -> Response:
    from starlette.concurrency import run_in_threadpool

    from server.mapstore import row_version
    from server.updates import require_since, since_sizes
    from tiles.cells import item_keys
    from tiles.compress import ENCODERS, gzip_bytes
    from workers.stream import since_glb

    store = request.app.state.navtiles.store
    content.cell(cell_id)
    require_since(store.reader(), row, since)
    sizes = await run_in_threadpool(since_sizes, store, row, content, since)
    need, removed = sizes.items(cell_id)
    current = row_version(row)
    h = hashlib.blake2b(digest_size=10)
    h.update(item_keys(*need).astype("<i8").tobytes())
    h.update(b"|" + ",".join(map(str, removed)).encode())
    h.update(f"|{content.version}".encode())
    tag = f"since-{since}-{current}-{h.hexdigest()}"
    chosen = select(request.headers.get("accept-encoding"), request.headers.get("if-none-match"),
                    lambda coding: etag_of(tag, coding))
    headers = chosen.headers()
    if chosen.not_modified:
        return Response(status_code=304, headers=headers)
    coding = chosen.coding
    key = (content.version, coding, tag.encode())

    def encode() -> bytes:
        hit = store.answers.get(key)
        if hit is not None:
            return hit
        data = since_glb(sizes.current.encoder, need, removed, since, current)
        if coding == "gzip":
            data = gzip_bytes(data)
        elif coding != "identity":
            data = ENCODERS[coding](data)
        return store.answers.put(key, data)

    data = await run_in_threadpool(encode)
    if coding != "identity":
        headers["Content-Encoding"] = coding
    if request.method == "HEAD":
        headers["Content-Length"] = str(len(data))
        return Response(b"", media_type=MEDIA_TYPE, headers=headers)
    return Response(data, media_type=MEDIA_TYPE, headers=headers)


@router.get("/{map_id}/cells/{from_id}/to/{to_id}.glb", response_class=Response, responses=_CELL_RESPONSES)
@router.head("/{map_id}/cells/{from_id}/to/{to_id}.glb", response_class=Response, responses=_CELL_RESPONSES)
async def get_delta_tile(from_id: int, to_id: int, row: TileMapRow, request: Request) -> Response:
    """What cell ``to_id`` needs that cell ``from_id`` does not hold: features new to it, or a feature at
    another LOD. Only between neighbours: 404 ``delta_not_found`` otherwise, ``cell_not_found`` for an
    unknown cell."""
    content = await tile_content(row, request)
    return await _respond(content, content.delta(from_id, to_id), request)


@router.get("/{map_id}/cells/{from_id}/upgrade/{to_id}.glb", response_class=Response, responses=_CELL_RESPONSES)
@router.head("/{map_id}/cells/{from_id}/upgrade/{to_id}.glb", response_class=Response, responses=_CELL_RESPONSES)
async def get_upgrade_tile(from_id: int, to_id: int, row: TileMapRow, request: Request) -> Response:
    """What cell ``to_id`` needs that cell ``from_id``'s set does not cover: features new to it, or a feature
    wanted finer than ``from_id`` holds it (a client keeps the finer level it holds, so a feature ``to_id``
    wants coarser is not sent again). Only between neighbours: 404 ``delta_not_found`` otherwise; 409
    ``upgrades_not_built`` for content built before upgrades existed."""
    content = await tile_content(row, request)
    return await _respond(content, content.upgrade(from_id, to_id), request)


@router.get(
    "/{map_id}/{rel:path}",
    responses={200: {"content": {"application/json": {}, "model/gltf-binary": {}}}, 304: {}, 401: {"model": ErrorBody},
               403: {"model": ErrorBody}, 404: {"model": ErrorBody}, 410: {"model": ErrorBody}},
)
def get_tile(rel: str, row: TileMapRow, state: StateDep, request: Request) -> Response:
    """A file of the map's OGC 3D Tiles 1.1 tileset (tileset.json and its content)."""
    root = state.store.layout(row).tiles.resolve()
    try:
        path = (root / rel).resolve()
        found = row["state"] == "ready" and root in path.parents and path.suffix in _TYPES and path.is_file()
    except (ValueError, OSError):  # a NUL byte, a name longer than the file system takes
        found = False
    if not found:
        raise _not_found(row["id"], rel)
    chosen = select(request.headers.get("accept-encoding"), request.headers.get("if-none-match"),
                    lambda coding: _etag(path, coding), _CODINGS if path.suffix in _COMPRESSIBLE else ("identity",))
    headers = chosen.headers()
    if chosen.not_modified:
        return Response(status_code=304, headers=headers)
    media = _TYPES[path.suffix]
    if chosen.coding == "gzip":
        headers["Content-Encoding"] = "gzip"
        return FileResponse(_gzipped(path), media_type=media, headers=headers)
    return FileResponse(path, media_type=media, headers=headers)
