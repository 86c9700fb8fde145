"""A minimal glTF 2.0 binary (GLB) writer and reader for point clouds.

Frames: 3D Tiles content is glTF, which is y-up; the tileset frame (map-local) is z-up. The
3D Tiles convention turns glTF into the tileset frame by ``x_local = x_gltf, y_local = -z_gltf,
z_local = y_gltf`` (see CONTRACT.md), i.e. ``gltf = (x, z, -y)``.

Precision: float32 has a 24-bit mantissa, so absolute coordinates 5 km from the origin keep
only about 0.5 mm. :func:`points_glb` stores positions relative to the tile centre and puts
that centre in the node's ``translation`` (a JSON double), so each tile keeps sub-millimetre
precision whatever its distance from the map origin.

Layout of a written GLB (all offsets multiples of 4, as the glTF spec requires):
- bufferView 0: POSITION, float32 VEC3, tightly packed (12 bytes per point);
- bufferView 1 (only with colours): COLOR_0, normalized unsigned short VEC3 with
  ``byteStride`` 8 (the last two bytes of each element are padding, zero), because every vertex
  attribute element must start on a 4-byte boundary.

Colour: glTF defines COLOR_0 as linear, while point clouds store sRGB bytes. The writer converts
sRGB to linear and keeps 16 bits, so dark colours survive and the 8-bit sRGB values decode exactly.
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

from schemas.errors import InputError

GLB_MAGIC = 0x46546C67  # b"glTF"
GLB_VERSION = 2
CHUNK_JSON = 0x4E4F534A  # b"JSON"
CHUNK_BIN = 0x004E4942  # b"BIN\0"

BYTE = 5120
FLOAT = 5126
UNSIGNED_BYTE = 5121
UNSIGNED_SHORT = 5123
ARRAY_BUFFER = 34962
MODE_POINTS = 0

_COMPONENT_DTYPES: dict[int, np.dtype] = {
    5120: np.dtype("<i1"),
    5121: np.dtype("<u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _srgb_to_linear_u16() -> np.ndarray:
    c = np.arange(256, dtype=np.float64) / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.rint(linear * 65535.0).astype(np.uint16)


#: sRGB byte -> linear 16-bit value, the encoding of COLOR_0 written here.
SRGB_TO_LINEAR_U16 = _srgb_to_linear_u16()
_LINEAR_MIDPOINTS = (SRGB_TO_LINEAR_U16[:-1].astype(np.float64) + SRGB_TO_LINEAR_U16[1:]) / 2.0


def linear_u16_to_srgb(values: np.ndarray) -> np.ndarray:
    """Inverse of :data:`SRGB_TO_LINEAR_U16` (nearest sRGB byte), for any shape of uint16 values."""
    return np.searchsorted(_LINEAR_MIDPOINTS, np.asarray(values, dtype=np.float64)).astype(np.uint8)


def generator_name() -> str:
    """``"navtiles <version>"`` from the installed package metadata (``"navtiles 0"`` if absent)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"navtiles {version('navtiles')}"
    except PackageNotFoundError:
        return "navtiles 0"


def local_to_gltf(xyz_local: np.ndarray) -> np.ndarray:
    """Map-local z-up (N,3) → glTF y-up (N,3): ``(x, y, z) → (x, z, -y)``. Keeps the dtype."""
    xyz = np.asarray(xyz_local)
    out = np.zeros_like(xyz)
    out[..., 0] = xyz[..., 0]
    out[..., 1] = xyz[..., 2]
    out[..., 2] = -xyz[..., 1]
    return out


def gltf_to_local(xyz_gltf: np.ndarray) -> np.ndarray:
    """glTF y-up (N,3) → map-local z-up (N,3): ``(x, y, z) → (x, -z, y)``. Inverse of :func:`local_to_gltf`."""
    xyz = np.asarray(xyz_gltf)
    out = np.zeros_like(xyz)
    out[..., 0] = xyz[..., 0]
    out[..., 1] = -xyz[..., 2]
    out[..., 2] = xyz[..., 1]
    return out


