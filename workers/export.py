"""A built map's exports: its mesh at one LOD as GLB or OBJ, its tileset as a zip (tiles/export.py writes
the formats; this module reads the map directory: ``meshes/meshes.npz``, ``cloud/meta.json``, ``tiles/``).

The mesh is every feature's mesh at the LOD, planar features by id and then the residual (non-planar)
pieces (feature ``-1 - i``), as the map stored them: the meshes of the storage report's per-LOD GLB.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from schemas.cells import LOD_LEVELS
from schemas.errors import InputError
from tiles.export import Placement, check_frame, export_glb, obj_chunks, tileset_files, zip_chunks
from tiles.layout import MapLayout
from workers.base import Progress, no_progress
from workers.geo import Georef, load_georef

ExportFormat = Literal["glb", "obj", "zip"]
FORMATS: tuple[ExportFormat, ...] = get_args(ExportFormat)


@dataclass(frozen=True)
class StoredMesh:
    """One feature's mesh at one LOD as the map stored it: vertices (V, 3) float32 map-local metres,
    faces (F, 3) int32."""

    feature: int
    lod: str
    vertices: np.ndarray
    faces: np.ndarray


def check_lod(lod: str) -> None:
    if lod not in LOD_LEVELS:
        raise InputError(f"unknown lod {lod!r}; use one of {', '.join(LOD_LEVELS)}", code="unknown_lod",
                         details={"allowed": list(LOD_LEVELS)})


def map_meshes(map_dir: Path, lod: str) -> list[StoredMesh]:
    """Every mesh of the map at ``lod`` (see the module doc); InputError ``unknown_lod``."""
    from workers.pipeline import load_meshes

    check_lod(lod)
    stored = load_meshes(Path(map_dir))[lod]
    return [StoredMesh(feature=fid, lod=lod, vertices=v, faces=f) for fid, (v, f) in stored.items()]


def map_bounds(map_dir: Path) -> tuple[list[float], list[float]]:
    """The map's local bounds (min, max) as its ingest recorded them (``cloud/meta.json``)."""
    meta = json.loads(MapLayout(Path(map_dir)).cloud_meta.read_text())
    return [float(v) for v in meta["bounds_min"]], [float(v) for v in meta["bounds_max"]]


def placement_of(georef: Georef, bounds_min, bounds_max) -> Placement:
    """The :class:`tiles.export.Placement` of a georeferenced map over its bounds."""
    matrix, residual = georef.ecef_transform(bounds_min, bounds_max)
    origin = georef.local_to_crs([[0.0, 0.0, 0.0]])[0]
    return Placement(crs=georef.crs, crs_name=georef.name, origin_crs=tuple(float(v) for v in origin),  # type: ignore[arg-type]
                     origin_wgs84=georef.origin_wgs84(), ecef_from_local=matrix, fit_residual_m=residual)


def map_placement(map_dir: Path, georef: Georef | None) -> Placement | None:
    """The map's placement (None when ``georef`` is None)."""
    if georef is None:
        return None
    return placement_of(georef, *map_bounds(map_dir))


def mesh_glb_bytes(map_dir: Path, lod: str, frame: str, georef: Georef | None, *, name: str | None = None,
                   progress: Progress = no_progress) -> bytes:
    """The map's mesh at ``lod`` as one GLB in ``frame`` (tiles/export.py :func:`~tiles.export.export_glb`).

    name: the map's id or name, kept in ``asset.extras.map``.
    """
    check_lod(lod)
    placement = map_placement(map_dir, georef)
    check_frame(frame, placement)
    progress("load", 0.0)
    meshes = map_meshes(map_dir, lod)
    progress("glb", 0.3)
    extras = {"lod": lod, **({"map": name} if name else {})}
    data = export_glb(meshes, frame=frame, placement=placement, extras=extras)
    progress("glb", 1.0)
    return data


def mesh_obj_chunks(map_dir: Path, lod: str, georef: Georef | None, *, name: str | None = None,
                    progress: Progress = no_progress) -> Iterator[str]:
    """The map's mesh at ``lod`` as OBJ text, chunk by chunk (one per feature after the header)."""
    check_lod(lod)
    placement = map_placement(map_dir, georef)
    meshes = map_meshes(map_dir, lod)
    header = [f"lod: {lod}", *([f"map: {name}"] if name else [])]
    total = max(1, len(meshes))
    for i, chunk in enumerate(obj_chunks(meshes, placement=placement, header=header)):
        yield chunk
        progress("obj", min(1.0, i / total))
    progress("obj", 1.0)


def tileset_zip_chunks(map_dir: Path, progress: Progress = no_progress) -> Iterator[bytes]:
    """The map's tileset (``tiles/``, its point tileset included) as one zip, piece by piece."""
    files = tileset_files(MapLayout(Path(map_dir)).tiles)
    total = max(1, sum(p.stat().st_size for p, _ in files))
    done = 0
    for chunk in zip_chunks(files):
        done += len(chunk)
        progress("zip", min(1.0, done / total))
        yield chunk
    progress("zip", 1.0)


def write_export(map_dir: Path, fmt: str, out: Path, *, lod: str = "fine", frame: str = "local",
                 georef: Georef | None | Literal["map"] = "map", progress: Progress = no_progress) -> int:
    """Write an export of the map in ``map_dir`` to ``out`` (written aside, renamed when whole; nothing is
    left behind on an error); returns its size in bytes.

    fmt: ``glb``, ``obj`` or ``zip``; lod and frame as in :func:`mesh_glb_bytes` (frame: GLB only);
    georef: ``"map"`` reads the map's own (``cloud/meta.json``), else the one given (None: none).
    """
    if fmt not in FORMATS:
        raise InputError(f"unknown export format {fmt!r}; use one of {', '.join(FORMATS)}", code="unknown_format",
                         details={"allowed": list(FORMATS)})
    if fmt != "glb" and frame != "local":
        raise InputError("only the GLB export has an ECEF frame; OBJ and the tileset zip are in the local frame "
                         "(the tileset's root transform places it)", code="unknown_frame")
    map_dir = Path(map_dir)
    ref = load_georef(map_dir) if georef == "map" else georef
    out = Path(out)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    try:
        with open(tmp, "wb") as f:
            if fmt == "glb":
                f.write(mesh_glb_bytes(map_dir, lod, frame, ref, name=map_dir.name, progress=progress))
            elif fmt == "obj":
                for text in mesh_obj_chunks(map_dir, lod, ref, name=map_dir.name, progress=progress):
                    f.write(text.encode("utf-8"))
            else:
                for chunk in tileset_zip_chunks(map_dir, progress=progress):
                    f.write(chunk)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out.stat().st_size
