"""The map pipeline: a prepared cloud on disk becomes the map's artefacts.

Stages: ``planes`` (planar features) → ``meshes`` (three LODs per feature, and the residual
non-planar points as convex pieces) → ``tiles`` (the OGC 3D Tiles 1.1 tileset: planar meshes
refining coarse → medium → fine, and the point cloud as an external tileset beside them).
Layout of a map directory (its names: tiles/layout.py)::

    cloud/xyz.npy         (N, 3) float32 map-local metres
    cloud/rgb.npy         (N, 3) uint8, when the upload had colour
    cloud/meta.json       origin, unit scale, units, bounds, counts, georef (where the map lies, if known)
    planes/planes.json    {"planes": [PlanePublic...]} (schemas/planes.py)
    planes/labels.npy     (N,) int32 plane id of each point, -1 on no plane
    tiles/                the tileset (tileset.json, mesh content, points/tileset.json + content)
    meshes/meshes.npz     every feature's mesh at each LOD (:func:`save_meshes`)
    nav/                  navigation cells, PVS, per-cell LOD (workers/navmap.py)
    navtiles/             cell and delta GLBs with their index (workers/celltiles.py, tiles/cells.py)

Every stage writes into a ``*.partial`` directory and renames it when complete, so a crash or a
cancellation never leaves a half-written artefact under its final name.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.cells import LOD_LEVELS
from schemas.planes import PlanePublic, PlanesPublic
from tiles.layout import CLOUD_META, MESHES_FILE, PLANES_FILE, POINTS_DIR, MapLayout
from tiles.layout import partial as partial_of
from tiles.mesh_tileset import write_map_tileset
from tiles.tileset import write_point_tileset
from workers.base import Progress, no_progress, scaled
from workers.executor import default_executor
from workers.geo import Georef, tileset_transform
from workers.ingest import LocalCloud
from workers.meshes import plane_meshes, residual_meshes, storage_report
from workers.planes import PlaneParams, PlaneSet, extract_planes

STAGES = ("planes", "meshes", "tiles")
#: set to 1 to build every map tile by tile (:attr:`BuildParams.tiled`)
TILED_ENV = "NAVTILES_TILED"
#: share of a build's time each stage takes (measured on the demo city), for overall progress
STAGE_WEIGHTS = {"planes": 0.5, "meshes": 0.25, "tiles": 0.25}
#: the navigation stages, run by :func:`build_nav_stage` after :func:`build_map` (a job of their own)
NAV_STAGES = ("cells", "pvs", "content")
NAV_STAGE_WEIGHTS = {"cells": 0.02, "pvs": 0.9, "content": 0.08}


def _weighted(stages: tuple[str, ...], weights: dict[str, float], stage: str, fraction: float) -> float | None:
    """Share of the work done when ``stage`` (one of ``stages``, in order) is ``fraction`` done; None if unknown."""
    done = 0.0
    for name in stages:
        if name == stage:
            return min(1.0, done + weights[name] * min(max(fraction, 0.0), 1.0))
        done += weights[name]
    return None


def overall_progress(stage: str, fraction: float) -> float:
    """Progress of the whole build when ``stage`` is ``fraction`` done."""
    p = _weighted(STAGES, STAGE_WEIGHTS, stage, fraction)
    return 0.0 if p is None else p


@dataclass(frozen=True)
class CloudMeta:
    origin: tuple[float, float, float]
    unit_scale: float
    units: str
    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    points: int
    dropped: int
    source_format: str
    has_rgb: bool
    #: workers.geo.Georef.to_json() of a georeferenced map, else None
    georef: dict | None = None


@dataclass(frozen=True)
class BuildParams:
    """What a build may be told about its input. ``sigma_m``: the sensor's noise along normals.
    ``nav_params``: the navigation stages' parameters; ``processes``: worker processes of the PVS
    stage (when no Dask scheduler is set). ``tiled``: True builds tile by tile (workers/tiled), False in
    memory, None (default) tile by tile above ``tiled_points`` points or when ``NAVTILES_TILED=1``;
    ``tile_params``: the tiling (workers.tiled.TileParams; None: its defaults)."""

    sigma_m: float = 0.05
    nav_params: Any = None  # workers.navmap.NavParams; None: its defaults
    processes: int = 2
    tiled: bool | None = None
    tiled_points: int = 20_000_000
    tile_params: Any = None

    def use_tiled(self, points: int) -> bool:
        """Whether a cloud of ``points`` points is built tile by tile."""
        if self.tiled is not None:
            return bool(self.tiled)
        return os.environ.get(TILED_ENV, "").strip() in ("1", "true", "yes") or points > self.tiled_points


@dataclass(frozen=True)
class BuildResult:
    tiles: int
    tileset_bytes: int
    points: int
    planes: int
    points_on_planes: int
    faces: dict[str, int]
    storage: dict
    timings: dict[str, float]


def save_cloud(cloud: LocalCloud, map_dir: Path) -> CloudMeta:
    """Write a prepared cloud into ``map_dir/cloud`` (atomically: written aside, then renamed)."""
    final = MapLayout(map_dir).cloud
    partial = partial_of(final)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    np.save(partial / "xyz.npy", np.ascontiguousarray(cloud.xyz, dtype=np.float32))
    if cloud.rgb is not None:
        np.save(partial / "rgb.npy", np.ascontiguousarray(cloud.rgb, dtype=np.uint8))
    meta = CloudMeta(
        origin=tuple(float(v) for v in cloud.origin),  # type: ignore[arg-type]
        unit_scale=float(cloud.unit_scale),
        units=cloud.units,
        bounds_min=tuple(float(v) for v in cloud.bounds_min),  # type: ignore[arg-type]
        bounds_max=tuple(float(v) for v in cloud.bounds_max),  # type: ignore[arg-type]
        points=int(len(cloud.xyz)),
        dropped=int(cloud.dropped),
        source_format=cloud.source_format,
        has_rgb=cloud.rgb is not None,
        georef=cloud.georef.to_json() if cloud.georef is not None else None,
    )
    (partial / CLOUD_META).write_text(json.dumps(asdict(meta), indent=1))
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    return meta


def load_cloud(map_dir: Path) -> tuple[np.ndarray, np.ndarray | None, CloudMeta]:
    """(xyz (N,3) float32, rgb (N,3) uint8 or None, meta) of a saved cloud."""
    layout = MapLayout(map_dir)
    d = layout.cloud
    meta_raw = json.loads(layout.cloud_meta.read_text())
    fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in meta_raw.items()}
    meta = CloudMeta(**fields)
    xyz = np.load(d / "xyz.npy", mmap_mode="r")
    rgb = np.load(d / "rgb.npy", mmap_mode="r") if meta.has_rgb else None
    return xyz, rgb, meta


def plane_public(plane) -> PlanePublic:
    return PlanePublic(
        id=int(plane.id), normal=[float(v) for v in plane.normal], offset=float(plane.offset),
        inliers=int(plane.inliers), area=float(plane.area), rms=float(plane.rms),
        boundary=np.asarray(plane.boundary, dtype=float).round(4).tolist(),
        holes=[np.asarray(h, dtype=float).round(4).tolist() for h in plane.holes],
    )


def save_planes(planes: PlaneSet, map_dir: Path) -> None:
    final = MapLayout(map_dir).planes
    partial = partial_of(final)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    doc = PlanesPublic(planes=[plane_public(p) for p in planes.planes])
    (partial / PLANES_FILE).write_text(doc.model_dump_json())
    np.save(partial / "labels.npy", planes.labels.astype(np.int32))
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)


def load_planes(map_dir: Path) -> PlanesPublic:
    return PlanesPublic.model_validate_json(MapLayout(map_dir).planes_file.read_text())


def root_transform(meta: CloudMeta) -> list[float] | None:
    """The tileset root's ``transform`` of a georeferenced map (local metres → ECEF, fitted over its
    bounds: :meth:`workers.geo.Georef.ecef_transform`), None for any other map. Set once at the root,
    it carries over to the points' external tileset, whose root has none."""
    if meta.georef is None:
        return None
    matrix, _residual = Georef.from_json(meta.georef).ecef_transform(meta.bounds_min, meta.bounds_max)
    return tileset_transform(matrix)


