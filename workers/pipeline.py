"""The map pipeline: a prepared cloud on disk becomes the map's artefacts.

Stages: ``planes`` (planar features) → ``meshes`` (three LODs per feature, and the residual
non-planar points as convex pieces) → ``tiles`` (the OGC 3D Tiles 1.1 tileset: planar meshes
refining coarse → medium → fine, and the point cloud as an external tileset beside them).
Layout of a map directory::

    cloud/xyz.npy         (N, 3) float32 map-local metres
    cloud/rgb.npy         (N, 3) uint8, when the upload had colour
    cloud/meta.json       origin, unit scale, units, bounds, counts
    planes/planes.json    {"planes": [PlanePublic...]} (schemas/planes.py)
    planes/labels.npy     (N,) int32 plane id of each point, -1 on no plane
    tiles/                the tileset (tileset.json, mesh content, points/tileset.json + content)

Every stage writes into a ``*.partial`` directory and renames it when complete, so a crash or a
cancellation never leaves a half-written artefact under its final name.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from schemas.planes import PlanePublic, PlanesPublic
from tiles.mesh_tileset import write_map_tileset
from tiles.tileset import write_point_tileset
from workers.base import Progress, no_progress, scaled
from workers.ingest import LocalCloud
from workers.meshes import plane_meshes, residual_meshes, storage_report
from workers.planes import PlaneParams, PlaneSet, extract_planes

STAGES = ("planes", "meshes", "tiles")
#: share of a build's time each stage takes (measured on the demo city), for overall progress
STAGE_WEIGHTS = {"planes": 0.5, "meshes": 0.25, "tiles": 0.25}


def overall_progress(stage: str, fraction: float) -> float:
    """Progress of the whole build when ``stage`` is ``fraction`` done."""
    done = 0.0
    for name in STAGES:
        if name == stage:
            return min(1.0, done + STAGE_WEIGHTS[name] * min(max(fraction, 0.0), 1.0))
        done += STAGE_WEIGHTS[name]
    return 0.0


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


@dataclass(frozen=True)
class BuildParams:
    """What a build may be told about its input. ``sigma_m``: the sensor's noise along normals."""

    sigma_m: float = 0.05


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
    final = map_dir / "cloud"
    partial = map_dir / "cloud.partial"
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
    )
    (partial / "meta.json").write_text(json.dumps(asdict(meta), indent=1))
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    return meta


def load_cloud(map_dir: Path) -> tuple[np.ndarray, np.ndarray | None, CloudMeta]:
    """(xyz (N,3) float32, rgb (N,3) uint8 or None, meta) of a saved cloud."""
    d = map_dir / "cloud"
    meta_raw = json.loads((d / "meta.json").read_text())
    meta = CloudMeta(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta_raw.items()})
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
    final = map_dir / "planes"
    partial = map_dir / "planes.partial"
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    doc = PlanesPublic(planes=[plane_public(p) for p in planes.planes])
    (partial / "planes.json").write_text(doc.model_dump_json())
    np.save(partial / "labels.npy", planes.labels.astype(np.int32))
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)


def load_planes(map_dir: Path) -> PlanesPublic:
    return PlanesPublic.model_validate_json((map_dir / "planes" / "planes.json").read_text())


def build_map(map_dir: Path, progress: Progress = no_progress, params: BuildParams = BuildParams()) -> BuildResult:
    """Run every stage on the cloud saved in ``map_dir``; raises what a stage raises (partials removed)."""
    xyz, rgb, meta = load_cloud(map_dir)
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
    final = map_dir / "tiles"
    partial = map_dir / "tiles.partial"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        points_info = write_point_tileset(
            np.asarray(xyz), None if rgb is None else np.asarray(rgb), partial / "points",
            progress=scaled(progress, "tiles", 0.0, 0.7),
        )
        map_info = write_map_tileset(partial, meshes, point_tileset_dir=partial / "points", residual=residual.pieces,
                                     progress=scaled(progress, "tiles", 0.7, 0.99))
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    progress("tiles", 1.0)
    timings["tiles"] = time.perf_counter() - t0
    cloud_bytes = int(np.asarray(xyz).nbytes + (0 if rgb is None else np.asarray(rgb).nbytes))
    storage = storage_report(meta.points, cloud_bytes, meshes, residual)
    return BuildResult(
        tiles=points_info.tiles + map_info.tiles, tileset_bytes=points_info.bytes + map_info.bytes,
        points=points_info.points, planes=len(planes.planes),
        points_on_planes=int((planes.labels >= 0).sum()),
        faces={lod: storage["lods"][lod]["faces"] for lod in ("fine", "medium", "coarse")},
        storage=storage, timings={k: round(v, 3) for k, v in timings.items()},
    )
