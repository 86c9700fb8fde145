"""The map pipeline: a prepared cloud on disk becomes the map's artefacts (for now its point tileset).

Layout of a map directory::

    cloud/xyz.npy      (N, 3) float32 map-local metres
    cloud/rgb.npy      (N, 3) uint8, when the upload had colour
    cloud/meta.json    origin, unit scale, units, bounds, counts
    tiles/             the OGC 3D Tiles 1.1 tileset (tileset.json + content/)

Every stage writes into a ``*.partial`` directory and renames it when complete, so a crash or a
cancellation never leaves a half-written artefact under its final name.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tiles.tileset import write_point_tileset
from workers.base import Progress, no_progress, scaled
from workers.ingest import LocalCloud

STAGES = ("tiles",)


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
class BuildResult:
    tiles: int
    tileset_bytes: int
    points: int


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


def build_map(map_dir: Path, progress: Progress = no_progress) -> BuildResult:
    """Run every stage on the cloud saved in ``map_dir``; raises what a stage raises (partials removed)."""
    xyz, rgb, meta = load_cloud(map_dir)
    progress("tiles", 0.0)
    final = map_dir / "tiles"
    partial = map_dir / "tiles.partial"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        info = write_point_tileset(
            np.asarray(xyz), None if rgb is None else np.asarray(rgb), partial,
            progress=scaled(progress, "tiles", 0.0, 0.99),
        )
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    progress("tiles", 1.0)
    return BuildResult(tiles=info.tiles, tileset_bytes=info.bytes, points=info.points)
