"""The navigation stages of the map pipeline: cells, their potentially visible sets, and per-cell LOD.

From a map's meshes (fine LOD of every feature, plus the residual pieces) and points:

1. ``cells``: :func:`workers.navcells.decompose` cuts the free space of the ground and aerial bands
   into boxes (docs/navcells.md).
2. ``pvs``: :func:`workers.pvs.compute_pvs` finds, per cell, the fine triangles potentially visible
   from anywhere inside it; a feature is in a cell's set when any of its fine triangles is.
3. ``lod``: per cell and PVS triangle, :func:`workers.lod.l_max` gives the largest
   L(φ,d) = cos φ / d over the cell; a feature's value is the largest over its visible triangles,
   and :func:`workers.lod.quantize` turns it into the feature's LOD in that cell (docs/lod.md).

Features are identified as in the tiles: a plane's id (0, 1, ...), and ``-1 - i`` for the i-th
residual (non-planar) piece. Layout written under ``map_dir/nav`` (atomically: a ``nav.partial``
directory renamed when complete)::

    cells.json       {"params": {...}, "cells": [{"id","kind","min","max","neighbors","pvs_faces"}]}
    triangles.npz    tri (T, 3, 3) float32 fine triangles; feature (T,) int32; with pieces
                     (``ContentParams.piece_m``) also item (T,) int64, the content id of each
                     triangle's piece, and face (T,) int32, the face of its feature's fine mesh it
                     was cut from
    pieces.npz       with pieces: the content mesh store (tiles/pieces.py), as meshes/meshes.npz
                     with int64 ids
    pvs.npz          offsets (C + 1,) int64; triangles (sum,) int32: cell c's PVS is
                     triangles[offsets[c]:offsets[c + 1]] (sorted ids into triangles.npz)
    lod.npz          offsets (C + 1,) int64; feature (sum,) int32 (ascending per cell; with
                     pieces int64 content ids); l_max (sum,) float32 per metre; lod (sum,) uint8
                     index into LEVELS

With pieces, a cell's LOD rows, its content and the cell LOD and PVS answers name content ids: a
feature cut into pieces (tiles/pieces.py) is one row per piece the cell sees, valued over that
piece's triangles.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from schemas.cells import LOD_LEVELS, LodLevel
from schemas.errors import ConflictError, InputError
from tiles.layout import NAV_CELLS, NAV_LOD, NAV_MARKS, NAV_PIECES, NAV_PVS, NAV_TRIANGLES, MapLayout
from tiles.layout import partial as partial_of
from workers.base import Progress, no_progress
from workers.executor import Executor, default_executor, parallelism, warm_up
from workers.lod import LodParams, l_max, l_max_cells, quantize
from workers.navcells import Cell, CellParams, Marks, decompose_grid
from workers.pvs import PvsParams, compute_pvs_result

LEVELS: tuple[LodLevel, ...] = LOD_LEVELS  # finest first; index = level code


@dataclass(frozen=True)
class ContentParams:
    """How the cell, delta and upgrade GLBs are encoded (workers/celltiles.py).

    quantize: meshes as glTF's KHR_mesh_quantization (16-bit positions on each mesh's own grid,
    8-bit normals; docs/streaming.md), about a quarter fewer gzip bytes; False: float32 throughout.
    piece_m: > 0 cuts every plane wider than this (in x or y) into pieces at a grid of this size
    (tiles/pieces.py), each a feature of the cell content of its own, so a cell holds only the pieces
    of the ground and of long walls it can see; the navigation triangles are the cut fine meshes.
    0: features whole.
    """

    quantize: bool = True
    piece_m: float = 0.0

    def __post_init__(self) -> None:
        p = self.piece_m
        if isinstance(p, bool) or not isinstance(p, int | float) or not (p == 0 or 1.0 <= p < 1e6):
            raise InputError(f"content piece_m must be 0 (no pieces) or a length of at least 1 m, got {p!r}",
                             code="invalid_nav_params")


@dataclass(frozen=True)
class NavParams:
    """Parameters of the navigation stages (each documented where it is used)."""

    cells: CellParams = field(default_factory=CellParams)
    pvs: PvsParams = field(default_factory=PvsParams)
    lod: LodParams = field(default_factory=LodParams)
    content: ContentParams = field(default_factory=ContentParams)

    def to_json(self) -> dict:
        return {"cells": asdict(self.cells), "pvs": asdict(self.pvs), "lod": asdict(self.lod),
                "content": asdict(self.content)}

    @classmethod
    def from_json(cls, doc: dict | None) -> NavParams:
        """Defaults overridden by ``{"cells": {...}, "pvs": {...}, "lod": {...}, "content": {...}}`` (unknown
        names refused)."""
        doc = doc or {}
        unknown = set(doc) - {"cells", "pvs", "lod", "content"}
        if unknown:
            raise InputError(f"unknown navigation parameter groups {sorted(unknown)}: use cells, pvs, lod, content",
                             code="invalid_nav_params")
        parts: dict[str, Any] = {}
        for name, klass in (("cells", CellParams), ("pvs", PvsParams), ("lod", LodParams), ("content", ContentParams)):
            given = dict(doc.get(name) or {})
            fields = set(klass.__dataclass_fields__)
            bad = set(given) - fields
            if bad:
                raise InputError(f"unknown {name} parameters {sorted(bad)}: use {sorted(fields)}",
                                 code="invalid_nav_params")
            for k, v in given.items():
                if isinstance(v, list):
                    given[k] = tuple(v)
            parts[name] = klass(**given)
        return cls(**parts)


@dataclass
class NavMap:
    """What the navigation stages produced (and what :func:`load_nav` reads back)."""

    cells: list[Cell]
    tri: np.ndarray
    feature: np.ndarray
    pvs_offsets: np.ndarray
    pvs_triangles: np.ndarray
    lod_offsets: np.ndarray
    lod_feature: np.ndarray
    lod_l_max: np.ndarray
    lod_level: np.ndarray
    params: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    #: with pieces: per triangle its content id (int64) and the face of its feature's fine mesh
    item: np.ndarray | None = None
    face: np.ndarray | None = None
    #: the decomposition's voxel marks (``workers.navcells.Marks.to_bytes``), saved beside the cells for a
    #: later version's decomposition; not read back by :func:`load_nav` (see :func:`load_marks`)
    marks: bytes | None = None

    @property
    def key(self) -> np.ndarray:
        """Per triangle, the id its LOD rows and content name: the content id with pieces, else the feature."""
        return self.feature if self.item is None else self.item

    def pvs(self, cell: int) -> np.ndarray:
        return self.pvs_triangles[self.pvs_offsets[cell]:self.pvs_offsets[cell + 1]]

    def lod(self, cell: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(features, l_max, level index) of the features visible from ``cell``."""
        s = slice(self.lod_offsets[cell], self.lod_offsets[cell + 1])
        return self.lod_feature[s], self.lod_l_max[s], self.lod_level[s]


