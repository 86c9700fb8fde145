"""The map's OGC 3D Tiles 1.1 tileset: planar meshes refined by distance, plus the point cloud.

Layout of ``out_dir``::

    tileset.json                    written last, so its presence means the tileset is complete
    mesh/coarse/<i>.glb             coarse LOD of the features of one region
    mesh/medium/<i>.glb             medium LOD, a sub-region of a coarse tile
    mesh/fine/<i>.glb               fine LOD, a sub-region of a medium tile
    points/...                      (optional, written by tiles/tileset.py) the point tileset

Tree (see docs/meshes.md)::

    root (refine ADD; box of everything)                     only when a point tileset is given
    ├── mesh root (no content, refine REPLACE)
    │   └── coarse tiles (REPLACE) ── medium tiles (REPLACE) ── fine tiles (leaves, error 0)
    └── {"content": {"uri": "points/tileset.json"}}          the point tileset, as an external tileset

Each feature sits in the tile whose square (a quadtree cell in xy) holds its anchor, the area-weighted
centroid of its fine mesh, at every level; a medium tile's square is a quadtree descendant of its
coarse tile's square, and a fine tile's of its medium tile's. So the children of a tile hold exactly
its features at the next finer LOD, and REPLACE refinement never loses or duplicates a feature.
A tile's ``geometricError`` is the largest Hausdorff distance to the fine surface of the meshes it
holds (and at least its children's); fine tiles have 0.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from schemas.cells import LOD_LEVELS, LodLevel
from schemas.errors import ConflictError, InputError
from tiles.glb import generator_name
from tiles.layout import TILESET_FILE
from tiles.meshes import MeshLike, mesh_glb
from tiles.tileset import aabb_box
from tiles.tolerance import tol

#: the order of refinement: coarse tiles refine to medium, medium to fine
LEVELS_COARSE_FIRST: tuple[LodLevel, ...] = LOD_LEVELS[::-1]
_MAX_DEPTH = 24


class LodMesh(MeshLike, Protocol):
    """What the tileset reads of a mesh: what :func:`mesh_glb` reads and its Hausdorff distance."""

    @property
    def hausdorff_m(self) -> float: ...


@dataclass(frozen=True)
class MeshTilingParams:
    """Tile sizes per level (coarse, medium, fine): a tile's square is split into four while it is
    wider than ``max_side_m`` or its meshes have more than ``max_faces`` faces, unless it holds a
    single feature. ``double_sided``: materials render both faces; a wall is seen from either side
    whichever way its normal points (extraction fixes a vertical plane's normal sign, not its outside)."""

    max_side_m: tuple[float, float, float] = (400.0, 100.0, 25.0)
    max_faces: tuple[int, int, int] = (200_000, 100_000, 50_000)
    double_sided: bool = True


@dataclass(frozen=True)
class MapTilesetInfo:
    """What :func:`write_map_tileset` wrote. ``bytes``: tileset.json plus every mesh GLB (the point
    tileset is not counted). ``lod_*``: per level, tiles, GLB bytes and faces."""

    tileset_path: Path
    features: int
    tiles: int
    bytes: int
    lod_tiles: dict[str, int] = field(default_factory=dict)
    lod_bytes: dict[str, int] = field(default_factory=dict)
    lod_faces: dict[str, int] = field(default_factory=dict)
    points_uri: str | None = None


@dataclass
class _Tile:
    level: int
    square: tuple[float, float, float]  # x0, y0, side
    items: np.ndarray  # indices into the item list
    children: list[_Tile] = field(default_factory=list)
    uri: str = ""
    lo: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hi: np.ndarray = field(default_factory=lambda: np.zeros(3))
    error: float = 0.0


def _anchor(mesh: LodMesh) -> np.ndarray:
    """Area-weighted centroid (3,) of a mesh (vertex mean if it has no area)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    w = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if w.sum() <= 0:
        return v.mean(axis=0)
    return ((a + b + c) / 3.0 * w[:, None]).sum(axis=0) / w.sum()


def _split(items: np.ndarray, square: tuple[float, float, float], anchors: np.ndarray, faces: np.ndarray,
           max_side: float, max_faces: int, depth: int = 0) -> list[tuple[tuple[float, float, float], np.ndarray]]:
    """Quadtree leaves (square, items) of ``square``: split while too wide or too heavy (see
    :class:`MeshTilingParams`); empty quadrants are left out."""
    x0, y0, side = square
    if len(items) == 0:
        return []
    if len(items) == 1 or depth >= _MAX_DEPTH or (side <= max_side and faces[items].sum() <= max_faces):
        return [(square, items)]
    half = side / 2.0
    qx = anchors[items, 0] >= x0 + half
    qy = anchors[items, 1] >= y0 + half
    out = []
    for ix in (False, True):
        for iy in (False, True):
            sub = items[(qx == ix) & (qy == iy)]
            out += _split(sub, (x0 + half * ix, y0 + half * iy, half), anchors, faces, max_side, max_faces, depth + 1)
    return out


def _plan(anchors: np.ndarray, faces: np.ndarray, params: MeshTilingParams) -> list[_Tile]:
    """Coarse tiles with their medium children with their fine children. faces: (items, 3) per level."""
    lo = anchors[:, :2].min(axis=0)
    side = max(float((anchors[:, :2].max(axis=0) - lo).max()) * (1 + tol.rel), 1.0)
    root = (float(lo[0]), float(lo[1]), side)

    def level(items: np.ndarray, square: tuple[float, float, float], k: int) -> list[_Tile]:
        tiles = []
        for sq, idx in _split(items, square, anchors, faces[:, k], params.max_side_m[k], params.max_faces[k]):
            tile = _Tile(level=k, square=sq, items=idx)
            if k + 1 < len(LEVELS_COARSE_FIRST):
                tile.children = level(idx, sq, k + 1)
            tiles.append(tile)
        return tiles

    return level(np.arange(len(anchors)), root, 0)


def _walk(tiles: list[_Tile]) -> list[_Tile]:
    out = []
    for t in tiles:
        out.append(t)
        out += _walk(t.children)
    return out


def _check(items: Sequence[Mapping[str, LodMesh]], params: MeshTilingParams) -> None:
    if len(params.max_side_m) != 3 or len(params.max_faces) != 3 or min(params.max_side_m) <= 0 \
            or min(params.max_faces) < 1:
        raise InputError("max_side_m and max_faces need three positive values (coarse, medium, fine)",
                         code="invalid_parameter")
    for m in items:
        missing = [lod for lod in LEVELS_COARSE_FIRST if lod not in m]
        if missing:
            raise InputError(f"a feature lacks the LODs {missing}; every feature needs fine, medium and coarse",
                             code="invalid_meshes")


def _points_child(out_dir: Path, point_tileset_dir: Path) -> tuple[dict[str, Any], np.ndarray, np.ndarray, str]:
    """The tile referencing the point tileset, its box corners (lo, hi) and the URI."""
    path = Path(point_tileset_dir) / TILESET_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read the point tileset {path}: {exc}", code="invalid_point_tileset") from exc
    root = doc.get("root", {})
    if "transform" in root:
        raise InputError("the point tileset's root has a transform; write it without georef_transform and "
                         "give the transform to write_map_tileset instead", code="invalid_point_tileset")
    box = root.get("boundingVolume", {}).get("box")
    if not (isinstance(box, list) and len(box) == 12):
        raise InputError("the point tileset's root needs a box bounding volume", code="invalid_point_tileset")
    b = np.asarray(box, dtype=np.float64)
    reach = np.abs(b[3:].reshape(3, 3)).sum(axis=0)
    uri = Path(os.path.relpath(path, out_dir)).as_posix()
    tile = {"boundingVolume": {"box": [float(x) for x in box]},
            "geometricError": float(doc.get("geometricError", root.get("geometricError", 0.0))),
            "content": {"uri": uri}}
    return tile, b[:3] - reach, b[:3] + reach, uri


def write_map_tileset(
    out_dir: Path,
    meshes_by_feature: Mapping[int, Mapping[str, LodMesh]],
    *,
    point_tileset_dir: Path | None = None,
    residual: Sequence[Mapping[str, LodMesh]] | None = None,
    progress: Callable[[float], None] | None = None,
    georef_transform: list[float] | None = None,
    params: MeshTilingParams = MeshTilingParams(),
) -> MapTilesetInfo:
    """Write the map tileset into ``out_dir`` (see the module doc).

    meshes_by_feature: ``{feature id: {"fine"|"medium"|"coarse": mesh}}`` (``workers.meshes.plane_meshes``).
    point_tileset_dir: a folder holding a point tileset (tileset.json), referenced as the root's
        second child (refine ADD), by a URI relative to ``out_dir``.
    residual: non-planar pieces, each ``{lod: mesh}`` (``workers.meshes.residual_meshes(...).pieces``),
        tiled like features.
    progress: called with non-decreasing values in [0, 1], last with 1.0.
    georef_transform: 16 numbers (column-major 4x4) placing the local frame in ECEF: the root transform.
    Raises InputError for unusable input, ConflictError when ``out_dir`` already holds a map tileset.
    """
    out_dir = Path(out_dir)
    items: list[Mapping[str, LodMesh]] = [meshes_by_feature[k] for k in sorted(meshes_by_feature)]
    items += list(residual or [])
    _check(items, params)
    if not items and point_tileset_dir is None:
        raise InputError("nothing to tile: no meshes and no point tileset", code="empty_tileset")
    if georef_transform is not None and (len(georef_transform) != 16 or not np.all(np.isfinite(georef_transform))):
        raise InputError("georef_transform must be 16 finite numbers (a column-major 4x4 matrix)",
                         code="invalid_parameter")
    if (out_dir / TILESET_FILE).exists() or (out_dir / "mesh").exists():
        raise ConflictError(f"{out_dir} already holds a map tileset; write into a fresh directory",
                            code="tileset_exists")

    def report(value: float) -> None:
        if progress is not None:
            progress(min(1.0, max(0.0, value)))

    points = _points_child(out_dir, point_tileset_dir) if point_tileset_dir is not None else None
    out_dir.mkdir(parents=True, exist_ok=True)
    tiles: list[_Tile] = []
    if items:
        anchors = np.array([_anchor(m["fine"]) for m in items])
        faces = np.array([[len(m[lod].faces) for lod in LEVELS_COARSE_FIRST] for m in items])
        tiles = _walk(_plan(anchors, faces, params))
    counters = dict.fromkeys(LEVELS_COARSE_FIRST, 0)
    for t in tiles:
        lod = LEVELS_COARSE_FIRST[t.level]
        t.uri = f"mesh/{lod}/{counters[lod]}.glb"
        counters[lod] += 1
    for lod in LEVELS_COARSE_FIRST:
        if counters[lod]:
            (out_dir / "mesh" / lod).mkdir(parents=True, exist_ok=True)
    pad = tol.box_pad

    def write(t: _Tile) -> tuple[int, int]:
        lod = LEVELS_COARSE_FIRST[t.level]
        meshes = [items[i][lod] for i in t.items]
        verts = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
        t.lo, t.hi = verts.min(axis=0), verts.max(axis=0)
        pad_here = pad + tol.zero * float(np.abs(verts).max())
        t.lo, t.hi = t.lo - pad_here, t.hi + pad_here
        t.error = 0.0 if lod == "fine" else max(float(m.hausdorff_m) for m in meshes)
        data = mesh_glb(meshes, center=(t.lo + t.hi) * 0.5, double_sided=params.double_sided)
        (out_dir / t.uri).write_bytes(data)
        return len(data), sum(len(m.faces) for m in meshes)

    lod_bytes: dict[str, int] = dict.fromkeys(LEVELS_COARSE_FIRST, 0)
    lod_faces: dict[str, int] = dict.fromkeys(LEVELS_COARSE_FIRST, 0)
    with ThreadPoolExecutor(max_workers=2) as pool:
        for done, (t, (size, nf)) in enumerate(zip(tiles, pool.map(write, tiles), strict=True), start=1):
            lod_bytes[LEVELS_COARSE_FIRST[t.level]] += size
            lod_faces[LEVELS_COARSE_FIRST[t.level]] += nf
            report(0.95 * done / len(tiles))

    def tile_json(t: _Tile) -> tuple[dict[str, Any], np.ndarray, np.ndarray, float]:
        """JSON of a tile and its subtree, with its box (lo, hi) and error."""
        lo, hi, error = t.lo.copy(), t.hi.copy(), t.error
        children = []
        for c in t.children:
            cj, clo, chi, cerr = tile_json(c)
            children.append(cj)
            lo, hi = np.minimum(lo, clo - pad), np.maximum(hi, chi + pad)
            error = max(error, cerr)
        doc: dict[str, Any] = {
            "boundingVolume": {"box": aabb_box(lo, hi)},
            "geometricError": error,
            "content": {"uri": t.uri, "boundingVolume": {"box": aabb_box(t.lo, t.hi)}},
        }
        if children:
            doc["refine"] = "REPLACE"
            doc["children"] = children
        return doc, lo, hi, error

    mesh_root: dict[str, Any] | None = None
    lo_all = np.full(3, np.inf)
    hi_all = np.full(3, -np.inf)
    if tiles:
        coarse = [t for t in tiles if t.level == 0]
        built = [tile_json(t) for t in coarse]
        for _, clo, chi, _ in built:
            lo_all, hi_all = np.minimum(lo_all, clo - pad), np.maximum(hi_all, chi + pad)
        diagonal = float(np.linalg.norm(hi_all - lo_all))
        mesh_root = {"boundingVolume": {"box": aabb_box(lo_all, hi_all)},
                     "geometricError": max([diagonal] + [b[3] for b in built]),
                     "refine": "REPLACE", "children": [b[0] for b in built]}
    if points is not None:
        ptile, plo, phi, uri = points
        lo_all, hi_all = np.minimum(lo_all, plo - pad), np.maximum(hi_all, phi + pad)
        diagonal = float(np.linalg.norm(hi_all - lo_all))
        kids = ([mesh_root] if mesh_root is not None else []) + [ptile]
        root = {"boundingVolume": {"box": aabb_box(lo_all, hi_all)},
                "geometricError": max([diagonal] + [k["geometricError"] for k in kids]),
                "refine": "ADD", "children": kids}
    else:
        assert mesh_root is not None
        root, uri = mesh_root, None
    if georef_transform is not None:
        root["transform"] = [float(v) for v in georef_transform]
    doc = {"asset": {"version": "1.1", "generator": generator_name()},
           "geometricError": root["geometricError"], "root": root}
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    tmp = out_dir / (TILESET_FILE + ".part")
    tmp.write_bytes(text)
    os.replace(tmp, out_dir / TILESET_FILE)
    report(1.0)
    return MapTilesetInfo(
        tileset_path=out_dir / TILESET_FILE, features=len(items), tiles=len(tiles),
        bytes=len(text) + sum(lod_bytes.values()), lod_tiles={k: counters[k] for k in LEVELS_COARSE_FIRST},
        lod_bytes=lod_bytes, lod_faces=lod_faces, points_uri=uri)
