"""Features cut into bounded pieces at a fixed XY grid, so cell content holds only the part of a long
feature (the ground, a long wall) that a cell can see.

A map built with a piece size ``size_m`` > 0 (``workers.navmap.ContentParams.piece_m``) cuts every
feature whose fine mesh spans more than ``size_m`` in x or y along the grid lines ``x = k·size_m`` and
``y = k·size_m`` of the map-local frame, at every level of detail. Each piece is the part of the feature
in one grid square; it is a feature of the cell content of its own, with its own id:

    piece id = (1 + square code) · PIECE_BASE + plane id,    square code = (i + H) · 2^14 + (j + H)

for the square ``[i·size_m, (i+1)·size_m) × [j·size_m, (j+1)·size_m)``, ``H = 2^13`` (so ``i, j`` in
``[-8192, 8191]``; a piece id stays below 2^53, exact in JavaScript). Plane ids are below
:data:`PIECE_BASE`; the residual (non-planar) pieces keep their negative ids and are never cut. The
cell and delta GLBs name a piece ``extras: {"feature": <piece id>, "lod", "plane": <plane id>,
"piece": [i, j]}``, so a client that keys its meshes by ``feature`` holds the pieces apart, and one that
knows planes finds the plane.

Cutting (:func:`cut_mesh`) splits every triangle that crosses a grid line into three along it (the
point on an edge computed from the edge's endpoints in a fixed order, so the two triangles sharing an
edge agree on it) and drops the slivers of no area. The pieces of a feature together are its mesh:
the same surface, the same orientation. A piece has a mesh at a level when the feature's mesh at that
level or a finer one reaches its square (:func:`cut_store` fills a level a piece lacks with its next
finer one), and only squares the fine mesh reaches are pieces.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from schemas.cells import LOD_LEVELS
from schemas.errors import InputError

PIECE_BASE = 1 << 24
_BITS = 14
_HALF = 1 << (_BITS - 1)
_AREA_EPS = 1e-10  # twice the area (m²) below which a cut-off sliver is dropped

MeshStore = Mapping[str, Mapping[int, tuple[np.ndarray, np.ndarray]]]


def piece_id(plane: np.ndarray | int, i: np.ndarray | int, j: np.ndarray | int) -> np.ndarray:
    """The content id of the piece of ``plane`` in grid square (i, j) (int64)."""
    i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
    if np.any((i < -_HALF) | (i >= _HALF) | (j < -_HALF) | (j >= _HALF)):
        raise InputError(f"the map reaches beyond {_HALF} pieces from its origin along x or y: use a larger "
                         "content piece_m", code="invalid_nav_params",
                         details={"squares": [int(np.min(i)), int(np.max(i)), int(np.min(j)), int(np.max(j))]})
    code = (i + _HALF) * (1 << _BITS) + (j + _HALF)
    return (1 + code) * PIECE_BASE + np.asarray(plane, np.int64)


def is_piece(ids: np.ndarray | int) -> np.ndarray:
    return np.asarray(ids, np.int64) >= PIECE_BASE


def plane_of(ids: np.ndarray | int) -> np.ndarray:
    """The feature each content id belongs to: a piece's plane id, any other id as it is."""
    ids = np.asarray(ids, np.int64)
    return np.where(ids >= PIECE_BASE, ids % PIECE_BASE, ids)