def _ragged(parts: Sequence[np.ndarray]) -> np.ndarray:
    return np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)


def cell_lod(tri: np.ndarray, feature: np.ndarray, pvs: np.ndarray, lo: np.ndarray, hi: np.ndarray,
             params: LodParams, lt: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per feature visible from box [lo, hi]: ascending feature ids, their max L over the box and LOD index.
    ``lt``: the PVS triangles' L maxima when already computed."""
    if not len(pvs):
        return np.zeros(0, _key_dtype(feature)), np.zeros(0, np.float32), np.zeros(0, np.uint8)
    if lt is None:
        lt = l_max(tri[pvs], lo, hi, params)
    feats, inv = np.unique(feature[pvs], return_inverse=True)
    best = np.zeros(len(feats))
    np.maximum.at(best, inv, lt)
    return feats.astype(_key_dtype(feature)), best.astype(np.float32), quantize(best, params).astype(np.uint8)


def _key_dtype(key: np.ndarray) -> type:
    return np.int64 if np.asarray(key).dtype == np.int64 else np.int32


def lod_chunk(shared: tuple[np.ndarray, np.ndarray, LodParams],
              item: tuple[Sequence[np.ndarray], np.ndarray, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`cell_lod` of a chunk of cells: ``shared = (triangles, feature, params)``, ``item = (their PVS,
    lo (n, 3), hi (n, 3))``. The same values whatever the chunking (``l_max_cells`` is per pair)."""
    tri, feature, params = shared
    pvs, lo, hi = item
    lts = l_max_cells(tri, pvs, lo, hi, params)
    return [cell_lod(tri, feature, p, lo[i], hi[i], params, lt) for i, (p, lt) in enumerate(zip(pvs, lts, strict=True))]


def lod_finish(shared: tuple[np.ndarray, LodParams], tri: np.ndarray, pvs: list[np.ndarray], lo: np.ndarray,
               hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The PVS stage's ``finish`` (``workers.pvs.Finish``): :func:`lod_chunk` of a chunk's final PVS where
    it was sampled, ``shared = (feature, params)``."""
    feature, params = shared
    return lod_chunk((np.asarray(tri, np.float64), feature, params), (pvs, lo, hi))


def build_nav(tri: np.ndarray, feature: np.ndarray, points: np.ndarray | None, params: NavParams = NavParams(),
              executor: Executor | None = None, progress: Progress = no_progress,
              item: np.ndarray | None = None, face: np.ndarray | None = None) -> NavMap:
    """Cells, PVS and per-cell LOD of the triangles ``tri`` (T, 3, 3) with feature ids ``feature`` (T,);
    with pieces, ``item`` (T,) the content id of each triangle (the LOD rows' ids) and ``face`` (T,) the
    face of its feature's fine mesh (``workers.celltiles.nav_triangles``)."""
    key = np.asarray(feature, np.int32) if item is None else np.asarray(item, np.int64)
    stats: dict = {}
    own = executor is None
    ex = default_executor() if own else executor
    try:
        warm_up(ex, ["workers.pvs", "workers.navmap"])  # the workers start while the cells are decomposed
        progress("cells", 0.0)
        t0 = time.perf_counter()
        dec = decompose_grid(tri, points, params.cells)
        cells = dec.cells
        marks = None if dec.marks is None else dec.marks.to_bytes()
        del dec
        stats["cells_s"] = time.perf_counter() - t0
        progress("cells", 1.0)
        progress("pvs", 0.0)
        t0 = time.perf_counter()
        res = compute_pvs_result(cells, tri, params.pvs, ex, progress=lambda f: progress("pvs", f),
                                 finish=lod_finish, finish_shared=(key, params.lod))
        lods = res.finished or []
        wall = time.perf_counter() - t0
        workers = parallelism(ex)
    finally:
        if own:
            ex.close()  # type: ignore[union-attr]
    # the LOD runs in the PVS stage's tasks: its share of the stage's wall time, from its task seconds
    stats["lod_s"] = min(wall, res.finish_s / max(1, workers))
    stats["pvs_s"] = wall - stats["lod_s"]
    stats["rays"] = int(res.rays.sum())
    progress("pvs", 1.0)
    return NavMap(
        cells=cells, tri=np.asarray(tri, np.float32), feature=np.asarray(feature, np.int32),
        pvs_offsets=_ragged(res.pvs), pvs_triangles=np.concatenate(res.pvs).astype(np.int32) if res.pvs else np.zeros(0, np.int32),
        lod_offsets=_ragged([x[0] for x in lods]),
        lod_feature=np.concatenate([x[0] for x in lods]) if lods else np.zeros(0, key.dtype),
        lod_l_max=np.concatenate([x[1] for x in lods]) if lods else np.zeros(0, np.float32),
        lod_level=np.concatenate([x[2] for x in lods]) if lods else np.zeros(0, np.uint8),
        params=params.to_json(), stats={k: round(v, 3) if isinstance(v, float) else v for k, v in stats.items()},
        item=None if item is None else key, face=None if face is None else np.asarray(face, np.int32),
        marks=marks,
    )


def save_nav(nav: NavMap, map_dir: Path, pieces: dict | None = None) -> None:
    """Write ``nav`` under ``map_dir/nav`` (aside, then renamed); ``pieces``: the content mesh store of a
    map with pieces (``workers.celltiles.content_store``)."""
    final = MapLayout(map_dir).nav
    partial = partial_of(final)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    try:
        cells = []
        for c in nav.cells:
            d = c.to_json()
            d["pvs_faces"] = int(nav.pvs_offsets[c.id + 1] - nav.pvs_offsets[c.id])
            cells.append(d)
        (partial / NAV_CELLS).write_text(json.dumps({"params": nav.params, "stats": nav.stats, "cells": cells}))
        if nav.item is None:
            np.savez(partial / NAV_TRIANGLES, tri=nav.tri, feature=nav.feature)
        else:
            np.savez(partial / NAV_TRIANGLES, tri=nav.tri, feature=nav.feature, item=nav.item,
                     face=np.zeros(len(nav.tri), np.int32) if nav.face is None else nav.face)
        if pieces is not None:
            save_store(pieces, partial / NAV_PIECES)
        if nav.marks is not None:
            (partial / NAV_MARKS).write_bytes(nav.marks)
        np.savez(partial / NAV_PVS, offsets=nav.pvs_offsets, triangles=nav.pvs_triangles)
        np.savez(partial / NAV_LOD, offsets=nav.lod_offsets, feature=nav.lod_feature, l_max=nav.lod_l_max,
                 lod=nav.lod_level)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)


def load_marks(map_dir: Path) -> Marks | None:
    """The voxel marks the map's cells were cut from (``nav/marks.npz``), None for a map built before
    they were stored."""
    path = MapLayout(map_dir).nav / NAV_MARKS
    return Marks.load(path) if path.is_file() else None


def has_nav(map_dir: Path) -> bool:
    return MapLayout(map_dir).nav_lod.is_file()


def load_cells_json(map_dir: Path) -> dict:
    """The parsed ``nav/cells.json``; ConflictError ``cells_not_ready`` when the map has none yet."""
    path = MapLayout(map_dir).nav_cells
    if not path.is_file():
        raise ConflictError("the map's navigation cells are not built yet: wait for its job to finish",
                            code="cells_not_ready")
    return json.loads(path.read_text())


def load_nav(map_dir: Path) -> NavMap:
    """Read what :func:`save_nav` wrote."""
    doc = load_cells_json(map_dir)
    layout = MapLayout(map_dir)
    cells = [Cell(id=c["id"], kind=c["kind"], min=np.asarray(c["min"]), max=np.asarray(c["max"]),
                  neighbors=list(c["neighbors"])) for c in doc["cells"]]
    with np.load(layout.nav_triangles) as t, np.load(layout.nav_pvs) as p, np.load(layout.nav_lod) as lz:
        pieced = "item" in t.files
        return NavMap(cells=cells, tri=t["tri"], feature=t["feature"], pvs_offsets=p["offsets"],
                      pvs_triangles=p["triangles"], lod_offsets=lz["offsets"], lod_feature=lz["feature"],
                      lod_l_max=lz["l_max"], lod_level=lz["lod"], params=doc.get("params", {}),
                      stats=doc.get("stats", {}), item=t["item"] if pieced else None,
                      face=t["face"] if pieced else None)


def save_store(store: dict, path: Path) -> None:
    """A mesh store ``{lod: {id: (vertices, faces)}}`` as one ``.npz`` (the layout of meshes/meshes.npz, int64 ids)."""
    arrays: dict[str, Any] = {}
    for lod in LEVELS:
        ms = sorted(store.get(lod, {}).items())
        arrays[f"{lod}_feature"] = np.array([fid for fid, _ in ms], dtype=np.int64)
        arrays[f"{lod}_voff"] = np.concatenate([[0], np.cumsum([len(v) for _, (v, _f) in ms])]).astype(np.int64)
        arrays[f"{lod}_foff"] = np.concatenate([[0], np.cumsum([len(f) for _, (_v, f) in ms])]).astype(np.int64)
        arrays[f"{lod}_vertices"] = (np.concatenate([v for _, (v, _f) in ms]) if ms else np.zeros((0, 3))).astype(np.float32)
        arrays[f"{lod}_faces"] = (np.concatenate([f for _, (_v, f) in ms]) if ms else np.zeros((0, 3))).astype(np.int32)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def load_store(path: Path) -> dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """What :func:`save_store` wrote."""
    out: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    with np.load(path) as z:
        for lod in LEVELS:
            feat, voff, foff = z[f"{lod}_feature"], z[f"{lod}_voff"], z[f"{lod}_foff"]
            v, f = z[f"{lod}_vertices"], z[f"{lod}_faces"]
            out[lod] = {int(fid): (v[voff[i]:voff[i + 1]], f[foff[i]:foff[i + 1]]) for i, fid in enumerate(feat)}
    return out
