"""The tiled build: :func:`workers.pipeline.build_map`'s stages with memory bounded by the tile size.

1. **spill** (part of ``planes``): the saved cloud is read in chunks and every point written into the
   spill files of the tiles it lies in (core + margin, workers/tiled/grid.py).
2. **planes**: one task per tile (:func:`workers.tiled.planes.tile_planes`) through the executor, then
   the parts merged across borders (:func:`workers.tiled.planes.merge_parts`) and the labels written
   tile by tile into ``planes/labels.npy`` (a memmap).
3. **meshes**: the merged planes' meshes (:func:`workers.meshes.plane_meshes`), and one task per tile
   meshing its core's unlabelled points (:func:`workers.meshes.residual_meshes`); the pieces numbered
   in tile order.
4. **tiles**: one task per tile writing its core's points as an octree of GLBs
   (:func:`tiles.tileset.write_point_block`), stitched under one root
   (:func:`tiles.tileset.write_block_tileset`), then the map tileset as in the in-memory build.

The artefacts and their layout are those of the in-memory build. Peak memory: the main process holds
chunks of ``chunk_points`` rows, the parts (a few numbers and an outline per plane and tile), the
meshes, and dirties the label memmap (4 bytes a point); each task holds one tile's core and margin
points through plane extraction (see docs/scaling.md for the bound).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from schemas.cells import LOD_LEVELS
from schemas.errors import InputError
from schemas.planes import PlanesPublic
from tiles.layout import PLANES_FILE, POINTS_DIR, MapLayout
from tiles.layout import partial as partial_of
from tiles.mesh_tileset import write_map_tileset
from tiles.tileset import map_pad, write_block_tileset, write_point_block
from workers.base import Progress, scaled
from workers.executor import default_executor, warm_up
from workers.meshes import feature_meshes, plane_meshes, residual_meshes, storage_report
from workers.meshes.model import RESIDUAL_FEATURE, Residual
from workers.planes import PlaneParams
from workers.tiled.grid import TileParams, make_grid, read_tile, spill
from workers.tiled.planes import (
    PlaneTask,
    SurfaceTask,
    map_voxel_edge,
    merge_parts,
    tile_planes,
    tile_surface,
)

SPILL_DIR = "spill.partial"


@dataclass(frozen=True)
class ResidualTask:
    spill_dir: Path
    tile: int
    #: plane id of each of the tile's parts (-1: dropped)
    part_ids: np.ndarray


@dataclass(frozen=True)
class BlockTask:
    spill_dir: Path
    tile: int
    out_dir: Path
    pad: float
    with_rgb: bool


def tile_residual(task: ResidualTask) -> tuple[list[dict], int, int, float]:
    """Label tile ``task.tile``'s core rows with their plane ids (``t<k>.lab`` (C,) int32 beside its
    ``t<k>.cidx`` (C,) int64 cloud indices) and mesh its unlabelled core points. Returns (pieces,
    points given, points meshed, seconds)."""
    t0 = time.perf_counter()
    xyz, idx, _ = read_tile(task.spill_dir, task.tile, False)
    part = np.fromfile(task.spill_dir / f"t{task.tile}.part", dtype=np.int32)
    core = idx >= 0
    lookup = np.append(np.asarray(task.part_ids, dtype=np.int32), np.int32(-1))  # part -1 -> last entry
    lab = lookup[np.where(part >= 0, part, len(lookup) - 1)][core]
    idx[core].astype(np.int64).tofile(task.spill_dir / f"t{task.tile}.cidx")
    lab.astype(np.int32).tofile(task.spill_dir / f"t{task.tile}.lab")
    res = residual_meshes(xyz[core][lab < 0])
    return res.pieces, res.points, res.meshed_points, time.perf_counter() - t0


def tile_block(task: BlockTask):
    """Write tile ``task.tile``'s core points as one block of the point tileset (None: no points)."""
    xyz, idx, rgb = read_tile(task.spill_dir, task.tile, task.with_rgb)
    core = idx >= 0
    if not core.any():
        return None
    return write_point_block(xyz[core], None if rgb is None else rgb[core], task.out_dir, task.tile, task.pad)


