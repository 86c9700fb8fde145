"""A whole map's mesh as one file (GLB or Wavefront OBJ), and its tileset as one zip.

GLB (:func:`export_glb`): the GLB of :func:`tiles.meshes.mesh_glb` (one node and mesh per feature with
``extras: {"feature", "lod"}``, positions relative to a root node's ``translation``), in one of two frames:

- ``local`` (the default): the map-local frame as glTF has it (y up; ``gltf = (x, z, -y)`` of the
  local z-up metres), what modelling tools (Blender, MeshLab, CloudCompare) want. A georeferenced
  map's placement rides along in ``asset.extras`` and ``scenes[0].extras`` (:meth:`Placement.extras`).
- ``ecef`` (georeferenced maps only): the same nodes below one more root node whose ``matrix`` takes
  the glTF frame to ECEF (EPSG:4978), ``ecef_from_local · Y_UP_TO_Z_UP`` with the 3D Tiles convention
  ``x_local = x_gltf, y_local = -z_gltf, z_local = y_gltf``, what globe tools want. Positions stay
  float32 relative to the map, the placement is in the JSON doubles, so nothing loses precision.

OBJ (:func:`obj_chunks`): z-up map-local metres, one ``o`` and ``g`` per feature named ``feature_<id>``
(residual pieces have negative ids), 1-based global vertex indices, a comment header with the frame
and, for a georeferenced map, its CRS, origin and local → ECEF matrix.

Zip (:func:`tileset_files`, :func:`zip_chunks`): the tileset's files (what the tile route serves:
``.json``, ``.glb``, ``.subtree``) under their relative paths, ``tileset.json`` first, streamed file by
file so that the archive is never whole in memory.
"""

from __future__ import annotations

import functools
import os
import zipfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from schemas.errors import ConflictError, InputError
from tiles.glb import assemble_glb, generator_name, read_glb
from tiles.layout import TILESET_FILE
from tiles.meshes import MeshLike, assemble_mesh_glb, mesh_glb

ExportFrame = Literal["local", "ecef"]
FRAMES: tuple[ExportFrame, ...] = get_args(ExportFrame)
#: glTF y-up → map-local z-up (``x_local = x_gltf, y_local = -z_gltf, z_local = y_gltf``)
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
#: the suffixes of a tileset's files (those the tile route serves)
TILESET_SUFFIXES = (".json", ".glb", ".subtree")
_ZIP_CHUNK = 1 << 20


def column_major(matrix: np.ndarray) -> list[float]:
    """A 4 × 4 matrix as glTF and 3D Tiles write it: 16 numbers, column by column."""
    return [float(v) for v in np.asarray(matrix, dtype=np.float64).T.reshape(16)]


@dataclass(frozen=True)
class Placement:
    """Where a map-local frame lies on the Earth, as an export writes it.

    crs: the CRS label (``EPSG:28992`` or WKT); crs_name: its name; origin_crs: the local origin in the
    CRS's own units; origin_wgs84: lon, lat (degrees), ellipsoidal height (m) of the local origin;
    ecef_from_local: (4, 4) affine matrix taking map-local metres to ECEF; fit_residual_m: its largest
    residual against the exact transformation over the map's bounds.
    """

    crs: str
    crs_name: str
    origin_crs: tuple[float, float, float]
    origin_wgs84: tuple[float, float, float]
    ecef_from_local: np.ndarray
    fit_residual_m: float

    @property
    def ecef_from_gltf(self) -> np.ndarray:
        """(4, 4): the glTF y-up frame of the local-frame GLB → ECEF."""
        return np.asarray(self.ecef_from_local, dtype=np.float64) @ Y_UP_TO_Z_UP

    def extras(self) -> dict[str, Any]:
        return {"crs": self.crs, "crs_name": self.crs_name, "origin_crs": [float(v) for v in self.origin_crs],
                "origin_wgs84": [float(v) for v in self.origin_wgs84],
                "ecef_from_local": column_major(self.ecef_from_local),
                "ecef_from_gltf": column_major(self.ecef_from_gltf),
                "fit_residual_m": round(float(self.fit_residual_m), 6)}


def check_frame(frame: str, placement: Placement | None) -> None:
    """InputError ``unknown_frame`` for a frame not in :data:`FRAMES`; ConflictError
    ``map_not_georeferenced`` for ``ecef`` without a placement."""
    if frame not in FRAMES:
        raise InputError(f"unknown frame {frame!r}; use one of {', '.join(FRAMES)}", code="unknown_frame",
                         details={"allowed": list(FRAMES)})
    if frame == "ecef" and placement is None:
        raise ConflictError("the map is not georeferenced, so it has no ECEF placement: export it in the local "
                            "frame (frame=local), or upload its cloud with a CRS", code="map_not_georeferenced")


