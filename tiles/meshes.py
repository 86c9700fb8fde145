"""GLB files of triangle meshes, one glTF node and mesh per feature.

Each mesh node carries ``extras: {"feature": <plane id, -1 for non-planar>, "lod": "fine|medium|coarse"}``
(as CONTRACT.md requires of cell and delta GLBs); a piece of a plane cut at the content grid
(tiles/pieces.py) has its piece id as ``feature`` and adds ``"plane"`` and ``"piece": [i, j]``. The mesh nodes are the children of one root node
whose ``translation`` is the centre the positions are stored relative to (float32 keeps
sub-millimetre precision whatever the distance to the map origin). Positions are glTF y-up
(:func:`tiles.glb.local_to_gltf`).

Per primitive (``mode`` 4, triangles):
- POSITION: float32 VEC3 with ``min``/``max``, in bufferView 0 (all positions and normals, stride 12);
- NORMAL: float32 VEC3, the plane's unit normal at every vertex, when the mesh is planar (all face
  normals agree). Non-planar meshes (residual convex pieces) have no NORMAL, so clients compute flat
  normals, as glTF requires;
- indices (bufferView 1, each array 4-byte aligned): unsigned short when every index fits below the primitive-restart value 65535, else
  unsigned int;
- material 0 (planes) or 1 (non-planar): metallic-roughness PBR, a neutral base colour,
  ``doubleSided`` false unless asked otherwise: triangles are counter-clockwise seen from the
  normal's side, so back faces are culled.

Quantized (``quantize=True``, glTF's ``KHR_mesh_quantization``, then listed in ``extensionsUsed``
and ``extensionsRequired``): each mesh's positions are unsigned 16-bit integers on a uniform grid over
its own bounding box (stride 8), which its node's ``translation`` (the box's lowest corner, floored
to whole millimetres) and uniform ``scale`` (the grid step: 1/65535 of the box's longest side,
rounded up to three significant digits, so at most 1 % more) turn back into metres; normals are
normalized signed bytes (stride 4). A vertex moves by at most half a grid step along each axis
(0.8 mm for a 100 m feature), and every face keeps its orientation (a mesh
whose quantized faces would degenerate or flip is stored as float32). POSITION (bufferView 0),
NORMAL (bufferView 1) and indices (bufferView 2) then have a view each.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from schemas.errors import InputError
from tiles.glb import (
    ARRAY_BUFFER,
    BYTE,
    FLOAT,
    UNSIGNED_SHORT,
    _accessor_array,
    _f32_list,
    assemble_glb,
    column_bounds,
    generator_name,
    gltf_to_local,
    local_to_gltf,
    node_matrix,
    read_glb,
)
from tiles.pieces import piece_extras
from tiles.tolerance import tol

ELEMENT_ARRAY_BUFFER = 34963
UNSIGNED_INT = 5125
MODE_TRIANGLES = 4
QUANTIZATION = "KHR_mesh_quantization"
_GRID = 65535  # the largest unsigned 16-bit position
_SCALE_DIGITS = 3  # significant digits of a quantized node's scale

PLANE_COLOUR = [0.72, 0.72, 0.70, 1.0]
RESIDUAL_COLOUR = [0.42, 0.50, 0.38, 1.0]


class MeshLike(Protocol):
    """What :func:`mesh_glb` reads (e.g. ``workers.meshes.FeatureMesh``; read-only, so frozen dataclasses fit)."""

    @property
    def feature(self) -> int: ...
    @property
    def lod(self) -> str: ...
    @property
    def vertices(self) -> np.ndarray: ...
    @property
    def faces(self) -> np.ndarray: ...


def planar_normal(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """The unit normal (3,) shared by every face of a mesh ((V,3), (F,3)), or None when not planar."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    cross = np.cross(b - a, c - a)
    lengths = np.linalg.norm(cross, axis=1)
    total = cross.sum(axis=0)
    norm = float(np.linalg.norm(total))
    if norm == 0.0 or np.any(lengths == 0.0):
        return None
    n = total / norm
    if np.all(cross @ n >= tol.planar_cos * lengths):
        return n
    return None


def _check(meshes: Sequence[MeshLike]) -> None:
    if not meshes:
        raise InputError("mesh_glb needs at least one mesh", code="empty_meshes")
    for m in meshes:
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or not np.isfinite(v).all():
            raise InputError(f"feature {m.feature} ({m.lod}): vertices must be a finite (V,3) array with V ≥ 3",
                             code="invalid_mesh", details={"shape": list(v.shape)})
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
            raise InputError(f"feature {m.feature} ({m.lod}): faces must be a non-empty (F,3) array of "
                             f"vertex indices below {len(v)}", code="invalid_mesh", details={"shape": list(f.shape)})


