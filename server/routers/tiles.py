"""The map's tiles as plain cacheable files: ETag/If-None-Match → 304, gzip when the client accepts it."""

from __future__ import annotations

import gzip
import hashlib
import os
from pathlib import Path

from fastapi import APIRouter, Request, Response
from fastapi.responses import FileResponse

from schemas.errors import ErrorBody, NotFoundError
from server.dependencies import MapRow, StateDep

router = APIRouter(prefix="/tiles", tags=["tiles"])

_TYPES = {".json": "application/json", ".glb": "model/gltf-binary", ".subtree": "application/octet-stream"}
_COMPRESSIBLE = {".json", ".glb", ".subtree"}


def _etag(path: Path, encoding: str) -> str:
    st = path.stat()
    digest = hashlib.sha1(f"{st.st_ino}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:20]
    return f'"{digest}{"-gz" if encoding == "gzip" else ""}"'


def _accepts_gzip(request: Request) -> bool:
    for part in request.headers.get("accept-encoding", "").split(","):
        token, _, params = part.strip().partition(";")
        if token.strip().lower() in ("gzip", "*") and params.replace(" ", "") not in ("q=0", "q=0.0"):
            return True
    return False


def _gzipped(path: Path) -> Path:
    """A gzip copy of ``path`` beside it, made once (atomically) and reused while the file is unchanged."""
    gz = path.with_name(path.name + ".gz")
    if not gz.exists() or gz.stat().st_mtime_ns < path.stat().st_mtime_ns:
        tmp = gz.with_name(f"{gz.name}.{os.getpid()}.tmp")
        tmp.write_bytes(gzip.compress(path.read_bytes(), compresslevel=6, mtime=0))
        tmp.replace(gz)
    return gz


def _not_found(map_id: str, rel: str) -> NotFoundError:
    return NotFoundError(f"map {map_id!r} has no tile {rel!r}; its tileset.json lists the tiles",
                         code="tile_not_found")


@router.get(
    "/{map_id}/{rel:path}",
    responses={200: {"content": {"application/json": {}, "model/gltf-binary": {}}}, 304: {}, 404: {"model": ErrorBody}},
)
def get_tile(rel: str, row: MapRow, state: StateDep, request: Request) -> Response:
    """A file of the map's OGC 3D Tiles 1.1 tileset (tileset.json and its content)."""
    root = (state.settings.maps_dir / row["id"] / "tiles").resolve()
    path = (root / rel).resolve()
    if row["state"] != "ready" or root not in path.parents or path.suffix not in _TYPES or not path.is_file():
        raise _not_found(row["id"], rel)
    encoding = "gzip" if path.suffix in _COMPRESSIBLE and _accepts_gzip(request) else "identity"
    etag = _etag(path, encoding)
    headers = {"ETag": etag, "Cache-Control": "private, max-age=0, must-revalidate", "Vary": "Accept-Encoding"}
    inm = request.headers.get("if-none-match")
    if inm and (inm.strip() == "*" or etag in [t.strip() for t in inm.split(",")]):
        return Response(status_code=304, headers=headers)
    media = _TYPES[path.suffix]
    if encoding == "gzip":
        headers["Content-Encoding"] = "gzip"
        return FileResponse(_gzipped(path), media_type=media, headers=headers)
    return FileResponse(path, media_type=media, headers=headers)