def export_glb(meshes: Sequence[MeshLike], *, frame: str = "local", placement: Placement | None = None,
               extras: dict[str, Any] | None = None) -> bytes:
    """One GLB of every mesh (see the module doc); an empty sequence gives a valid GLB without nodes.

    extras: more fields for ``asset.extras`` (e.g. the map id and LOD).
    """
    check_frame(frame, placement)
    if meshes:
        data = mesh_glb(meshes)
    else:
        data = assemble_mesh_glb([], np.zeros(3))
    gltf, binary = read_glb(data)
    info: dict[str, Any] = {**(extras or {}), "frame": frame, "up": "y", "units": "m"}
    if placement is not None:
        info.update(placement.extras())
    gltf["asset"]["extras"] = info
    scene = gltf["scenes"][0]
    scene["extras"] = info
    if frame == "ecef" and placement is not None and scene.get("nodes"):
        gltf["nodes"].append({"name": "ecef", "matrix": column_major(placement.ecef_from_gltf),
                              "children": list(scene["nodes"])})
        scene["nodes"] = [len(gltf["nodes"]) - 1]
    return assemble_glb(gltf, binary)


def obj_chunks(meshes: Sequence[MeshLike], *, placement: Placement | None = None,
               header: Sequence[str] = ()) -> Iterator[str]:
    """The OBJ text of every mesh, one chunk per feature after the header (see the module doc).

    header: more comment lines (without ``#``) after the first.
    """
    lines = [f"# {generator_name()}", *[f"# {h}" for h in header],
             "# frame: map-local, z up, metres"]
    if placement is not None:
        lines += [f"# crs: {placement.crs}", f"# crs_name: {placement.crs_name}",
                  "# origin_crs (the local origin in CRS units): " + " ".join(f"{v:.6f}" for v in placement.origin_crs),
                  "# origin_wgs84 (lon lat height): "
                  + " ".join(f"{v:.9f}" for v in placement.origin_wgs84[:2]) + f" {placement.origin_wgs84[2]:.4f}",
                  "# ecef_from_local (4x4, column-major): "
                  + " ".join(repr(v) for v in column_major(placement.ecef_from_local))]
    else:
        lines.append("# not georeferenced")
    yield "\n".join(lines) + "\n"
    base = 1
    for m in meshes:
        v = np.asarray(m.vertices, dtype=np.float64)
        f = np.asarray(m.faces, dtype=np.int64) + base
        name = f"feature_{int(m.feature)}"
        body = _vertex_lines(v)
        faces = "\n".join(f"f {a} {b} {c}" for a, b, c in f.tolist())
        yield f"o {name}\ng {name}\n{body}\n{faces}\n"
        base += len(v)


def _vertex_lines(v: np.ndarray) -> str:
    """``v x y z`` lines, each coordinate the shortest decimal that reads back to the same value (as
    float32 when every vertex is exact in float32, as the map's stored meshes are)."""
    f32 = v.astype(np.float32)
    values = f32 if np.array_equal(f32.astype(np.float64), v) else v
    fmt = functools.partial(np.format_float_positional, unique=True, trim="-")
    return "\n".join("v " + " ".join(fmt(c) for c in row) for row in values)


def tileset_files(tiles_dir: Path) -> list[tuple[Path, str]]:
    """(file, path in the zip) of every file of the tileset in ``tiles_dir``, ``tileset.json`` first, then
    sorted; only the kinds the tile route serves (:data:`TILESET_SUFFIXES`, so no ``.gz`` copies or
    partial files). InputError ``no_tileset`` when there is no tileset.json."""
    tiles_dir = Path(tiles_dir)
    if not (tiles_dir / TILESET_FILE).is_file():
        raise InputError(f"{tiles_dir} holds no {TILESET_FILE}", code="no_tileset")
    out: list[tuple[Path, str]] = []
    for root, dirs, files in os.walk(tiles_dir):
        dirs.sort()
        for name in sorted(files):
            path = Path(root) / name
            if path.suffix in TILESET_SUFFIXES and path.is_file():
                out.append((path, path.relative_to(tiles_dir).as_posix()))
    out.sort(key=lambda item: (item[1] != TILESET_FILE, item[1]))
    return out


class _Sink:
    """A write-only, unseekable file that keeps what was written until :meth:`take` (zipfile then writes
    data descriptors after each file instead of seeking back)."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.offset = 0

    def write(self, data: bytes) -> int:
        self.parts.append(bytes(data))
        self.offset += len(data)
        return len(data)

    def tell(self) -> int:
        return self.offset

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def take(self) -> bytes:
        data = b"".join(self.parts)
        self.parts.clear()
        return data


def zip_chunks(files: Iterable[tuple[Path, str]]) -> Iterator[bytes]:
    """A zip of ``files`` ((file, name in the zip)), yielded piece by piece as it is written: at most a
    megabyte of one file is held at a time. JSON is deflated; GLB and subtree files are stored as they are
    (binary float data gains little from deflate, and a host can serve them straight out of the zip)."""
    sink = _Sink()
    with zipfile.ZipFile(sink, "w", allowZip64=True) as zf:
        for path, name in files:
            info = zipfile.ZipInfo.from_file(path, name)
            info.compress_type = zipfile.ZIP_DEFLATED if name.endswith(".json") else zipfile.ZIP_STORED
            with open(path, "rb") as src, zf.open(info, "w") as dst:
                while chunk := src.read(_ZIP_CHUNK):
                    dst.write(chunk)
                    if sink.parts:
                        yield sink.take()
            if sink.parts:
                yield sink.take()
    if sink.parts:
        yield sink.take()
