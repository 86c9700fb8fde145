"""The ``content`` navigation stage: cell and delta GLBs of a map from its PVS and per-cell LOD.

A cell's set is every feature of ``NavMap.lod(cell)`` at the level that cell gives it
(:func:`cell_sets`), taken as the finest level whose mesh is identical (``SetEncoder.canonical``:
a plane whose medium mesh is its fine mesh is sent, and labelled, as fine), which is what the
content stage stores (:func:`content_sets`); :func:`forced_sets` puts every visible feature at one
level instead (the fixed-LOD strategies of stream plans). :func:`build_cell_tiles` writes ``map_dir/navtiles``
(tiles/cells.py has the layout), describes the cells in the map's tileset (3D Tiles 1.1 metadata:
one group per cell) and returns its totals for the map's nav report.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

from tiles.cells import LEVELS, CellSet, SetEncoder, add_cell_metadata, load_cell_content, write_cell_content
from tiles.layout import CONTENT_DIR, MapLayout
from tiles.pieces import cut_store, plane_of
from workers.executor import Executor, guided_sizes, map_items, parallelism
from workers.navmap import NavMap

#: most cells one content task encodes (fewer at the end of the stage: ``workers.executor.guided_sizes``)
CHUNK_CELLS = 64


def content_store(meshes: dict, piece_m: float = 0.0, sources: dict | None = None) -> dict:
    """The mesh store the cell content is encoded from: the map's (``workers.pipeline.load_meshes``), with
    ``piece_m`` > 0 every plane wider than that cut into pieces (``tiles.pieces.cut_store``; ``sources``
    receives each fine piece's source faces)."""
    return meshes if piece_m <= 0 else cut_store(meshes, piece_m, sources)


def nav_triangles(store: dict, sources: dict | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(tri (T, 3, 3), feature (T,) int32, item, face) of a content store's fine meshes, the navigation
    stages' input. ``sources`` (pieces' source faces, from :func:`content_store`) given: ``item`` (T,)
    int64 content ids and ``face`` (T,) the face of the feature's fine mesh each triangle is (or was cut
    from); else both None (the ids are the features)."""
    from workers.pipeline import triangles_of

    tri, ids = triangles_of(store["fine"], np.int64)
    if sources is None:
        return tri, ids.astype(np.int32), None, None
    face = np.concatenate([sources[i] if i in sources else np.arange(len(f), dtype=np.int32)
                           for i, (_v, f) in store["fine"].items()]) if len(ids) else np.zeros(0, np.int32)
    return tri, plane_of(ids).astype(np.int32), ids, face.astype(np.int32)


def load_content_meshes(map_dir: Path) -> dict:
    """The store a map's cell content was encoded from: ``nav/pieces.npz`` when the map was cut into
    pieces, else its meshes."""
    from workers.navmap import load_store
    from workers.pipeline import load_meshes

    pieces = MapLayout(map_dir).nav_pieces
    return load_store(pieces) if pieces.is_file() else load_meshes(map_dir)


def cell_sets(nav: NavMap) -> list[CellSet]:
    """Per cell: (features ascending, level index of each) as the LOD stage chose them (content ids
    with pieces)."""
    out = []
    for c in nav.cells:
        f, _l, lev = nav.lod(c.id)
        out.append((np.asarray(f, np.int64), np.asarray(lev, np.uint8)))
    return out


def content_sets(sets: list[CellSet], encoder: SetEncoder) -> list[CellSet]:
    """The sets the content stage stores: each level replaced by the finest level of the feature with an
    identical mesh (``SetEncoder.canonical``)."""
    return [encoder.canonical(s) for s in sets]


def forced_sets(nav: NavMap, lod: str) -> list[CellSet]:
    """Per cell: every potentially visible feature, all at ``lod`` (fine, medium or coarse)."""
    return force_level(cell_sets(nav), lod)


def load_cell_sets(map_dir: Path) -> list[CellSet]:
    """:func:`cell_sets` of a saved map, read from ``nav/lod.npz`` alone (no triangles, no PVS)."""
    with np.load(MapLayout(map_dir).nav_lod) as z:
        off, feature, level = z["offsets"], z["feature"], z["lod"]
    return [(feature[off[c]:off[c + 1]].astype(np.int64), level[off[c]:off[c + 1]].astype(np.uint8))
            for c in range(len(off) - 1)]


def force_level(sets: list[CellSet], lod: str) -> list[CellSet]:
    """The same features with every level set to ``lod``."""
    level = LEVELS.index(lod)
    return [(f, np.full(len(f), level, np.uint8)) for f, _lev in sets]


def content_dir(map_dir: Path) -> Path:
    return MapLayout(map_dir).content


def has_cell_tiles(map_dir: Path) -> bool:
    return MapLayout(map_dir).content_index.is_file()


def _map_shared(executor: Executor, fn: Callable, items: list, shared: object,
                progress: Callable[[float], None], each: Callable[[int, object], None] | None = None) -> list:
    return map_items(executor, fn, items, shared=shared, progress=progress, each=each)


def build_cell_tiles(map_dir: Path, nav: NavMap, meshes: dict,
                     progress: Callable[[float], None] | None = None, executor: Executor | None = None,
                     quantize: bool = False) -> dict:
    """Write every cell GLB and every neighbour delta of ``nav`` into ``map_dir/navtiles``.

    meshes: the content's mesh store (:func:`content_store`). progress(fraction) in [0, 1].
    executor: encodes chunks of cells (e.g. the PVS stage's process pool or Dask cluster; the mesh store
    travels once per worker); default: two threads.
    quantize: the meshes as KHR_mesh_quantization (``NavParams.content.quantize``).
    """
    encoder = SetEncoder(meshes, quantize=quantize)
    workers = 2 if executor is None else parallelism(executor)
    totals = write_cell_content(content_dir(map_dir), encoder, content_sets(cell_sets(nav), encoder),
                                [c.neighbors for c in nav.cells],
                                progress=progress, map_shared=None if executor is None else partial(_map_shared, executor),
                                chunk_cells=CHUNK_CELLS, chunk_sizes=lambda n: guided_sizes(n, CHUNK_CELLS, workers))
    tileset = MapLayout(map_dir).tileset
    if tileset.is_file():
        add_cell_metadata(tileset, [c.to_json() for c in nav.cells], load_cell_content(content_dir(map_dir)).cells)
    return totals


__all__ = ["CONTENT_DIR", "build_cell_tiles", "cell_sets", "content_dir", "content_sets", "content_store", "force_level",
           "forced_sets", "has_cell_tiles", "load_cell_content", "load_cell_sets", "load_content_meshes", "nav_triangles"]
