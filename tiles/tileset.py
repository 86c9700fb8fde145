"""Write a point cloud as an OGC 3D Tiles 1.1 tileset of GLB point tiles.

Layout of ``out_dir``::

    tileset.json                 written last, so its presence means the tileset is complete
    content/<depth>/<key>.glb    one tile per octree node (key = the node's Morton prefix)
    content/<depth>/<key>-<c>.glb   extra leaves that split an over-full finest cell

Frames: bounding volumes are in the tileset frame (map-local metres, z up); tile content is
glTF (y up) with each tile's points stored relative to its centre (node ``translation``).
The root carries ``refine: "ADD"`` (children add points, they never replace the parent's) and a
``transform`` only when the map is georeferenced.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.errors import ConflictError, InputError
from tiles.glb import column_bounds, generator_name, local_to_gltf, points_glb
from tiles.layout import TILESET_FILE
from tiles.octree import TilePlan, plan_tiles
from tiles.tolerance import tol

BOX_PAD_M = tol.box_pad  # every box grows by this much beyond what it must hold: no zero half-axes,
# room for float32 decoding of the content, strict parent ⊃ child nesting


@dataclass(frozen=True)
class TilesetInfo:
    """What :func:`write_point_tileset` wrote.

    depth: deepest tile level (0 when the root is the only tile). bytes: total size of
    tileset.json and every GLB.
    """

    tiles: int
    points: int
    bytes: int
    depth: int
    tileset_path: Path


def content_uri(depth: int, key: int, chunk: int) -> str:
    """Relative URI of a tile's GLB (see module doc)."""
    name = f"{key}" if chunk < 0 else f"{key}-{chunk}"
    return f"content/{depth}/{name}.glb"


def aabb_box(lo: np.ndarray, hi: np.ndarray) -> list[float]:
    """3D Tiles ``box`` (centre, then x, y, z half-axis vectors) of the AABB [lo, hi] (each (3,))."""
    c = (lo + hi) * 0.5
    h = (hi - lo) * 0.5
    return [float(v) for v in c] + [float(h[0]), 0.0, 0.0, 0.0, float(h[1]), 0.0, 0.0, 0.0, float(h[2])]