def column_bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column (min, max) of an (N,K) array, each (K,) in its dtype (N ≥ 1).

    Column by column: numpy's axis-0 reduction of a narrow (N,3) array is many times slower.
    """
    lo = np.array([a[:, i].min() for i in range(a.shape[1])], dtype=a.dtype)
    hi = np.array([a[:, i].max() for i in range(a.shape[1])], dtype=a.dtype)
    return lo, hi


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def _f32_list(values: np.ndarray) -> list[float]:
    """float32 values as JSON doubles that equal them exactly (the validator compares bitwise)."""
    return [float(v) for v in np.asarray(values, dtype=np.float32)]


def assemble_glb(gltf: dict[str, Any], binary: bytes) -> bytes:
    """GLB container around a glTF JSON object and its BIN chunk (JSON padded with spaces, BIN with zeros)."""
    json_chunk = _pad(json.dumps(gltf, separators=(",", ":"), allow_nan=False).encode("utf-8"), b" ")
    parts = [struct.pack("<II", len(json_chunk), CHUNK_JSON), json_chunk]
    if binary:
        bin_chunk = _pad(binary, b"\x00")
        parts += [struct.pack("<II", len(bin_chunk), CHUNK_BIN), bin_chunk]
    body = b"".join(parts)
    return struct.pack("<III", GLB_MAGIC, GLB_VERSION, 12 + len(body)) + body


def points_glb(
    positions_gltf: np.ndarray,
    colors: np.ndarray | None,
    *,
    extras: dict[str, Any] | None = None,
    center: np.ndarray | None = None,
) -> bytes:
    """A GLB with one POINTS primitive.

    positions_gltf: (N,3) float32 or float64, glTF frame (y up), N ≥ 1, finite.
    colors: (N,3) uint8 RGB or None.
    extras: JSON-serialisable object stored as the mesh node's ``extras``.
    center: (3,) glTF-frame point subtracted from the positions and stored as the node's
        ``translation``; defaults to the centre of the positions' bounding box.
    """
    pos = np.asarray(positions_gltf, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise InputError(
            f"points_glb needs an (N,3) array with N ≥ 1, got shape {pos.shape}",
            code="invalid_points",
        )
    if not np.isfinite(pos).all():
        raise InputError("points_glb got non-finite positions; drop NaN/inf points first", code="invalid_points")
    n = pos.shape[0]
    if center is None:
        lo, hi = column_bounds(pos)
        c = (lo + hi) * 0.5
    else:
        c = np.asarray(center, dtype=np.float64).reshape(3)
    rel = np.ascontiguousarray(pos - c, dtype="<f4")
    rel_lo, rel_hi = column_bounds(rel)

    blobs = [rel.tobytes()]
    accessors: list[dict[str, Any]] = [
        {
            "bufferView": 0,
            "componentType": FLOAT,
            "count": n,
            "type": "VEC3",
            "min": _f32_list(rel_lo),
            "max": _f32_list(rel_hi),
        }
    ]
    buffer_views: list[dict[str, Any]] = [
        {"buffer": 0, "byteOffset": 0, "byteLength": rel.nbytes, "target": ARRAY_BUFFER}
    ]
    attributes = {"POSITION": 0}
    if colors is not None:
        rgb = np.asarray(colors)
        if rgb.shape != (n, 3) or rgb.dtype != np.uint8:
            raise InputError(
                f"colors must be an ({n},3) uint8 array, got shape {rgb.shape} dtype {rgb.dtype}",
                code="invalid_colors",
            )
        padded = np.zeros((n, 4), dtype="<u2")
        padded[:, :3] = SRGB_TO_LINEAR_U16[rgb]
        blobs.append(padded.tobytes())
        buffer_views.append(
            {
                "buffer": 0,
                "byteOffset": rel.nbytes,
                "byteLength": padded.nbytes,
                "byteStride": 8,
                "target": ARRAY_BUFFER,
            }
        )
        accessors.append(
            {"bufferView": 1, "componentType": UNSIGNED_SHORT, "normalized": True, "count": n, "type": "VEC3"}
        )
        attributes["COLOR_0"] = 1
    binary = b"".join(blobs)

    node: dict[str, Any] = {"mesh": 0}
    if np.any(c != 0.0):
        node["translation"] = [float(v) for v in c]
    if extras is not None:
        node["extras"] = extras
    gltf = {
        "asset": {"version": "2.0", "generator": generator_name()},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [node],
        "meshes": [{"primitives": [{"attributes": attributes, "mode": MODE_POINTS}]}],
        "accessors": accessors,
        "bufferViews": buffer_views,
        "buffers": [{"byteLength": len(binary)}],
    }
    return assemble_glb(gltf, binary)


def read_glb(data: bytes) -> tuple[dict[str, Any], bytes]:
    """Split a GLB into its JSON object and BIN chunk (b"" when there is none).

    Checks the header (magic, version 2, total length) and the chunk order and bounds.
    """
    if len(data) < 20:
        raise InputError(f"not a GLB: {len(data)} bytes is shorter than a GLB header", code="invalid_glb")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC:
        raise InputError("not a GLB: the file does not start with 'glTF'", code="invalid_glb")
    if version != GLB_VERSION:
        raise InputError(f"GLB version {version} is not supported (only 2)", code="invalid_glb")
    if length != len(data):
        raise InputError(
            f"GLB header says {length} bytes but the data has {len(data)}: truncated or padded file",
            code="invalid_glb",
        )
    chunks: list[tuple[int, bytes]] = []
    offset = 12
    while offset < length:
        if offset + 8 > length:
            raise InputError("GLB chunk header runs past the end of the file", code="invalid_glb")
        chunk_len, chunk_type = struct.unpack_from("<II", data, offset)
        start = offset + 8
        if start + chunk_len > length:
            raise InputError("GLB chunk runs past the end of the file", code="invalid_glb")
        chunks.append((chunk_type, data[start : start + chunk_len]))
        offset = start + chunk_len
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise InputError("GLB has no JSON chunk first", code="invalid_glb")
    try:
        gltf = json.loads(chunks[0][1].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"GLB JSON chunk is not valid JSON: {exc}", code="invalid_glb") from exc
    binary = b""
    if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN:
        binary = chunks[1][1]
    return gltf, binary


def _accessor_array(gltf: dict[str, Any], binary: bytes, index: int) -> np.ndarray:
    """(count, components) array of accessor ``index`` (normalized integers scaled to [0,1] floats)."""
    acc = gltf["accessors"][index]
    dtype = _COMPONENT_DTYPES[acc["componentType"]]
    ncomp = _TYPE_SIZES[acc["type"]]
    count = int(acc["count"])
    if "bufferView" not in acc:
        return np.zeros((count, ncomp), dtype=dtype)
    view = gltf["bufferViews"][acc["bufferView"]]
    if view.get("buffer", 0) != 0:
        raise InputError("only the GLB's own BIN buffer (buffer 0) is supported", code="invalid_glb")
    elem = dtype.itemsize * ncomp
    stride = int(view.get("byteStride", elem))
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    end = start + stride * (count - 1) + elem if count else start
    if end > len(binary):
        raise InputError("accessor reads past the end of the BIN chunk", code="invalid_glb")
    raw = np.frombuffer(binary, dtype=np.uint8, count=end - start, offset=start)
    if count == 0:
        return np.zeros((0, ncomp), dtype=dtype)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)


def _quat_matrix(q: list[float]) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def node_matrix(node: dict[str, Any]) -> np.ndarray:
    """4x4 local transform of a glTF node (``matrix`` column-major, or T·R·S)."""
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(node.get("rotation", [0.0, 0.0, 0.0, 1.0])) * np.asarray(
        node.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64
    )
    m[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    return m


def decode_points(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions and colours of every POINTS primitive of a GLB's default scene.

    Returns ((N,3) float64 positions in the map-local z-up frame with the node transforms
    applied, (N,3) uint8 RGB or None when no primitive has COLOR_0).
    """
    gltf, binary = read_glb(data)
    nodes = gltf.get("nodes", [])
    scenes = gltf.get("scenes", [])
    roots = scenes[gltf.get("scene", 0)]["nodes"] if scenes else list(range(len(nodes)))
    positions: list[np.ndarray] = []
    colours: list[np.ndarray | None] = []
    stack = [(i, np.eye(4)) for i in roots]
    while stack:
        index, parent = stack.pop()
        node = nodes[index]
        world = parent @ node_matrix(node)
        stack.extend((child, world) for child in node.get("children", []))
        if "mesh" not in node:
            continue
        for prim in gltf["meshes"][node["mesh"]]["primitives"]:
            if prim.get("mode", 4) != MODE_POINTS:
                continue
            p = _accessor_array(gltf, binary, prim["attributes"]["POSITION"]).astype(np.float64)
            positions.append(p @ world[:3, :3].T + world[:3, 3])
            if "COLOR_0" in prim["attributes"]:
                acc = gltf["accessors"][prim["attributes"]["COLOR_0"]]
                col = _accessor_array(gltf, binary, prim["attributes"]["COLOR_0"])[:, :3]
                if acc["componentType"] == FLOAT:
                    col = np.rint(np.clip(col, 0.0, 1.0) * 255.0)
                elif acc["componentType"] == UNSIGNED_SHORT:
                    col = linear_u16_to_srgb(col)
                colours.append(col.astype(np.uint8))
            else:
                colours.append(None)
    if not positions:
        return np.zeros((0, 3)), None
    xyz = gltf_to_local(np.concatenate(positions))
    if all(c is None for c in colours):
        return xyz, None
    rgb = np.concatenate(
        [c if c is not None else np.zeros((len(p), 3), np.uint8) for c, p in zip(colours, positions, strict=True)]
    )
    return xyz, rgb


def glb_points_local(data: bytes) -> np.ndarray:
    """(N,3) float64 map-local positions of a point GLB (see :func:`decode_points`)."""
    return decode_points(data)[0]