def build_map_tiled(map_dir: Path, progress: Progress, params, tile: TileParams | None = None):
    """:func:`workers.pipeline.build_map` tile by tile (module doc); returns its BuildResult."""
    from workers.pipeline import BuildResult, load_cloud, plane_public, root_transform, save_meshes

    tile = tile or TileParams()
    map_dir = Path(map_dir)
    layout = MapLayout(map_dir)
    xyz, rgb, meta = load_cloud(map_dir)
    n = int(meta.points)
    del xyz, rgb  # memmaps: the build reads the cloud in chunks
    with_rgb = meta.has_rgb
    grid = make_grid(meta.bounds_min, meta.bounds_max, n, tile)
    spill_dir = map_dir / SPILL_DIR
    shutil.rmtree(spill_dir, ignore_errors=True)
    plane_params = PlaneParams(sigma_m=params.sigma_m)
    timings: dict[str, float] = {}
    try:
        with default_executor(params.processes) as ex:
            t0 = time.perf_counter()
            progress("planes", 0.0)
            warm_up(ex, ["workers.tiled.planes", "workers.tiled.build"])  # the workers start during the spill
            spill(layout.cloud / "xyz.npy", layout.cloud / "rgb.npy" if with_rgb else None, grid, spill_dir,
                  tile.chunk_points, progress=scaled(progress, "planes", 0.0, 0.1))
            timings["spill"] = time.perf_counter() - t0
            surface = ex.map(tile_surface, [SurfaceTask(spill_dir, k) for k in range(grid.tiles)])
            edge = map_voxel_edge(sum(s[0] for s in surface), sum(s[1] for s in surface), plane_params)
            tile_params = replace(plane_params, voxel_m=edge)
            tasks = [PlaneTask(spill_dir, k, grid.core(k), tile_params, grid.view(k)) for k in range(grid.tiles)]
            results = ex.map(tile_planes, tasks)
            progress("planes", 0.85)
            parts = [p for ps, _s in results for p in ps]
            neighbours = {k: grid.neighbours(k) for k in range(grid.tiles)}
            planes, mapping = merge_parts(parts, neighbours, tile_params, tile.touch_m)
            part_ids = [np.full(len(ps), -1, dtype=np.int32) for ps, _s in results]
            for (k, local), pid in mapping.items():
                part_ids[k][local] = pid
            timings["planes"] = time.perf_counter() - t0

            t0 = time.perf_counter()
            progress("meshes", 0.0)
            res = ex.map(tile_residual, [ResidualTask(spill_dir, k, part_ids[k]) for k in range(grid.tiles)])
            _write_planes(map_dir, planes, grid.tiles, spill_dir, n, tile.chunk_points, plane_public)
            progress("meshes", 0.3)
            meshes = _plane_meshes(planes)
            pieces: list[dict] = []
            for tile_pieces, _pts, _meshed, _s in res:
                for lods in tile_pieces:
                    fid = RESIDUAL_FEATURE - len(pieces)
                    pieces.append({lod: replace(m, feature=fid) for lod, m in lods.items()})
            residual = Residual(pieces=pieces, points=sum(r[1] for r in res), meshed_points=sum(r[2] for r in res),
                                dropped_points=sum(r[1] - r[2] for r in res))
            progress("meshes", 1.0)
            timings["meshes"] = time.perf_counter() - t0

            t0 = time.perf_counter()
            progress("tiles", 0.0)
            final = layout.tiles
            partial = partial_of(final)
            shutil.rmtree(partial, ignore_errors=True)
            try:
                points_dir = partial / POINTS_DIR
                points_dir.mkdir(parents=True)
                pad = map_pad(meta.bounds_min, meta.bounds_max)
                blocks = ex.map(tile_block, [BlockTask(spill_dir, k, points_dir, pad, with_rgb)
                                             for k in range(grid.tiles)])
                points_info = write_block_tileset(points_dir, [b for b in blocks if b is not None], pad)
                progress("tiles", 0.7)
                map_info = write_map_tileset(partial, meshes, point_tileset_dir=points_dir, residual=residual.pieces,
                                             progress=scaled(progress, "tiles", 0.7, 0.99),
                                             georef_transform=root_transform(meta))
            except BaseException:
                shutil.rmtree(partial, ignore_errors=True)
                raise
            shutil.rmtree(final, ignore_errors=True)
            partial.rename(final)
            progress("tiles", 1.0)
            timings["tiles"] = time.perf_counter() - t0
    finally:
        shutil.rmtree(spill_dir, ignore_errors=True)
    save_meshes(meshes, residual.pieces, map_dir)
    cloud_bytes = int(n * 12 + (n * 3 if with_rgb else 0))
    storage = storage_report(n, cloud_bytes, meshes, residual)
    return BuildResult(
        tiles=points_info.tiles + map_info.tiles, tileset_bytes=points_info.bytes + map_info.bytes,
        points=points_info.points, planes=len(planes), points_on_planes=int(sum(p.inliers for p in planes)),
        faces={lod: storage["lods"][lod]["faces"] for lod in LOD_LEVELS},
        storage=storage, timings={k: round(v, 3) for k, v in timings.items()},
    )


def _plane_meshes(planes: list) -> dict:
    """:func:`workers.meshes.plane_meshes` (threads, as the in-memory build); a merged outline whose
    rings its simplification brings into contact is meshed without its holes (one by one, then)."""
    try:
        return plane_meshes(planes)
    except InputError:
        pass
    out = {}
    for p in planes:
        try:
            m = feature_meshes(p)
        except InputError:
            m = feature_meshes(replace(p, holes=[]))
        if m:
            out[int(p.id)] = m
    return out


def _write_planes(map_dir: Path, planes: list, tiles: int, spill_dir: Path, n: int, chunk: int, plane_public) -> None:
    """``planes/planes.json`` and ``planes/labels.npy`` ((N,) int32 memmap, filled tile by tile)."""
    final = MapLayout(map_dir).planes
    partial = partial_of(final)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    doc = PlanesPublic(planes=[plane_public(p) for p in planes])
    (partial / PLANES_FILE).write_text(doc.model_dump_json())
    labels = np.lib.format.open_memmap(partial / "labels.npy", mode="w+", dtype=np.int32, shape=(n,))
    for start in range(0, n, chunk):
        labels[start:start + chunk] = -1
    for k in range(tiles):
        cidx = np.fromfile(spill_dir / f"t{k}.cidx", dtype=np.int64)
        lab = np.fromfile(spill_dir / f"t{k}.lab", dtype=np.int32)
        labels[cidx] = lab
    labels.flush()
    del labels
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