def tile_bounds(
    content_lo: np.ndarray, content_hi: np.ndarray, parent: np.ndarray, depth: np.ndarray, pad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Padded AABBs of the tiles: each holds its content and its children's boxes, plus ``pad``.

    content_lo, content_hi: (T,3) tight bounds of each tile's own points. parent: (T,) int
    (-1 for the root); depth: (T,) int, parent depth + 1 for every other tile.
    Returns (T,3) lo and hi.
    """
    lo = content_lo - pad
    hi = content_hi + pad
    for d in range(int(depth.max()), 0, -1):
        sel = np.flatnonzero(depth == d)
        np.minimum.at(lo, parent[sel], lo[sel] - pad)
        np.maximum.at(hi, parent[sel], hi[sel] + pad)
    return lo, hi


def _check_inputs(xyz: np.ndarray, rgb: np.ndarray | None, max_points: int, georef: list[float] | None) -> None:
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"points must be an (N,3) array, got shape {xyz.shape}", code="invalid_points")
    if xyz.shape[0] == 0:
        raise InputError("the point cloud is empty: nothing to tile", code="empty_point_cloud")
    if xyz.shape[0] >= 1 << 31:
        raise InputError("more than 2**31 points: split the cloud before tiling", code="too_many_points")
    if not np.isfinite(xyz).all():
        raise InputError("the point cloud has NaN or infinite coordinates; drop them first", code="invalid_points")
    if rgb is not None and (rgb.shape != xyz.shape or rgb.dtype != np.uint8):
        raise InputError(
            f"colours must be an ({xyz.shape[0]},3) uint8 array, got shape {rgb.shape} dtype {rgb.dtype}",
            code="invalid_colors",
        )
    if max_points < 1:
        raise InputError(f"max_points_per_tile must be ≥ 1, got {max_points}", code="invalid_parameter")
    if georef is not None and (len(georef) != 16 or not all(np.isfinite(georef))):
        raise InputError(
            "georef_transform must be 16 finite numbers (a column-major 4x4 matrix)", code="invalid_parameter"
        )


def _tileset_json(
    plan: TilePlan,
    lo: np.ndarray,
    hi: np.ndarray,
    content_lo: np.ndarray,
    content_hi: np.ndarray,
    pad: float,
    georef: list[float] | None,
) -> dict[str, Any]:
    tiles: list[dict[str, Any]] = []
    for t in range(plan.tiles):
        tile: dict[str, Any] = {
            "boundingVolume": {"box": aabb_box(lo[t], hi[t])},
            "geometricError": float(plan.geometric_error[t]),
            "content": {
                "uri": content_uri(int(plan.depth[t]), int(plan.key[t]), int(plan.chunk[t])),
                "boundingVolume": {"box": aabb_box(content_lo[t] - pad, content_hi[t] + pad)},
            },
        }
        tiles.append(tile)
        if t > 0:
            tiles[plan.parent[t]].setdefault("children", []).append(tile)
    root = tiles[0]
    root["refine"] = "ADD"
    if georef is not None:
        root["transform"] = [float(v) for v in georef]
    diagonal = float(np.linalg.norm(hi[0] - lo[0]))
    return {
        "asset": {"version": "1.1", "generator": generator_name()},
        "geometricError": max(diagonal, float(plan.geometric_error[0])),
        "root": root,
    }


def write_point_tileset(
    xyz_local: np.ndarray,
    rgb: np.ndarray | None,
    out_dir: Path,
    *,
    max_points_per_tile: int = 60_000,
    progress: Callable[[float], None] | None = None,
    georef_transform: list[float] | None = None,
) -> TilesetInfo:
    """Tile a point cloud into ``out_dir`` (created if missing; it must hold no tileset yet).

    xyz_local: (N,3) float32 (or float64) map-local metres, z up, finite, N ≥ 1.
    rgb: (N,3) uint8 colours or None.
    max_points_per_tile: no tile holds more points than this.
    progress: called with non-decreasing values in [0, 1], last with 1.0.
    georef_transform: 16 numbers, column-major 4x4 matrix placing the local frame in ECEF;
        written as the root ``transform``.
    Raises InputError for unusable input, ConflictError when out_dir already holds a tileset.
    """
    xyz = np.asarray(xyz_local)
    colours = None if rgb is None else np.asarray(rgb)
    _check_inputs(xyz, colours, max_points_per_tile, georef_transform)
    out_dir = Path(out_dir)
    if (out_dir / TILESET_FILE).exists() or (out_dir / "content").exists():
        raise ConflictError(
            f"{out_dir} already holds a tileset; write into a fresh directory", code="tileset_exists"
        )

    def report(value: float) -> None:
        if progress is not None:
            progress(min(1.0, max(0.0, value)))

    plan = plan_tiles(xyz, max_points_per_tile, progress=lambda f: report(0.4 * f))
    n_tiles = plan.tiles
    lo_all, hi_all = column_bounds(xyz)
    pad = BOX_PAD_M + tol.zero * float(max(np.abs(lo_all).max(), np.abs(hi_all).max()))
    for d in np.unique(plan.depth):
        (out_dir / "content" / str(int(d))).mkdir(parents=True, exist_ok=True)

    content_lo = np.zeros((n_tiles, 3))
    content_hi = np.zeros((n_tiles, 3))

    def write_tile(t: int) -> int:
        idx = plan.members[plan.offsets[t] : plan.offsets[t + 1]]
        pts = np.take(xyz, idx, axis=0).astype(np.float64)
        content_lo[t], content_hi[t] = column_bounds(pts)
        data = points_glb(local_to_gltf(pts), None if colours is None else np.take(colours, idx, axis=0))
        path = out_dir / content_uri(int(plan.depth[t]), int(plan.key[t]), int(plan.chunk[t]))
        path.write_bytes(data)
        return len(data)

    total = 0
    with ThreadPoolExecutor(max_workers=2) as pool:
        for done, size in enumerate(pool.map(write_tile, range(n_tiles)), start=1):
            total += size
            report(0.4 + 0.58 * done / n_tiles)

    lo, hi = tile_bounds(content_lo, content_hi, plan.parent, plan.depth, pad)
    doc = _tileset_json(plan, lo, hi, content_lo, content_hi, pad, georef_transform)
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    tileset_path = out_dir / TILESET_FILE
    tmp = out_dir / (TILESET_FILE + ".part")
    tmp.write_bytes(text)
    os.replace(tmp, tileset_path)
    report(1.0)
    return TilesetInfo(
        tiles=n_tiles,
        points=int(xyz.shape[0]),
        bytes=total + len(text),
        depth=int(plan.depth.max()),
        tileset_path=tileset_path,
    )


# ----------------------------------------------------------------------------------------------
# out of core: one octree per block of points (an XY tile of the map), stitched under one root


@dataclass(frozen=True)
class BlockInfo:
    """What :func:`write_point_block` wrote: the block's root tile (a subtree of the tileset JSON, URIs
    relative to the tileset's folder), its box corners, tiles, points, GLB bytes and depth."""

    root: dict[str, Any]
    lo: list[float]
    hi: list[float]
    tiles: int
    points: int
    bytes: int
    depth: int


def block_prefix(block: int) -> str:
    """The content folder of block ``block``'s GLBs, relative to the tileset's folder."""
    return f"content/b{block}"


def write_point_block(xyz_local: np.ndarray, rgb: np.ndarray | None, out_dir: Path, block: int, pad: float, *,
                      max_points_per_tile: int = 60_000, threads: int = 2) -> BlockInfo:
    """Write one block's points as an octree of GLB tiles under ``out_dir/content/b<block>/`` (the same
    tiling as :func:`write_point_tileset`, see tiles/octree.py) and return its root tile.

    xyz_local: (M, 3) map-local metres of the block's points, M ≥ 1; rgb: (M, 3) uint8 or None.
    pad: the box padding of the whole map (``BOX_PAD_M + tol.zero * max |coordinate|`` of the map), so
    every block pads as the whole tileset does. Memory: the block's points only."""
    xyz = np.asarray(xyz_local)
    colours = None if rgb is None else np.asarray(rgb)
    _check_inputs(xyz, colours, max_points_per_tile, None)
    out_dir = Path(out_dir)
    plan = plan_tiles(xyz, max_points_per_tile)
    prefix = block_prefix(block)
    for d in np.unique(plan.depth):
        (out_dir / prefix / str(int(d))).mkdir(parents=True, exist_ok=True)
    content_lo = np.zeros((plan.tiles, 3))
    content_hi = np.zeros((plan.tiles, 3))

    def write_tile(t: int) -> int:
        idx = plan.members[plan.offsets[t] : plan.offsets[t + 1]]
        pts = np.take(xyz, idx, axis=0).astype(np.float64)
        content_lo[t], content_hi[t] = column_bounds(pts)
        data = points_glb(local_to_gltf(pts), None if colours is None else np.take(colours, idx, axis=0))
        (out_dir / prefix / content_uri(int(plan.depth[t]), int(plan.key[t]), int(plan.chunk[t]))[len("content/"):]
         ).write_bytes(data)
        return len(data)

    with ThreadPoolExecutor(max_workers=threads) as pool:
        total = sum(pool.map(write_tile, range(plan.tiles)))
    lo, hi = tile_bounds(content_lo, content_hi, plan.parent, plan.depth, pad)
    doc = _tileset_json(plan, lo, hi, content_lo, content_hi, pad, None)
    root = doc["root"]
    root.pop("refine", None)

    def relink(tile: dict[str, Any]) -> None:
        tile["content"]["uri"] = prefix + tile["content"]["uri"][len("content"):]
        for child in tile.get("children", ()):
            relink(child)

    relink(root)
    return BlockInfo(root=root, lo=[float(v) for v in lo[0]], hi=[float(v) for v in hi[0]], tiles=plan.tiles,
                     points=int(xyz.shape[0]), bytes=total, depth=int(plan.depth.max()))


def write_block_tileset(out_dir: Path, blocks: list[BlockInfo], pad: float, *,
                        georef_transform: list[float] | None = None) -> TilesetInfo:
    """Write ``out_dir/tileset.json`` over blocks written by :func:`write_point_block`: a root without
    content (its box holds every block's, padded by ``pad``; ``refine: "ADD"``) whose children are the
    blocks' roots, in the order given. Raises InputError for no blocks."""
    if not blocks:
        raise InputError("the point cloud is empty: nothing to tile", code="empty_point_cloud")
    out_dir = Path(out_dir)
    lo = np.min([b.lo for b in blocks], axis=0) - pad
    hi = np.max([b.hi for b in blocks], axis=0) + pad
    diagonal = float(np.linalg.norm(hi - lo))
    child_error = max(float(b.root["geometricError"]) for b in blocks)
    root: dict[str, Any] = {"boundingVolume": {"box": aabb_box(lo, hi)},
                            "geometricError": max(diagonal, child_error), "refine": "ADD",
                            "children": [b.root for b in blocks]}
    if georef_transform is not None:
        root["transform"] = [float(v) for v in georef_transform]
    doc = {"asset": {"version": "1.1", "generator": generator_name()},
           "geometricError": max(diagonal, child_error), "root": root}
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    tileset_path = out_dir / TILESET_FILE
    tmp = out_dir / (TILESET_FILE + ".part")
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp.write_bytes(text)
    os.replace(tmp, tileset_path)
    return TilesetInfo(tiles=sum(b.tiles for b in blocks), points=sum(b.points for b in blocks),
                       bytes=sum(b.bytes for b in blocks) + len(text), depth=1 + max(b.depth for b in blocks),
                       tileset_path=tileset_path)


def map_pad(bounds_min: tuple[float, ...], bounds_max: tuple[float, ...]) -> float:
    """The box padding :func:`write_point_tileset` uses for points within these bounds."""
    return BOX_PAD_M + tol.zero * float(max(np.abs(bounds_min).max(), np.abs(bounds_max).max()))