def build_map(map_dir: Path, progress: Progress = no_progress, params: BuildParams = BuildParams()) -> BuildResult:
    """Run every stage on the cloud saved in ``map_dir``; raises what a stage raises (partials removed).
    Tile by tile (workers/tiled) when ``params.use_tiled`` says so: same artefacts, bounded memory."""
    xyz, rgb, meta = load_cloud(map_dir)
    if params.use_tiled(meta.points):
        from workers.tiled import build_map_tiled

        del xyz, rgb
        return build_map_tiled(map_dir, progress, params, params.tile_params)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    progress("planes", 0.0)
    planes = extract_planes(np.asarray(xyz), PlaneParams(sigma_m=params.sigma_m), progress=scaled(progress, "planes", 0.0, 0.95))
    save_planes(planes, map_dir)
    progress("planes", 1.0)
    timings["planes"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("meshes", 0.0)
    meshes = plane_meshes(planes.planes)
    progress("meshes", 0.7)
    residual = residual_meshes(np.asarray(xyz)[planes.labels < 0])
    progress("meshes", 1.0)
    timings["meshes"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("tiles", 0.0)
    final = MapLayout(map_dir).tiles
    partial = partial_of(final)
    shutil.rmtree(partial, ignore_errors=True)
    try:
        points_info = write_point_tileset(
            np.asarray(xyz), None if rgb is None else np.asarray(rgb), partial / POINTS_DIR,
            progress=scaled(progress, "tiles", 0.0, 0.7),
        )
        map_info = write_map_tileset(partial, meshes, point_tileset_dir=partial / POINTS_DIR, residual=residual.pieces,
                                     progress=scaled(progress, "tiles", 0.7, 0.99),
                                     georef_transform=root_transform(meta))
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    progress("tiles", 1.0)
    timings["tiles"] = time.perf_counter() - t0
    save_meshes(meshes, residual.pieces, map_dir)
    cloud_bytes = int(np.asarray(xyz).nbytes + (0 if rgb is None else np.asarray(rgb).nbytes))
    storage = storage_report(meta.points, cloud_bytes, meshes, residual)
    return BuildResult(
        tiles=points_info.tiles + map_info.tiles, tileset_bytes=points_info.bytes + map_info.bytes,
        points=points_info.points, planes=len(planes.planes),
        points_on_planes=int((planes.labels >= 0).sum()),
        faces={lod: storage["lods"][lod]["faces"] for lod in LOD_LEVELS},
        storage=storage, timings={k: round(v, 3) for k, v in timings.items()},
    )


def nav_progress(stage: str, fraction: float) -> float:
    """Progress of the navigation stages when ``stage`` is ``fraction`` done."""
    p = _weighted(NAV_STAGES, NAV_STAGE_WEIGHTS, stage, fraction)
    return min(1.0, sum(NAV_STAGE_WEIGHTS.values())) if p is None else p


def build_nav_stage(map_dir: Path, progress: Progress = no_progress, params: BuildParams = BuildParams()) -> dict:
    """The navigation stages on a built map: cells, PVS and LOD (see workers/navmap.py) written to
    ``map_dir/nav``, then ``content``, every cell GLB and every neighbour delta GLB (workers/celltiles.py)
    written to ``map_dir/navtiles``, and the cells described in ``tiles/tileset.json`` (3D Tiles 1.1
    metadata). Returns their report (cells, triangles, rays, kinds,
    mean_pvs_faces, content totals, timings_s)."""
    from workers.celltiles import build_cell_tiles, content_store, nav_triangles
    from workers.navmap import NavParams, build_nav, save_nav

    xyz, _rgb, _meta = load_cloud(map_dir)
    nav_params = params.nav_params or NavParams()
    piece_m = nav_params.content.piece_m
    sources: dict | None = {} if piece_m > 0 else None
    meshes = content_store(load_meshes(map_dir), piece_m, sources)
    tri, feature, item, face = nav_triangles(meshes, sources)
    with default_executor(params.processes) as ex:
        nav = build_nav(tri, feature, np.asarray(xyz), nav_params, ex, progress, item=item, face=face)
        save_nav(nav, map_dir, pieces=meshes if piece_m > 0 else None)
        t0 = time.perf_counter()
        progress("content", 0.0)
        content = build_cell_tiles(map_dir, nav, meshes, progress=lambda f: progress("content", f), executor=ex,
                                   quantize=nav_params.content.quantize)
        progress("content", 1.0)
        content_s = time.perf_counter() - t0
    return {"cells": len(nav.cells), "triangles": int(len(tri)), "rays": nav.stats["rays"],
            "kinds": {k: sum(c.kind == k for c in nav.cells) for k in ("ground", "aerial")},
            "mean_pvs_faces": round(float(np.diff(nav.pvs_offsets).mean()), 1) if nav.cells else 0.0,
            "content": content,
            "timings_s": {"cells": nav.stats["cells_s"], "pvs": nav.stats["pvs_s"], "lod": nav.stats["lod_s"],
                          "content": round(content_s, 3)}}


def triangles_of(meshes: dict[int, tuple[np.ndarray, np.ndarray]], dtype: type = np.int32
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) float64 triangles and (T,) feature ids (``dtype``, int32 by default) of ``{feature:
    (vertices, faces)}``, feature by feature in the order of the mapping (faces in their mesh order)."""
    tris = [np.asarray(v, np.float64)[np.asarray(f)] for v, f in meshes.values()]
    feats: list[np.ndarray] = [np.full(len(f), fid, dtype=dtype) for fid, (_v, f) in meshes.items()]
    if not tris:
        return np.zeros((0, 3, 3)), np.zeros(0, dtype)
    return np.concatenate(tris), np.concatenate(feats)


#: beside the meshes: every feature's geometric errors per LOD (:func:`save_meshes`)
MESH_ERRORS = "errors.json"


def save_meshes(meshes: dict, residual_pieces: list, map_dir: Path, residual_ids: list[int] | None = None) -> None:
    """Every feature's mesh at each LOD in ``map_dir/meshes/meshes.npz`` (features as in workers.navmap:
    plane ids, ``-1 - i`` for residual piece i, or ``residual_ids[i]`` when given: a map version's
    pieces keep their ids, workers/mapupdate/build.py). Per LOD: ``{lod}_feature`` (M,), ``{lod}_voff`` and
    ``{lod}_foff`` (M + 1,) offsets into ``{lod}_vertices`` (float32) and ``{lod}_faces`` (int32, local).
    Beside it, ``errors.json`` (:data:`MESH_ERRORS`): per feature and LOD its geometric errors
    ``[hausdorff_m, outline_error_m, tolerance_m]`` (what a tileset needs besides the arrays, so a later
    version of the map need not mesh its kept features again to know them)."""
    arrays: dict[str, Any] = {}  # np.savez(**arrays): numpy types its keyword allow_pickle as bool
    rids = [-1 - i for i in range(len(residual_pieces))] if residual_ids is None else [int(r) for r in residual_ids]
    items = [(fid, meshes[fid]) for fid in sorted(meshes)] + list(zip(rids, residual_pieces, strict=True))
    for lod in LOD_LEVELS:
        ms = [(fid, lods[lod]) for fid, lods in items if lod in lods]
        arrays[f"{lod}_feature"] = np.array([fid for fid, _ in ms], dtype=np.int32)
        arrays[f"{lod}_voff"] = np.concatenate([[0], np.cumsum([len(m.vertices) for _, m in ms])]).astype(np.int64)
        arrays[f"{lod}_foff"] = np.concatenate([[0], np.cumsum([len(m.faces) for _, m in ms])]).astype(np.int64)
        arrays[f"{lod}_vertices"] = (np.concatenate([m.vertices for _, m in ms]) if ms else np.zeros((0, 3))).astype(np.float32)
        arrays[f"{lod}_faces"] = (np.concatenate([m.faces for _, m in ms]) if ms else np.zeros((0, 3))).astype(np.int32)
    final = MapLayout(map_dir).meshes
    partial = partial_of(final)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    np.savez(partial / MESHES_FILE, **arrays)
    errors = {str(fid): {lod: [float(m.hausdorff_m), float(m.outline_error_m), float(getattr(m, "tolerance_m", 0.0))]
                         for lod, m in lods.items()} for fid, lods in sorted(items, key=lambda t: t[0])}
    (partial / MESH_ERRORS).write_text(json.dumps({"features": errors}))
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)


def load_meshes(map_dir: Path) -> dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """``{lod: {feature: (vertices (V, 3) float32, faces (F, 3) int32)}}`` from :func:`save_meshes`."""
    out: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    with np.load(MapLayout(map_dir).meshes_file) as z:
        for lod in LOD_LEVELS:
            feat, voff, foff = z[f"{lod}_feature"], z[f"{lod}_voff"], z[f"{lod}_foff"]
            v, f = z[f"{lod}_vertices"], z[f"{lod}_faces"]
            out[lod] = {int(fid): (v[voff[i]:voff[i + 1]], f[foff[i]:foff[i + 1]]) for i, fid in enumerate(feat)}
    return out