@dataclass(frozen=True)
class EncodedMesh:
    """One feature mesh as the binary pieces of a GLB (see :func:`encode_mesh`), ready to be assembled
    with others by :func:`assemble_mesh_glb` without touching numpy again.

    positions: float32 VEC3 little-endian, glTF frame, relative to the centre it was encoded for;
    normals: the same for NORMAL, or None (non-planar); indices: unsigned short or int, zero-padded
    to 4 bytes; pos_min, pos_max: the accessor bounds (exact float32 values; grid integers when quantized).
    """

    feature: int
    lod: str
    positions: bytes
    normals: bytes | None
    indices: bytes
    index_type: int
    index_count: int
    vertex_count: int
    pos_min: list[float] | list[int]
    pos_max: list[float] | list[int]
    #: quantized (KHR_mesh_quantization): the node's translation (3,) and uniform scale; None: float32
    translation: list[float] | None = None
    scale: float | None = None

    @property
    def quantized(self) -> bool:
        return self.scale is not None

    @property
    def material(self) -> int:
        """0: a planar feature (material "plane"); 1: non-planar or residual ("non-planar")."""
        return 0 if self.normals is not None and self.feature >= 0 else 1


def _short_step(step: float) -> float:
    """The smallest decimal with ``_SCALE_DIGITS`` significant digits at or above ``step`` (> 0)."""
    exponent = math.floor(math.log10(step)) - (_SCALE_DIGITS - 1)
    mantissa = max(1, math.ceil(step / 10.0 ** exponent) - 1)
    while float(f"{mantissa}e{exponent}") < step:
        mantissa += 1
    return float(f"{mantissa}e{exponent}")


def _quantize(rel: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, list[float], float] | None:
    """(uint16 (V,3) grid positions, translation (3,), step) of positions ``rel`` (V,3) float64, or None
    when quantizing would flip or collapse a face (tiny faces on a large feature).

    The translation is the lowest corner floored to whole millimetres and the step the smallest
    three-significant-digit decimal that fits the box in the grid, so both are short JSON numbers
    (the node fields are most of a small mesh's bytes)."""
    low = rel.min(axis=0)
    k = np.floor(low * 1000.0)
    lo = k / 1000.0  # the double nearest k mm: its JSON form is k mm written out
    lo = np.where(lo > low, (k - 1.0) / 1000.0, lo)
    extent = float((rel.max(axis=0) - lo).max())
    step = _short_step(max(extent, tol.length) / _GRID)
    while np.rint((rel - lo) / step).max() > _GRID:
        step = _short_step(step * (1.0 + 10.0 ** -_SCALE_DIGITS))
    q = np.rint((rel - lo) / step)
    back = q * step + lo
    a, b, c = back[faces[:, 0]], back[faces[:, 1]], back[faces[:, 2]]
    a0, b0, c0 = rel[faces[:, 0]], rel[faces[:, 1]], rel[faces[:, 2]]
    before, after = np.cross(b0 - a0, c0 - a0), np.cross(b - a, c - a)
    if np.any(np.einsum("ij,ij->i", before, after) <= 0.0):
        return None
    return q.astype(np.uint16), [float(x) for x in lo], step


