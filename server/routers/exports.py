"""A map as files for other tools: its whole mesh at one LOD (GLB or OBJ) and its tileset as one zip.

Readable by operator and admin keys, like the map and its tiles; 409 ``map_not_ready`` while the map
builds. Each answer has a strong ETag (what it is made of: the stored meshes or the tileset's files, the
LOD, the frame, the map's georeference), so a client revalidates with If-None-Match and gets a 304
without the file being made again. The formats: tiles/export.py; what they read: workers/export.py.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import StreamingResponse

from schemas.cells import LodLevel
from schemas.errors import ConflictError, ErrorBody
from server.conditional import select
from server.dependencies import MapRow, StateDep
from server.mapstore import georef_of, not_ready
from server.version import VERSION
from tiles.export import ExportFrame, tileset_files
from tiles.layout import MapLayout

router = APIRouter(prefix="/api/maps", tags=["exports"])

GLB_TYPE = "model/gltf-binary"
OBJ_TYPE = "model/obj"
ZIP_TYPE = "application/zip"

_ERRORS: dict[int | str, dict[str, Any]] = {
    304: {"description": "the client's copy (If-None-Match) is current"},
    **{s: {"model": ErrorBody} for s in (400, 401, 403, 404, 409, 422)},
}

Lod = Annotated[LodLevel, Query(description="the level of detail of every feature (default fine)")]
Frame = Annotated[ExportFrame, Query(description="local: the map-local frame (glTF y up), a georeferenced map's "
                                                 "placement in asset.extras; ecef: below a root node whose matrix "
                                                 "places it in ECEF (georeferenced maps only)")]


def _responses(media: str, description: str) -> dict[int | str, dict[str, Any]]:
    return {200: {"content": {media: {}}, "description": description}, **_ERRORS}


def _ready_layout(row, state) -> MapLayout:
    refused = not_ready(row, "it can be exported once its job has succeeded")
    if refused is not None:
        raise refused
    layout = state.store.layout(row)
    if not layout.meshes_file.is_file() or not layout.tileset.is_file():
        raise ConflictError(f"map {row['id']!r} has no stored meshes or tileset; build it again",
                            code="map_not_built")
    return layout


def _stamp(path: Path) -> str:
    st = path.stat()
    return f"{st.st_ino}:{st.st_size}:{st.st_mtime_ns}"


def _conditional(request: Request, *parts: str) -> tuple[dict[str, str], bool]:
    """The headers of the answer and whether the client's copy is current."""
    digest = hashlib.sha1("|".join((VERSION, *parts)).encode()).hexdigest()[:24]
    chosen = select(None, request.headers.get("if-none-match"), lambda _coding: f'"{digest}"', ("identity",))
    return chosen.headers(), chosen.not_modified


def _attachment(headers: dict[str, str], name: str) -> dict[str, str]:
    return {**headers, "Content-Disposition": f'attachment; filename="{name}"'}


@router.get("/{map_id}/mesh.glb", response_class=Response,
            responses=_responses(GLB_TYPE, "one glTF 2.0 binary of every feature's mesh at the LOD"))
def get_mesh_glb(row: MapRow, state: StateDep, request: Request, lod: Lod = "fine", frame: Frame = "local") -> Response:
    """The whole mesh of the map at one LOD, planar features and the non-planar (residual) pieces, as one
    GLB: a node per feature with ``extras: {"feature", "lod"}``, as the cell GLBs have. A georeferenced
    map's CRS, origin (WGS 84) and local → ECEF matrix are in ``asset.extras`` (and the scene's);
    ``frame=ecef`` puts them into the node tree too. 409 ``map_not_georeferenced`` for ``frame=ecef`` of
    a map without a CRS."""
    from tiles.export import check_frame
    from workers.export import mesh_glb_bytes

    layout = _ready_layout(row, state)
    georef = georef_of(row)
    if georef is None:
        check_frame(frame, None)
    headers, current = _conditional(request, "glb", _stamp(layout.meshes_file), lod, frame, row["georef"] or "")
    headers = _attachment(headers, f"{row['id']}-{lod}.glb")
    if current:
        return Response(status_code=304, headers=headers)
    data = mesh_glb_bytes(layout.root, lod, frame, georef, name=row["id"])
    return Response(data, media_type=GLB_TYPE, headers=headers)


@router.get("/{map_id}/mesh.obj", response_class=Response,
            responses=_responses(OBJ_TYPE, "Wavefront OBJ text: z-up map-local metres, an object per feature"))
def get_mesh_obj(row: MapRow, state: StateDep, request: Request, lod: Lod = "fine") -> Response:
    """The same mesh as :func:`get_mesh_glb` as Wavefront OBJ: z-up map-local metres, ``o``/``g``
    ``feature_<id>`` per feature (negative ids: residual pieces), and for a georeferenced map a comment
    header with its CRS, origin and local → ECEF matrix. Streamed feature by feature."""
    from workers.export import mesh_obj_chunks

    layout = _ready_layout(row, state)
    georef = georef_of(row)
    headers, current = _conditional(request, "obj", _stamp(layout.meshes_file), lod, row["georef"] or "")
    headers = _attachment(headers, f"{row['id']}-{lod}.obj")
    if current:
        return Response(status_code=304, headers=headers)
    chunks = mesh_obj_chunks(layout.root, lod, georef, name=row["id"])
    first = next(chunks)  # the header: the errors of reading the map come before the 200
    return StreamingResponse(_encoded(first, chunks), media_type=f"{OBJ_TYPE}; charset=utf-8", headers=headers)


def _encoded(first: str, rest):
    yield first.encode("utf-8")
    for text in rest:
        yield text.encode("utf-8")


@router.get("/{map_id}/tileset.zip", response_class=Response,
            responses=_responses(ZIP_TYPE, "the tileset's files, tileset.json at the root"))
def get_tileset_zip(row: MapRow, state: StateDep, request: Request) -> Response:
    """The map's OGC 3D Tiles 1.1 tileset (meshes and the external point tileset) as one zip with
    ``tileset.json`` at its root and relative URIs only, for another 3D Tiles host to serve as it is.
    Streamed file by file (JSON deflated, GLBs stored)."""
    from tiles.export import zip_chunks

    layout = _ready_layout(row, state)
    files = tileset_files(layout.tiles)
    headers, current = _conditional(request, "zip", *(f"{name}:{_stamp(path)}" for path, name in files))
    headers = _attachment(headers, f"{row['id']}-tileset.zip")
    if current:
        return Response(status_code=304, headers=headers)
    return StreamingResponse(zip_chunks(files), media_type=ZIP_TYPE, headers=headers)