def square_of(ids: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
    """The grid square (i, j) of each piece id (meaningless for ids that are not pieces)."""
    code = np.asarray(ids, np.int64) // PIECE_BASE - 1
    return code // (1 << _BITS) - _HALF, code % (1 << _BITS) - _HALF


def piece_extras(feature: int) -> dict:
    """What a GLB node of content id ``feature`` carries besides ``feature`` and ``lod``."""
    if feature < PIECE_BASE:
        return {}
    i, j = square_of(feature)
    return {"plane": int(plane_of(feature)), "piece": [int(i), int(j)]}


def _split(tri: np.ndarray, src: np.ndarray, axis: int, g: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (T, 3, 3) with each one crossing the plane ``x[axis] = g`` split into three along it,
    and the source index (T,) of each."""
    s = tri[:, :, axis] - g
    pos = s >= 0
    n_pos = pos.sum(axis=1)
    cross = (n_pos == 1) | (n_pos == 2)
    if not cross.any():
        return tri, src
    t, ss, pp = tri[cross], s[cross], pos[cross]
    lone = np.where(n_pos[cross] == 1, np.argmax(pp, axis=1), np.argmax(~pp, axis=1))
    rows = np.arange(len(t))
    k0, k1, k2 = lone, (lone + 1) % 3, (lone + 2) % 3
    a, b, c = t[rows, k0], t[rows, k1], t[rows, k2]
    sa, sb, sc = ss[rows, k0], ss[rows, k1], ss[rows, k2]

    def on_line(p: np.ndarray, q: np.ndarray, sp: np.ndarray, sq: np.ndarray) -> np.ndarray:
        # from the endpoint below the line, whichever triangle the edge is seen from
        below = (sp < 0)[:, None]
        lo, hi = np.where(below, p, q), np.where(below, q, p)
        slo, shi = np.where(below[:, 0], sp, sq), np.where(below[:, 0], sq, sp)
        x = lo + (hi - lo) * (slo / (slo - shi))[:, None]
        x[:, axis] = g
        return x

    p = on_line(a, b, sa, sb)
    q = on_line(a, c, sa, sc)
    parts = np.concatenate([np.stack([a, p, q], axis=1), np.stack([p, b, c], axis=1), np.stack([p, c, q], axis=1)])
    s_cross = src[cross]
    return np.concatenate([tri[~cross], parts]), np.concatenate([src[~cross], s_cross, s_cross, s_cross])


def cut_triangles(tri: np.ndarray, size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(T', 3, 3) triangles cut along every grid line ``x = k·size_m``, ``y = k·size_m`` they cross,
    slivers of no area dropped, and (T',) the index of the triangle each came from."""
    out = np.asarray(tri, np.float64)
    src = np.arange(len(out), dtype=np.int64)
    for axis in (0, 1):
        if not len(out):
            break
        lo, hi = out[:, :, axis].min(), out[:, :, axis].max()
        for k in range(int(np.floor(lo / size_m)) + 1, int(np.ceil(hi / size_m))):
            out, src = _split(out, src, axis, k * size_m)
    area2 = np.linalg.norm(np.cross(out[:, 1] - out[:, 0], out[:, 2] - out[:, 0]), axis=1)
    keep = area2 > _AREA_EPS
    return out[keep], src[keep]


def cut_mesh(vertices: np.ndarray, faces: np.ndarray, size_m: float, plane: int,
             sources: dict[int, np.ndarray] | None = None) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """``{piece id: (vertices (V, 3) float32, faces (F, 3) int32)}`` of one feature's mesh, ascending ids;
    each triangle goes to the square of its centroid. ``sources`` (when given) receives, per piece, the
    index in ``faces`` of the face each of its faces was cut from."""
    v = np.asarray(vertices, np.float64)
    tri, src = cut_triangles(v[np.asarray(faces)], size_m)
    if not len(tri):
        return {}
    centre = tri.mean(axis=1)
    ii = np.floor(centre[:, 0] / size_m).astype(np.int64)
    jj = np.floor(centre[:, 1] / size_m).astype(np.int64)
    ids = piece_id(plane, ii, jj)
    order = np.argsort(ids, kind="stable")
    ids, tri, src = ids[order], tri[order], src[order]
    cuts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1], True])
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        corners = tri[a:b].reshape(-1, 3).astype(np.float32)
        verts, inverse = np.unique(corners, axis=0, return_inverse=True)
        out[int(ids[a])] = (verts, inverse.reshape(-1, 3).astype(np.int32))
        if sources is not None:
            sources[int(ids[a])] = src[a:b].astype(np.int32)
    return out


def _extent(v: np.ndarray) -> float:
    v = np.asarray(v)
    return float(np.max(v[:, :2].max(axis=0) - v[:, :2].min(axis=0))) if len(v) else 0.0


def cut_store(meshes: MeshStore, size_m: float, sources: dict[int, np.ndarray] | None = None
              ) -> dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """The content mesh store of ``meshes`` (``{lod: {feature: (vertices, faces)}}``): every plane whose
    fine mesh spans more than ``size_m`` in x or y replaced by its pieces at every level, the other
    features as they are; ids ascending per level. ``size_m`` <= 0 gives the store unchanged.
    ``sources`` (when given) receives, per fine piece, the face of its plane's fine mesh each of its
    faces was cut from."""
    if size_m <= 0:
        return {lod: dict(meshes.get(lod, {})) for lod in LOD_LEVELS}
    fine = meshes.get(LOD_LEVELS[0], {})
    top = max((int(f) for lod in LOD_LEVELS for f in meshes.get(lod, {})), default=-1)
    if top >= PIECE_BASE:
        raise InputError(f"the map has plane ids up to {top}; content pieces need plane ids below {PIECE_BASE}: "
                         "build it with content piece_m 0", code="invalid_nav_params", details={"plane": top})
    cut = {int(f) for f, (v, _f) in fine.items() if f >= 0 and _extent(v) > size_m}
    out: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {lod: {} for lod in LOD_LEVELS}
    for f in sorted(cut):
        finer: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for lod in LOD_LEVELS:
            mesh = meshes.get(lod, {}).get(f)
            pieces = {} if mesh is None else cut_mesh(mesh[0], mesh[1], size_m, f,
                                                      sources if lod == LOD_LEVELS[0] else None)
            if lod == LOD_LEVELS[0]:
                keep = set(pieces)
            level = {p: pieces.get(p, finer.get(p)) for p in sorted(keep) if p in pieces or p in finer}
            out[lod].update(level)  # type: ignore[arg-type]
            finer = level  # type: ignore[assignment]
    for lod in LOD_LEVELS:
        for f, mesh in meshes.get(lod, {}).items():
            if int(f) not in cut:
                out[lod][int(f)] = mesh
        out[lod] = dict(sorted(out[lod].items()))
    return out


__all__ = ["PIECE_BASE", "cut_mesh", "cut_store", "cut_triangles", "is_piece", "piece_extras", "piece_id", "plane_of",
           "square_of"]