def encode_mesh(m: MeshLike, center_gltf: np.ndarray, *, quantize: bool = False) -> EncodedMesh:
    """The GLB pieces of one mesh, positions stored relative to ``center_gltf`` (3,) (glTF frame);
    ``quantize``: as KHR_mesh_quantization (see the module doc)."""
    verts = np.asarray(m.vertices, dtype=np.float64)
    faces = np.asarray(m.faces, dtype=np.int64)
    rel64 = local_to_gltf(verts) - center_gltf
    normal = planar_normal(verts, faces)
    small = len(verts) <= 65535  # largest index 65534: never the primitive-restart value
    data = np.ascontiguousarray(faces.reshape(-1), dtype="<u2" if small else "<u4").tobytes()
    indices: dict[str, Any] = dict(indices=data + b"\x00" * (-len(data) % 4),
                                   index_type=UNSIGNED_SHORT if small else UNSIGNED_INT,
                                   index_count=int(faces.size), vertex_count=len(verts))
    grid = _quantize(rel64, faces) if quantize else None
    if grid is not None:
        q, translation, step = grid
        pos = np.zeros((len(verts), 4), "<u2")
        pos[:, :3] = q
        normals = None
        if normal is not None:
            n64 = local_to_gltf(normal[None, :])[0]
            n8 = np.zeros((len(verts), 4), "<i1")
            n8[:, :3] = np.clip(np.rint(n64 / np.linalg.norm(n64) * 127.0), -127, 127).astype("<i1")
            normals = n8.tobytes()
        return EncodedMesh(feature=int(m.feature), lod=str(m.lod), positions=pos.tobytes(), normals=normals,
                           pos_min=[int(x) for x in q.min(axis=0)], pos_max=[int(x) for x in q.max(axis=0)],
                           translation=translation, scale=step, **indices)
    rel = np.ascontiguousarray(rel64, dtype="<f4")
    lo32, hi32 = column_bounds(rel)
    normals = None
    if normal is not None:
        n64 = local_to_gltf(normal[None, :])[0]
        n32 = (n64 / np.linalg.norm(n64)).astype("<f4")
        normals = np.ascontiguousarray(np.broadcast_to(n32, rel.shape)).tobytes()
    return EncodedMesh(feature=int(m.feature), lod=str(m.lod), positions=rel.tobytes(), normals=normals,
                       pos_min=_f32_list(lo32), pos_max=_f32_list(hi32), **indices)


def assemble_mesh_glb(encoded: Sequence[EncodedMesh], center_gltf: np.ndarray, *, double_sided: bool = False,
                      generator: str | None = None) -> bytes:
    """A GLB of already encoded meshes (all encoded for ``center_gltf``), in the given order.

    No meshes gives a valid empty GLB: a default scene without nodes (and no BIN chunk).
    """
    gen = generator or generator_name()
    if not encoded:
        return assemble_glb({"asset": {"version": "2.0", "generator": gen}, "scene": 0, "scenes": [{}]}, b"")
    # one bufferView per kind of data used: float32 positions and normals (stride 12), quantized
    # positions (uint16, stride 8) and normals (int8, stride 4), and indices
    blobs: dict[str, list[bytes]] = {k: [] for k in ("f32", "u16", "i8", "index")}
    lengths = dict.fromkeys(blobs, 0)
    accessors: list[dict[str, Any]] = []
    gl_meshes: list[dict[str, Any]] = []
    nodes: list[dict[str, Any]] = []
    used_materials: set[int] = set()
    view_of: dict[str, int] = {}
    pending: list[tuple[dict[str, Any], str]] = []  # (accessor, kind): bufferView numbers come last

    def add(kind: str, data: bytes, fields: dict[str, Any]) -> int:
        acc = {"bufferView": -1, "byteOffset": lengths[kind], **fields}
        blobs[kind].append(data)
        lengths[kind] += len(data)
        accessors.append(acc)
        pending.append((acc, kind))
        return len(accessors) - 1

    for e in encoded:
        pos_kind = "u16" if e.quantized else "f32"
        attributes = {"POSITION": add(pos_kind, e.positions, {
            "componentType": UNSIGNED_SHORT if e.quantized else FLOAT, "count": e.vertex_count, "type": "VEC3",
            "min": e.pos_min, "max": e.pos_max})}
        if e.normals is not None:
            nrm: dict[str, Any] = {"componentType": BYTE if e.quantized else FLOAT, "count": e.vertex_count,
                                   "type": "VEC3"}
            if e.quantized:
                nrm["normalized"] = True
            attributes["NORMAL"] = add("i8" if e.quantized else "f32", e.normals, nrm)
        index = add("index", e.indices, {"componentType": e.index_type, "count": e.index_count, "type": "SCALAR"})
        material = e.material
        used_materials.add(material)
        gl_meshes.append({"primitives": [{"attributes": attributes, "indices": index,
                                          "material": material, "mode": MODE_TRIANGLES}]})
        node: dict[str, Any] = {"mesh": len(gl_meshes) - 1}
        if e.quantized:
            node["translation"] = e.translation
            node["scale"] = [e.scale] * 3
        node["extras"] = {"feature": e.feature, "lod": e.lod, **piece_extras(e.feature)}
        nodes.append(node)
    views: list[dict[str, Any]] = []
    offset = 0
    for kind, stride in (("f32", 12), ("u16", 8), ("i8", 4), ("index", None)):
        if not lengths[kind]:
            continue
        view: dict[str, Any] = {"buffer": 0, "byteOffset": offset, "byteLength": lengths[kind]}
        if stride is None:
            view["target"] = ELEMENT_ARRAY_BUFFER
        else:
            view.update(byteStride=stride, target=ARRAY_BUFFER)
        view_of[kind] = len(views)
        views.append(view)
        offset += lengths[kind]
    for acc, kind in pending:
        acc["bufferView"] = view_of[kind]
    quantized = any(e.quantized for e in encoded)
    materials = []
    for name, colour in (("plane", PLANE_COLOUR), ("non-planar", RESIDUAL_COLOUR)):
        materials.append({"name": name, "doubleSided": bool(double_sided),
                          "pbrMetallicRoughness": {"baseColorFactor": colour, "metallicFactor": 0.0,
                                                   "roughnessFactor": 1.0}})
    if used_materials == {0}:
        materials = materials[:1]
    elif used_materials == {1}:  # only non-planar meshes: renumber their material to 0
        materials = materials[1:]
        for gm in gl_meshes:
            gm["primitives"][0]["material"] = 0
    binary = b"".join(b"".join(blobs[k]) for k in ("f32", "u16", "i8", "index"))
    top: dict[str, Any] = {"children": list(range(1, len(nodes) + 1))}
    c_gltf = np.asarray(center_gltf, dtype=np.float64).reshape(3)
    if np.any(c_gltf != 0.0):
        top["translation"] = [float(x) for x in c_gltf]
    gltf = {
        "asset": {"version": "2.0", "generator": gen},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [top, *nodes],
        "meshes": gl_meshes,
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(binary)}],
    }
    if quantized:
        gltf["extensionsUsed"] = gltf["extensionsRequired"] = [QUANTIZATION]
    return assemble_glb(gltf, binary)


