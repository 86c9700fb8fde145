"""Steiner-free constrained Delaunay triangulation of polygons in a plane's 2D frame."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely import MultiPolygon, Polygon

from schemas.errors import InputError
from tiles.tolerance import tol


def triangulate(polys: Sequence[Polygon]) -> tuple[np.ndarray, np.ndarray]:
    """Constrained Delaunay triangulation of polygons without Steiner points.

    Returns ((V,2) float64 ring vertices, (F,3) int32 counter-clockwise triangles); F = V + 2H - 2
    per polygon."""
    rings = [np.asarray(p.exterior.coords)[:-1] for p in polys]
    rings += [np.asarray(r.coords)[:-1] for p in polys for r in p.interiors]
    verts = np.concatenate(rings) if rings else np.zeros((0, 2))
    verts, first = np.unique(verts, axis=0, return_index=True)
    verts = verts[np.argsort(first)]  # ring order, duplicates merged
    if len(verts) < 3:
        return verts, np.zeros((0, 3), np.int32)
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(MultiPolygon(list(polys))))
    corners = shapely.get_coordinates(tris).reshape(len(tris), 4, 2)[:, :3].reshape(-1, 2)
    both = np.concatenate([verts, corners])
    _, inverse = np.unique(both, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    lookup = np.full(int(inverse.max()) + 1, -1, dtype=np.int64)
    lookup[inverse[: len(verts)]] = np.arange(len(verts))
    faces = lookup[inverse[len(verts):]].reshape(-1, 3)
    if (faces < 0).any():
        raise InputError("the triangulation produced a vertex that is not on the outline", code="invalid_outline")
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = cross < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return verts, _split_degenerate(verts, faces).astype(np.int32)


def _doubled_areas(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _split_degenerate(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Remove (near) zero-area triangles: for each, its middle vertex m lies on its longest edge pq;
    the triangle (q, p, x) across that edge is split at m into (q, m, x) and (m, p, x). The face count
    is unchanged and every triangle stays counter-clockwise. (F,3) int64 in, (F,3) int64 out."""
    faces = faces.copy()
    for _ in range(len(faces)):
        area2 = _doubled_areas(uv, faces)
        e = [np.sum((uv[faces[:, (k + 1) % 3]] - uv[faces[:, k]]) ** 2, axis=1) for k in range(3)]
        longest = np.maximum(np.maximum(e[0], e[1]), e[2])
        bad = np.flatnonzero(area2 <= tol.rel * longest)
        if len(bad) == 0:
            return faces
        t = int(bad[0])
        k = int(np.argmax([e[0][t], e[1][t], e[2][t]]))  # edge k joins corners k and k+1
        p, q, m = faces[t, k], faces[t, (k + 1) % 3], faces[t, (k + 2) % 3]
        across = np.flatnonzero(((faces[:, 0] == q) & (faces[:, 1] == p)) | ((faces[:, 1] == q) & (faces[:, 2] == p))
                                | ((faces[:, 2] == q) & (faces[:, 0] == p)))
        if len(across) != 1:
            raise InputError("the outline has a vertex on another ring's edge; it cannot be triangulated "
                             "without a zero-area face", code="invalid_outline")
        s = int(across[0])
        x = int(next(v for v in faces[s] if v != p and v != q))
        faces[t] = (q, m, x)
        faces[s] = (m, p, x)
    return faces  # pathological input: left as is (the callers' checks report it)