def mesh_glb(meshes: Sequence[MeshLike], *, center: np.ndarray | None = None, double_sided: bool = False) -> bytes:
    """A GLB with one node and mesh per feature mesh (see the module doc).

    meshes: objects with ``feature``, ``lod``, ``vertices`` (V,3) map-local metres and ``faces`` (F,3).
    center: (3,) map-local point the positions are stored relative to (default: the centre of the
        bounding box of all vertices).
    """
    _check(meshes)
    if center is None:
        lo = np.min([np.asarray(m.vertices).min(axis=0) for m in meshes], axis=0)
        hi = np.max([np.asarray(m.vertices).max(axis=0) for m in meshes], axis=0)
        c_local = (lo + hi) * 0.5
    else:
        c_local = np.asarray(center, dtype=np.float64).reshape(3)
    c_gltf = local_to_gltf(c_local[None, :])[0]
    return assemble_mesh_glb([encode_mesh(m, c_gltf) for m in meshes], c_gltf, double_sided=double_sided)


def decode_meshes(data: bytes) -> list[tuple[dict[str, Any], np.ndarray, np.ndarray]]:
    """Every triangle primitive of a GLB's default scene as ``(extras, vertices, faces)``.

    extras: the node's ``extras`` (``{}`` when absent); vertices: (V,3) float64 map-local metres with
    the node transforms applied; faces: (F,3) int64 (``0..V-1`` in order when there are no indices).
    """
    gltf, binary = read_glb(data)
    nodes = gltf.get("nodes", [])
    scenes = gltf.get("scenes", [])
    roots = scenes[gltf.get("scene", 0)].get("nodes", []) if scenes else list(range(len(nodes)))
    out: list[tuple[dict[str, Any], np.ndarray, np.ndarray]] = []
    stack = [(i, np.eye(4)) for i in reversed(roots)]
    while stack:
        index, parent = stack.pop()
        node = nodes[index]
        world = parent @ node_matrix(node)
        stack.extend((child, world) for child in reversed(node.get("children", [])))
        if "mesh" not in node:
            continue
        for prim in gltf["meshes"][node["mesh"]]["primitives"]:
            if prim.get("mode", MODE_TRIANGLES) != MODE_TRIANGLES:
                continue
            p = _accessor_array(gltf, binary, prim["attributes"]["POSITION"]).astype(np.float64)
            xyz = gltf_to_local(p @ world[:3, :3].T + world[:3, 3])
            if "indices" in prim:
                faces = _accessor_array(gltf, binary, prim["indices"]).astype(np.int64).reshape(-1, 3)
            else:
                faces = np.arange(len(xyz), dtype=np.int64).reshape(-1, 3)
            out.append((dict(node.get("extras", {})), xyz, faces))
    return out
