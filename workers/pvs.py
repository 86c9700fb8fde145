"""Potentially visible sets: per cell, the triangles a sensor anywhere in the cell could see.

The method (adaptive from-region visibility sampling; docs/navcells.md has the reasoning and the
measured recall):

- **Region = boundary.** A cell is free space, so any segment from a point inside it to a triangle
  leaves the box through a face and the rest of the segment starts on that face: the triangles
  visible from the box are the triangles visible from its faces. Rays therefore start on the faces
  of the cell enlarged by a guard band ``guard_m`` (kept at or below the cells' clearance, so the
  enlarged box is still free), and only on faces whose outer side holds the target.
- **Every first hit is visible.** A ray's first hit is seen from the ray's origin, so sampling only
  ever adds triangles that truly are visible from the (guarded) cell.
- **Sampling.** (1) ``uniform_rays`` rays from random face points in cosine-distributed outward
  directions; (2) ``initial_rays`` targeted rays per triangle, each from a random face point toward
  a random point of the triangle (faces chosen by the solid angle they subtend at the target),
  whatever they hit first joins; (3) adaptive rounds: the not-yet-found triangles adjacent to newly
  found ones (sharing a vertex, or a ``adjacency_m`` spatial bucket) get ``adaptive_rays`` more rays
  each, until a round finds nothing new.
- **Neighbour coherence.** After every cell has its first PVS, each cell tests the triangles in its
  neighbours' PVS that it does not hold with ``neighbor_rays`` rays each (plus adaptive rounds), for
  up to ``coherence_passes`` passes (only new finds propagate).
- **Dilation.** Sampling misses triangles that only a sliver of the cell's rays reach, and those
  misses sit next to what was found (on the demo city 93 % of them share a vertex with a sampled PVS
  triangle, and their median area is 1.4 m²). So the triangles sharing a vertex with the sampled set
  join it, smallest first, until they add ``dilate_budget`` of its area. These few are the only PVS
  triangles not seen by a ray; the budget bounds what they can add to the overestimate.

Ray casting is Embree through Open3D's ``RaycastingScene``. Each cell's random stream is seeded by
``(seed, cell index, pass)``, so the result does not depend on the executor or the chunking.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse

from schemas.errors import InputError
from tiles.tolerance import tol
from workers.executor import Executor, default_executor, guided_sizes, map_items, parallelism

_INVALID = np.uint32(0xFFFFFFFF)
_SCENES: dict[str, Scene] = {}


@dataclass(frozen=True)
class PvsParams:
    """Sampling budget of :func:`compute_pvs`. Lengths in metres; ray counts per cell or per triangle.

    guard_m: each cell is enlarged by this before sampling (at most the cells' clearance).
    uniform_rays: rays per cell from random face points in cosine-distributed outward directions.
    initial_rays: targeted rays per triangle in the first round.
    adaptive_rays, adaptive_rounds: rays per triangle adjacent to a newly found one, and the most
        rounds of that (rounds stop early when nothing new is found).
    neighbor_rays, coherence_passes: rays per triangle found by a neighbour but not by the cell,
        and the most passes of that.
    pool_share, pool_jitter: in adaptive rounds this share of the rays starts near the origin of
        a ray that found a new triangle in the previous round (moved by up to ``pool_jitter`` of
        the box size per axis).
    sample_edge_m: triangles are split (for sampling only) into units with no edge longer than this,
        so a large, partly hidden triangle is found from whichever part is visible.
    adjacency_m: units whose centroids share a bucket of this size are adjacent (as are units
        sharing a vertex).
    dilate_budget: after sampling, triangles sharing a vertex with the cell's PVS join it, smallest
        first, while their total area stays within this share of the sampled PVS area (0: none).
    chunk_cells: most cells per executor item (fewer when that keeps every worker busy:
        :func:`chunks_of`); ray_threads: Embree threads per worker (0 = all cores).
    seed: seeds every cell's random stream.
    range_m: visibility range: only triangles whose bounding box comes within this distance of the
        (guarded) cell box may join its PVS, and only their units are aimed at (0: no limit). A
        drone's draw distance: beyond it nothing is streamed for the cell, however open the view.
    """

    guard_m: float = 0.25
    uniform_rays: int = 4096
    initial_rays: int = 2
    adaptive_rays: int = 8
    adaptive_rounds: int = 8
    neighbor_rays: int = 16
    coherence_passes: int = 0
    pool_share: float = 0.5
    pool_jitter: float = 0.25
    sample_edge_m: float = 4.0
    adjacency_m: float = 2.0
    dilate_budget: float = 0.3
    chunk_cells: int = 32
    ray_threads: int = 1
    seed: int = 0
    range_m: float = 0.0


@dataclass
class PvsResult:
    """pvs: per cell (in the order given) the sorted int32 triangle ids; rays: rays cast per cell;
    found_by_pass: triangles added by each pass (pass 0 is the first PVS, then coherence passes);
    dilated: per cell the sorted int32 ids the dilation added (no ray saw them), a subset of pvs."""

    pvs: list[np.ndarray]
    rays: np.ndarray
    found_by_pass: list[int]
    dilated: list[np.ndarray]
    #: per cell, what ``compute_pvs_result``'s ``finish`` gave for its final PVS (None without one), and
    #: the task seconds it took (summed over tasks)
    finished: list[Any] | None = None
    finish_s: float = 0.0


def _check(p: PvsParams) -> None:
    ints = ("uniform_rays", "initial_rays", "adaptive_rays", "adaptive_rounds", "neighbor_rays",
            "coherence_passes", "ray_threads")
    for name in ints:
        if getattr(p, name) < 0:
            raise InputError(f"PVS parameter {name}={getattr(p, name)} must be 0 or more",
                             code="invalid_pvs_params", details={"field": name})
    if (p.chunk_cells < 1 or p.guard_m < 0 or not p.adjacency_m > 0 or not p.sample_edge_m > 0
            or not p.dilate_budget >= 0 or not p.range_m >= 0):
        raise InputError("PVS parameters need chunk_cells >= 1, guard_m >= 0, adjacency_m > 0, sample_edge_m > 0, "
                         "dilate_budget >= 0 and range_m >= 0", code="invalid_pvs_params")


def as_triangles(triangles: np.ndarray) -> np.ndarray:
    """(T, 3, 3) float32 copy of ``triangles`` (validated)."""
    tri = np.asarray(triangles)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise InputError(f"triangles must have shape (T, 3, 3), got {tri.shape}", code="invalid_triangles")
    if not np.isfinite(tri).all():
        raise InputError("triangles hold NaN or infinite coordinates", code="invalid_triangles")
    return np.ascontiguousarray(tri, dtype=np.float32)


def triangle_areas(triangles: np.ndarray) -> np.ndarray:
    """(T,) areas of (T, 3, 3) triangles."""
    t = np.asarray(triangles, dtype=np.float64)
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def in_range(tlo: np.ndarray, thi: np.ndarray, lo: np.ndarray, hi: np.ndarray, range_m: float) -> np.ndarray:
    """(T,) bool: the boxes [tlo, thi] (T, 3) come within ``range_m`` of box [lo, hi] (the distance
    between the boxes, 0 where they overlap; at most the distance of any point of a triangle inside
    its box, so the test keeps every triangle that has a point within range)."""
    gap = np.maximum(np.maximum(tlo - hi, lo - thi), 0.0)
    out: np.ndarray = (gap * gap).sum(axis=1) <= float(range_m) ** 2
    return out


class RangeIndex:
    """Which triangles come within a range of a box (:func:`in_range`), without testing every triangle.

    Triangles up to ``small_m`` in bounding-box half-diagonal are bucketed by the XY grid cell
    (``bucket_m``) of their box centre, sorted row by row: a box within ``r`` of the query box has its
    centre within ``r`` + its half-diagonal of the query box, so the buckets of that widened box (one
    contiguous slice per grid row) hold every candidate. Larger triangles are always tested."""

    def __init__(self, tri: np.ndarray, small_m: float = 8.0, bucket_m: float = 16.0):
        self.n = len(tri)
        self.tlo = tri.min(axis=1).astype(np.float64)
        self.thi = tri.max(axis=1).astype(np.float64)
        half = np.linalg.norm(self.thi - self.tlo, axis=1) / 2
        small = half <= small_m
        self.big = np.flatnonzero(~small)
        self.reach = float(half[small].max()) if small.any() else 0.0
        self.bucket_m = float(bucket_m)
        centre = (self.tlo[small] + self.thi[small])[:, :2] / 2
        self.origin = centre.min(axis=0) if len(centre) else np.zeros(2)
        ij = np.floor((centre - self.origin) / self.bucket_m).astype(np.int64)
        self.shape = (ij.max(axis=0) + 1) if len(ij) else np.zeros(2, np.int64)
        key = ij[:, 1] * int(self.shape[0]) + ij[:, 0]
        order = np.argsort(key, kind="stable")
        self.ids = np.flatnonzero(small)[order]
        self.starts = np.searchsorted(key[order], np.arange(int(np.prod(self.shape)) + 1))

    def mask(self, lo: np.ndarray, hi: np.ndarray, range_m: float) -> np.ndarray:
        """(T,) bool: :func:`in_range` of every triangle for box [lo, hi]."""
        parts = [self.big]
        if len(self.ids):
            grow = range_m + self.reach
            nx, ny = int(self.shape[0]), int(self.shape[1])
            i0, j0 = np.floor((lo[:2] - grow - self.origin) / self.bucket_m).astype(np.int64)
            i1, j1 = np.floor((hi[:2] + grow - self.origin) / self.bucket_m).astype(np.int64)
            i0, i1 = max(int(i0), 0), min(int(i1), nx - 1)
            for j in range(max(int(j0), 0), min(int(j1), ny - 1) + 1):
                if i0 <= i1:
                    parts.append(self.ids[self.starts[j * nx + i0]:self.starts[j * nx + i1 + 1]])
        cand = np.concatenate(parts)
        out = np.zeros(self.n, dtype=bool)
        out[cand[in_range(self.tlo[cand], self.thi[cand], lo, hi, range_m)]] = True
        return out


_RANGES: dict[str, RangeIndex] = {}


def _range_index(tri: np.ndarray, key: str | None = None) -> RangeIndex:
    """The :class:`RangeIndex` of ``tri`` (float32, as scenes hold it), one per process for the last
    triangle set, shared by the sampling (``Scene.within``) and the dilation."""
    key = key or _key(tri)
    hit = _RANGES.get(key)
    if hit is None:
        hit = RangeIndex(tri)
        _RANGES.clear()
        _RANGES[key] = hit
    return hit


def _vertex_ids(t: np.ndarray) -> np.ndarray:
    """(3T,) int64 vertex id of every corner of (T, 3, 3) float64 triangles: corners on the same
    ``tol.merge`` grid point (0.1 mm) are one vertex."""
    q = np.round(t.reshape(-1, 3) / tol.merge).astype(np.int64)
    _, vid = np.unique(q, axis=0, return_inverse=True)
    return vid.reshape(-1)


def adjacency(triangles: np.ndarray, bucket_m: float) -> sparse.csr_matrix:
    """(T, K) 0/1 incidence of triangles on shared keys: their vertices (to 0.1 mm) and the
    ``bucket_m`` bucket of their centroid. Two triangles are adjacent when they share a key."""
    t = np.asarray(triangles, dtype=np.float64)
    T = len(t)
    vid = _vertex_ids(t)
    nv = int(vid.max()) + 1 if T else 0
    b = np.floor(t.mean(axis=1) / bucket_m).astype(np.int64)
    _, bid = np.unique(b, axis=0, return_inverse=True)
    rows = np.concatenate([np.repeat(np.arange(T), 3), np.arange(T)])
    cols = np.concatenate([vid, nv + bid.reshape(-1)])
    m = sparse.csr_matrix((np.ones(len(rows), np.float32), (rows, cols)), shape=(T, nv + (int(bid.max()) + 1 if T else 0)))
    return m


def vertex_incidence(triangles: np.ndarray) -> sparse.csr_matrix:
    """(T, V) 0/1 incidence of triangles on their vertices (positions equal to 0.1 mm are one vertex)."""
    t = np.asarray(triangles, dtype=np.float64)
    T = len(t)
    if not T:
        return sparse.csr_matrix((0, 0), dtype=np.float32)
    vid = _vertex_ids(t)
    return sparse.csr_matrix((np.ones(3 * T, np.float32), (np.repeat(np.arange(T), 3), vid)),
                             shape=(T, int(vid.max()) + 1))


def dilate(ids: np.ndarray, vinc: sparse.csr_matrix, areas: np.ndarray, budget: float,
           allowed: np.ndarray | None = None) -> np.ndarray:
    """``ids`` plus the triangles sharing a vertex with them, smallest first, while the added area
    stays within ``budget`` times the area of ``ids``. vinc: :func:`vertex_incidence`; areas: (T,);
    allowed: (T,) bool, the triangles that may be added (None: all). Returns sorted int32 ids."""
    ids = np.asarray(ids, dtype=np.int64)
    if budget <= 0 or not len(ids):
        return ids.astype(np.int32)
    m = np.zeros(vinc.shape[0], dtype=bool)
    m[ids] = True
    if allowed is None:
        near = _neighbors_of(vinc, m) & ~m
    else:  # only the rows that may join or are held: the work scales with them, not the map
        rows = np.flatnonzero(allowed | m)
        near = np.zeros(len(m), dtype=bool)
        near[rows[_neighbors_of(vinc[rows], m[rows])]] = True
        near &= allowed & ~m
    ring = np.flatnonzero(near)
    ring = ring[np.argsort(areas[ring], kind="stable")]
    m[ring[np.cumsum(areas[ring]) <= budget * float(areas[ids].sum())]] = True
    return np.flatnonzero(m).astype(np.int32)


def _neighbors_of(inc: sparse.csr_matrix, mask: np.ndarray) -> np.ndarray:
    """(T,) bool: triangles sharing a key with a triangle of ``mask``."""
    keys = inc.T @ mask.astype(np.float32)
    return (inc @ (keys > 0).astype(np.float32)) > 0


def _one_sided(one_sided: np.ndarray | None, n: int) -> np.ndarray:
    if one_sided is None:
        return np.zeros(n, dtype=bool)
    m = np.asarray(one_sided, dtype=bool).reshape(-1)
    if len(m) != n:
        raise InputError(f"one_sided has {len(m)} entries for {n} triangles", code="invalid_one_sided")
    return m


def _key(tri: np.ndarray) -> str:
    return hashlib.sha1(tri.tobytes()).hexdigest() + str(tri.shape)


@dataclass
class Scene:
    """What a worker needs to sample visibility of one triangle set.

    rays: Open3D RaycastingScene; tri: (T, 3, 3) float32; parent: (U,) triangle of each sampling
    unit; v0, e1, e2: (U, 3) float32 units as ``v0 + a·e1 + b·e2``; inc: (U, K) unit incidence on
    shared keys (see :func:`adjacency`); normal: (U, 3) float32 ``e1 × e2``; front: (U,) bool, the
    unit can only be seen from its front side (its triangle is in ``one_sided``).
    """

    rays: Any
    tri: np.ndarray
    parent: np.ndarray
    v0: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    inc: sparse.csr_matrix
    normal: np.ndarray
    front: np.ndarray
    #: (T,) bool: the triangle is one-sided; (T, 3) its normal (v1 - v0) x (v2 - v0)
    tfront: np.ndarray | None = None
    tnormal: np.ndarray | None = None
    #: (U, 3) centroid and (U,) radius (farthest vertex) of every unit, once needed
    centres: np.ndarray | None = None
    radii: np.ndarray | None = None
    #: the triangles' :class:`RangeIndex`, once needed (the visibility range)
    ranges: RangeIndex | None = None

    def view(self, units: np.ndarray) -> Scene:
        """The scene with only the sampling units ``units`` (ascending): the same ray-casting scene and
        triangles (ids stay global), the units' arrays cut to them, and their incidence on only the keys
        they use, so that work per unit (adjacency, targeting) scales with the units kept, not the map."""
        inc = self.inc[units]
        keys, local = np.unique(inc.indices, return_inverse=True)
        inc = sparse.csr_matrix((inc.data, local.reshape(-1), inc.indptr), shape=(len(units), len(keys)))
        return Scene(rays=self.rays, tri=self.tri, parent=self.parent[units], v0=self.v0[units], e1=self.e1[units],
                     e2=self.e2[units], inc=inc, normal=self.normal[units], front=self.front[units],
                     tfront=self.tfront, tnormal=self.tnormal, ranges=self.ranges)

    def within(self, lo: np.ndarray, hi: np.ndarray, range_m: float) -> np.ndarray | None:
        """(T,) bool, the triangles within ``range_m`` of box [lo, hi] (:func:`in_range`); None for no limit."""
        if not range_m > 0:
            return None
        if self.ranges is None:
            self.ranges = _range_index(self.tri)
        return self.ranges.mask(lo, hi, range_m)


def scene_for(tri: np.ndarray, one_sided: np.ndarray | None = None, sample_edge_m: float = 4.0,
              bucket_m: float = 2.0) -> Scene:
    """The :class:`Scene` of ``tri`` (T, 3, 3), cached per process (one triangle set at a time).

    one_sided: (T,) bool, triangles that can only be seen from the side of their normal
    ``(v1 - v0) × (v2 - v0)`` (faces of closed, outward-oriented solids such as convex hulls);
    None: every triangle is two-sided.
    """
    import open3d as o3d

    tri = as_triangles(tri)
    front_t = _one_sided(one_sided, len(tri))
    key = _key(tri) + _key(front_t) + f"/{sample_edge_m}/{bucket_m}"
    hit = _SCENES.get(key)
    if hit is not None:
        return hit
    rays = o3d.t.geometry.RaycastingScene()
    if len(tri):
        # own buffer (Dask hands views); open3d's stubs omit the defaults of dtype and device
        verts = o3d.core.Tensor(np.array(tri.reshape(-1, 3), dtype=np.float32, copy=True))  # type: ignore[call-overload]
        faces = o3d.core.Tensor(np.arange(3 * len(tri), dtype=np.uint32).reshape(-1, 3))  # type: ignore[call-overload]  # open3d's stubs omit the defaults of dtype and device
        rays.add_triangles(verts, faces)
    units, parent = subdivide(tri, sample_edge_m)
    e1 = units[:, 1] - units[:, 0]
    e2 = units[:, 2] - units[:, 0]
    entry = Scene(rays=rays, tri=tri, parent=parent, v0=units[:, 0].copy(), e1=e1, e2=e2,
                  inc=adjacency(units, bucket_m), normal=np.cross(e1, e2), front=front_t[parent], tfront=front_t,
                  tnormal=np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    _SCENES.clear()
    _SCENES[key] = entry
    return entry


def first_hits(scene: Any, origins: np.ndarray, dirs: np.ndarray, threads: int = 0) -> np.ndarray:
    """(N,) int64 id of the first triangle each ray hits (-1 for none). origins, dirs: (N, 3)."""
    import open3d as o3d

    if not len(origins):
        return np.zeros(0, dtype=np.int64)
    rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=threads)  # type: ignore[call-overload]  # open3d's stubs omit the defaults of dtype and device
    ids = ans["primitive_ids"].numpy()
    out = ids.astype(np.int64)
    out[ids == _INVALID] = -1
    return out


# ----------------------------------------------------------------------------------------------
# sampling on a box


def _face_geometry(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(6,) areas and (6, 3) centres of the faces of box [lo, hi]; face 2a+s is axis a, side s (0 lo, 1 hi)."""
    ext = hi - lo
    areas = np.zeros(6)
    centres = np.tile((lo + hi) / 2, (6, 1))
    for a in range(3):
        o = [ax for ax in range(3) if ax != a]
        areas[2 * a] = areas[2 * a + 1] = ext[o[0]] * ext[o[1]]
        centres[2 * a, a] = lo[a]
        centres[2 * a + 1, a] = hi[a]
    return areas, centres


def _points_on_faces(lo: np.ndarray, hi: np.ndarray, face: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) uniform points on faces ``face`` (N,) of box [lo, hi]."""
    p = lo + rng.random((len(face), 3)) * (hi - lo)
    a, s = np.divmod(face, 2)
    p[np.arange(len(face)), a] = np.where(s == 1, hi[a], lo[a])
    return p


def uniform_rays(lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` rays leaving box [lo, hi]: origins uniform on its surface, directions cosine-distributed
    about the outward face normal (uniform in the space of lines crossing the surface)."""
    areas, _ = _face_geometry(lo, hi)
    if areas.sum() <= 0:
        face = rng.integers(0, 6, n)
    else:
        face = rng.choice(6, size=n, p=areas / areas.sum())
    o = _points_on_faces(lo, hi, face, rng)
    u1, u2 = rng.random(n), rng.random(n)
    r, phi = np.sqrt(u1), 2 * math.pi * u2
    a, s = np.divmod(face, 2)
    d = np.zeros((n, 3))
    i = np.arange(n)
    d[i, a] = np.sqrt(np.maximum(1 - u1, 0)) * np.where(s == 1, 1.0, -1.0)
    d[i, (a + 1) % 3] = r * np.cos(phi)
    d[i, (a + 2) % 3] = r * np.sin(phi)
    return o, d


def subdivide(triangles: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Sampling units: triangles split by longest-edge bisection until no edge exceeds ``max_edge``.

    triangles: (T, 3, 3). Returns units (U, 3, 3) float32 and parent (U,) int64 triangle ids; the
    units of a triangle tile it exactly.
    """
    cur = np.asarray(triangles, dtype=np.float64)
    par = np.arange(len(cur))
    done: list[tuple[np.ndarray, np.ndarray]] = []
    while len(cur):
        e = np.linalg.norm(np.roll(cur, -1, axis=1) - cur, axis=2)  # edge i: v_i -> v_{i+1}
        longest = np.argmax(e, axis=1)
        ok = e[np.arange(len(cur)), longest] <= max_edge
        done.append((cur[ok], par[ok]))
        cur, par, longest = cur[~ok], par[~ok], longest[~ok]
        if not len(cur):
            break
        i = np.arange(len(cur))
        v0 = cur[i, longest]
        v1 = cur[i, (longest + 1) % 3]
        v2 = cur[i, (longest + 2) % 3]
        mid = 0.5 * (v0 + v1)
        cur = np.concatenate([np.stack([v0, mid, v2], axis=1), np.stack([mid, v1, v2], axis=1)])
        par = np.concatenate([par, par])
    units = np.concatenate([d[0] for d in done]) if done else np.zeros((0, 3, 3))
    parent = np.concatenate([d[1] for d in done]) if done else np.zeros(0, np.int64)
    order = np.argsort(parent, kind="stable")
    return units[order].astype(np.float32), parent[order]


def points_on_triangles(v0: np.ndarray, e1: np.ndarray, e2: np.ndarray, tids: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
    """(N, 3) float32 uniform random points on triangles ``v0 + a·e1 + b·e2`` of ids ``tids``."""
    n = len(tids)
    s = np.sqrt(rng.random(n, dtype=np.float32))
    r2 = rng.random(n, dtype=np.float32)
    a = (s * (1 - r2))[:, None]
    b = (s * r2)[:, None]
    return v0[tids] + a * e1[tids] + b * e2[tids]


def targeted_rays(lo: np.ndarray, hi: np.ndarray, v0: np.ndarray, e1: np.ndarray, e2: np.ndarray,
                  tids: np.ndarray, k: int, rng: np.random.Generator, *, front_only: np.ndarray | None = None,
                  pool: np.ndarray | None = None, pool_share: float = 0.5, jitter: float = 0.25,
                  tries: int = 3, normal: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``k`` rays per triangle in ``tids`` (given as ``v0 + a·e1 + b·e2``) from the box toward it.

    Each ray aims at a random point q of its triangle and picks a side of the triangle's plane:
    the front (the side of ``e1 × e2``) when ``front_only[tid]``, else at random among the sides
    the box reaches. Its origin is a random point on a box face whose outer side holds q (of the
    at most three, one chosen with probability proportional to its area times q's distance from
    its plane: its solid angle at q up to a common factor), drawn again up to ``tries`` times
    until it lies on the chosen side; failing that, the box corner farthest on that side. With a
    ``pool`` (P, 3) of origins of recent successful rays, a ``pool_share`` of the rays start at a
    pool origin moved by up to ``jitter`` of the box size per axis (clamped to the box): rays near
    rays that found something find more (visibility is coherent in ray space).
    ``normal``: the (U, 3) ``e1 × e2`` if already known. Compiled with numba; the random stream
    is seeded from ``rng``, so the rays are a function of ``rng``'s state.
    Returns origins (N, 3), directions (N, 3) = q - origin (float32).
    """
    tids = np.ascontiguousarray(tids, dtype=np.int64)
    if normal is None:
        normal = np.cross(e1, e2)
    fo = np.zeros(len(v0), dtype=np.bool_) if front_only is None else np.ascontiguousarray(front_only, dtype=np.bool_)
    pl = np.zeros((0, 3), np.float32) if pool is None else np.ascontiguousarray(pool, dtype=np.float32)
    seed = int(rng.integers(0, 2**62))
    return _targeted_kernel()(np.asarray(lo, np.float32), np.asarray(hi, np.float32),
                              np.ascontiguousarray(v0, np.float32), np.ascontiguousarray(e1, np.float32),
                              np.ascontiguousarray(e2, np.float32), np.ascontiguousarray(normal, np.float32),
                              tids, int(k), fo, pl, float(pool_share), float(jitter), int(tries), seed)


_KERNEL: list[Any] = []


def _targeted_kernel() -> Any:
    """The numba kernel of :func:`targeted_rays` (compiled on first use, cached on disk)."""
    if _KERNEL:
        return _KERNEL[0]
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(lo, hi, v0, e1, e2, nrm, tids, k, front_only, pool, pool_share, jitter, tries, seed):
        np.random.seed(seed)
        n = len(tids) * k
        o = np.zeros((n, 3), np.float32)
        d = np.zeros((n, 3), np.float32)
        ext = hi - lo
        area = np.array([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]], np.float32)
        q = np.zeros(3, np.float32)
        cp = np.zeros(3, np.float32)
        cn = np.zeros(3, np.float32)
        w = np.zeros(3, np.float32)
        cand = np.zeros(3, np.float32)
        npool = pool.shape[0]
        for r in range(n):
            t = tids[r // k]
            s = np.sqrt(np.random.random())
            u2 = np.random.random()
            a = s * (1.0 - u2)
            b = s * u2
            for x in range(3):
                q[x] = v0[t, x] + a * e1[t, x] + b * e2[t, x]
                if nrm[t, x] > 0:
                    cp[x] = hi[x]
                    cn[x] = lo[x]
                else:
                    cp[x] = lo[x]
                    cn[x] = hi[x]
            dp = 0.0
            dn = 0.0
            for x in range(3):
                dp += (cp[x] - q[x]) * nrm[t, x]
                dn += (cn[x] - q[x]) * nrm[t, x]
            reach_pos = dp > 0
            reach_neg = dn < 0 and not front_only[t]
            coin = np.random.random() < 0.5
            side_pos = reach_pos and (coin or not reach_neg)
            sign = 1.0 if side_pos else -1.0
            for x in range(3):
                o[r, x] = cp[x] if side_pos else cn[x]
            if reach_pos or reach_neg:
                if npool > 0 and pool_share > 0 and np.random.random() < pool_share:
                    j = np.random.randint(0, npool)
                    for x in range(3):
                        v = pool[j, x] + (np.random.random() - 0.5) * 2.0 * jitter * ext[x]
                        o[r, x] = min(max(v, lo[x]), hi[x])
                else:
                    tot = 0.0
                    for x in range(3):
                        w[x] = max(max(q[x] - hi[x], lo[x] - q[x]), 0.0) * area[x]
                        tot += w[x]
                    if tot <= 0:
                        for x in range(3):
                            w[x] = 1.0
                        tot = 3.0
                    for _ in range(tries):
                        u = np.random.random() * tot
                        ax = 0 if u < w[0] else (1 if u < w[0] + w[1] else 2)
                        for x in range(3):
                            cand[x] = lo[x] + np.random.random() * ext[x]
                        cand[ax] = hi[ax] if q[ax] - hi[ax] > 0 else lo[ax]
                        dot = 0.0
                        for x in range(3):
                            dot += (cand[x] - q[x]) * nrm[t, x]
                        if dot * sign > 0:
                            for x in range(3):
                                o[r, x] = cand[x]
                            break
            for x in range(3):
                d[r, x] = q[x] - o[r, x]
        return o, d

    _KERNEL.append(kernel)
    return kernel


# ----------------------------------------------------------------------------------------------
# one cell


class _Sampler:
    """The state of sampling one box [lo, hi] (already guarded) in a scene: what is found, the rays
    cast, and the origins of the last rays that found something (the pool of adaptive rounds)."""

    def __init__(self, sc: Scene, lo: np.ndarray, hi: np.ndarray, params: PvsParams, rng: np.random.Generator,
                 known: np.ndarray | None, eligible: np.ndarray | None = None, narrow: bool = True,
                 near: np.ndarray | None = None):
        T = len(sc.tri)
        if sc.tfront is None or sc.tnormal is None:
            sc.tfront = np.zeros(T, dtype=bool)
            sc.tfront[sc.parent[sc.front]] = True
            sc.tnormal = np.cross(sc.tri[:, 1] - sc.tri[:, 0], sc.tri[:, 2] - sc.tri[:, 0])
        if near is None:  # (given: ``sc.within(lo, hi, params.range_m)``, already computed)
            near = sc.within(lo, hi, params.range_m)
        if near is not None:
            eligible = near if eligible is None else eligible & near
            if narrow:  # only the units in range: the sampler's scene is their view (:meth:`Scene.view`)
                sc = sc.view(np.flatnonzero(near[sc.parent]))
                near = None
        #: the scene sampled (with ``narrow`` and a range: the view of the units in range)
        self.sc, self.lo, self.hi, self.params, self.rng = sc, lo, hi, params, rng
        #: (T,) bool, the triangles that may join (None: all): ``eligible`` within the visibility range
        self.eligible = eligible
        assert sc.tfront is not None and sc.tnormal is not None
        self.front_t: np.ndarray = sc.tfront
        self.tnormal: np.ndarray = sc.tnormal
        self.any_front = bool(self.front_t.any())
        self.found = np.zeros(T, dtype=bool)
        if known is not None and len(known):
            self.found[known] = True
        #: units the box can see (a one-sided unit only if the box reaches its front) and may take
        if near is None:
            c_pos = np.where(sc.normal > 0, hi.astype(np.float32), lo.astype(np.float32))
            self.alive = ~sc.front | (((c_pos - sc.v0) * sc.normal).sum(axis=1) > 0)
        else:  # only the units in range are tested (a big map's scene holds millions)
            units = np.flatnonzero(near[sc.parent])
            normal = sc.normal[units]
            c_pos = np.where(normal > 0, hi.astype(np.float32), lo.astype(np.float32))
            self.alive = np.zeros(len(sc.parent), dtype=bool)
            self.alive[units] = ~sc.front[units] | (((c_pos - sc.v0[units]) * normal).sum(axis=1) > 0)
        self.rays = 0
        self.pool = np.zeros((0, 3), dtype=np.float32)

    def cast(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Cast rays; returns the (T,) mask of triangles they found first (and marks them found)."""
        sc, found, front_t = self.sc, self.found, self.front_t
        self.rays += len(o)
        h = first_hits(sc.rays, o, d, self.params.ray_threads)
        ok = h >= 0
        if self.any_front:  # a one-sided triangle hit on its back is not seen
            back = ok.copy()
            back[ok] = front_t[h[ok]] & ((d[ok] * self.tnormal[h[ok]]).sum(axis=1) > 0)
            ok &= ~back
        fresh = ok.copy()
        fresh[ok] = ~found[h[ok]] if self.eligible is None else ~found[h[ok]] & self.eligible[h[ok]]
        new = np.zeros(len(found), dtype=bool)
        new[h[fresh]] = True
        found[new] = True
        if fresh.any():
            self.pool = o[fresh].astype(np.float32)
        return new

    def target(self, units: np.ndarray, k: int, with_pool: bool) -> np.ndarray:
        """``k`` targeted rays per unit of the scene (:func:`targeted_rays`); returns :meth:`cast`'s mask."""
        if not len(units) or not k:
            return np.zeros(len(self.found), dtype=bool)
        sc, p = self.sc, self.params
        return self.cast(*targeted_rays(self.lo, self.hi, sc.v0, sc.e1, sc.e2, units, k, self.rng, front_only=sc.front,
                                        normal=sc.normal, pool=self.pool if with_pool else None,
                                        pool_share=p.pool_share, jitter=p.pool_jitter))

    def adapt(self, new: np.ndarray) -> None:
        """Adaptive rounds: the not-yet-found units adjacent to newly found triangles get more rays."""
        sc, p = self.sc, self.params
        for _ in range(p.adaptive_rounds):
            if not new.any() or not p.adaptive_rays:
                break
            near = _neighbors_of(sc.inc, new[sc.parent]) & ~self.found[sc.parent] & self.alive
            if self.eligible is not None:
                near &= self.eligible[sc.parent]
            new = self.target(np.flatnonzero(near), p.adaptive_rays, True)

    def beyond(self, known: np.ndarray | None) -> np.ndarray:
        """Sorted int32 ids found, without ``known``."""
        ids = np.flatnonzero(self.found)
        if known is not None and len(known):
            ids = np.setdiff1d(ids, known)
        return ids.astype(np.int32)


def _sample_cell(sc: Scene, lo: np.ndarray, hi: np.ndarray, params: PvsParams, rng: np.random.Generator,
                 candidates: np.ndarray | None, known: np.ndarray | None, narrow: bool = True) -> tuple[np.ndarray, int]:
    """Triangles found from box [lo, hi] (already guarded) and the rays cast.

    candidates None: the first PVS (uniform rays, initial targeted rays, adaptive rounds).
    Otherwise a coherence pass: the units of ``candidates`` get ``neighbor_rays`` each (then
    adaptive rounds), given the ``known`` PVS; only triangles beyond ``known`` are returned.
    One-sided units whose front the box cannot reach are never targeted. ``narrow``: with a visibility
    range, sample the view of the units in range (:meth:`Scene.view`; the same rays and result).
    """
    s = _Sampler(sc, lo, hi, params, rng, known, narrow=narrow)
    sc = s.sc
    T = len(sc.tri)
    if candidates is None:
        new = np.zeros(T, dtype=bool)
        if params.uniform_rays:
            new |= s.cast(*uniform_rays(lo, hi, params.uniform_rays, rng))
        new |= s.target(np.flatnonzero(~s.found[sc.parent] & s.alive), params.initial_rays, False)
    else:
        want = np.zeros(T, dtype=bool)
        want[candidates] = True
        want &= ~s.found
        new = s.target(np.flatnonzero(want[sc.parent] & s.alive), params.neighbor_rays, False)
    s.adapt(new)
    return s.beyond(known), s.rays


@dataclass(frozen=True)
class _Task:
    """One chunk of cells; the triangles travel beside it, once per worker (``Executor.map``'s ``shared``)."""

    lo: np.ndarray  # (n, 3) guarded boxes
    hi: np.ndarray
    index: np.ndarray  # (n,) cell positions (seed the random streams)
    candidates: list[np.ndarray] | None
    known: list[np.ndarray] | None
    params: PvsParams
    pass_no: int
    #: the last pass: the task also dilates its cells' PVS and applies ``finish`` (the unguarded boxes
    #: ``cell_lo``, ``cell_hi`` are for it), so the sets need not travel back for either
    final: bool = False
    cell_lo: np.ndarray | None = None
    cell_hi: np.ndarray | None = None


#: ``finish(finish_shared, triangles, pvs, lo, hi) -> per cell values``: work on each cell's final PVS
#: (``triangles`` as given to :func:`compute_pvs_result`, ``lo``/``hi`` (n, 3) the cells' own boxes)
Finish = Callable[[Any, np.ndarray, list[np.ndarray], np.ndarray, np.ndarray], list[Any]]


def _run_task(shared: tuple, task: _Task
              ) -> tuple[list[np.ndarray], list[int], list[np.ndarray] | None, list[Any] | None, float]:
    """Sample the cells of ``task`` in the scene of ``shared = (triangles, one_sided[, finish,
    finish_shared])`` (built once per process and kept: :func:`scene_for`); a ``final`` task also dilates
    and finishes them. Returns per cell the PVS, rays, dilated (or None) and finished (or None), and the
    seconds ``finish`` took."""
    tri_in, one_sided = shared[0], shared[1]
    tri = as_triangles(tri_in)
    p = task.params
    sc = scene_for(tri, one_sided, p.sample_edge_m, p.adjacency_m)
    out: list[np.ndarray] = []
    rays: list[int] = []
    for j in range(len(task.index)):
        rng = np.random.default_rng([p.seed, int(task.index[j]), task.pass_no])
        cand = None if task.candidates is None else task.candidates[j]
        known = None if task.known is None else task.known[j]
        ids, n = _sample_cell(sc, task.lo[j], task.hi[j], p, rng, cand, known)
        out.append(ids)
        rays.append(n)
    if not task.final:
        return out, rays, None, None, 0.0
    out, dilated, finished, secs = _close(shared, sc.tri, _one_sided(one_sided, len(sc.tri)), out, task.lo, task.hi,
                                          task.cell_lo, task.cell_hi, p)
    return out, rays, dilated, finished, secs


def _close(shared: tuple, tri: np.ndarray, front: np.ndarray, pvs: list[np.ndarray], lo: np.ndarray, hi: np.ndarray,
           cell_lo: np.ndarray | None, cell_hi: np.ndarray | None, p: PvsParams
           ) -> tuple[list[np.ndarray], list[np.ndarray], list[Any] | None, float]:
    """The end of a chunk of cells' sampling: the dilation of their PVS (guarded boxes ``lo``, ``hi``),
    then ``finish`` of ``shared = (triangles, one_sided[, finish, finish_shared])`` on the final sets
    (their own boxes ``cell_lo``, ``cell_hi``). Returns (final PVS, dilated, finished or None, finish seconds)."""
    dilated = [np.zeros(0, np.int32)] * len(pvs)
    if p.dilate_budget > 0:
        grown = _dilate_chunk((tri, front), (pvs, lo, hi, p.dilate_budget, p.range_m))
        dilated = [np.setdiff1d(g, ids).astype(np.int32) for g, ids in zip(grown, pvs, strict=True)]
        pvs = grown
    finished, t0 = None, time.perf_counter()
    if len(shared) > 2 and shared[2] is not None:
        finished = shared[2](shared[3], shared[0], pvs, cell_lo, cell_hi)
    return pvs, dilated, finished, time.perf_counter() - t0


def _close_chunk(shared: tuple, item: tuple) -> tuple[list[np.ndarray], list[np.ndarray], list[Any] | None, float]:
    """:func:`_close` as an executor item ``(pvs, lo, hi, cell_lo, cell_hi, params)`` (after coherence passes)."""
    pvs, lo, hi, cell_lo, cell_hi, p = item
    tri = as_triangles(shared[0])
    return _close(shared, tri, _one_sided(shared[1], len(tri)), pvs, lo, hi, cell_lo, cell_hi, p)


_DILATION: dict[str, tuple[sparse.csr_matrix, np.ndarray, np.ndarray, str]] = {}


def _dilation_data(tri: np.ndarray, front: np.ndarray) -> tuple[sparse.csr_matrix, np.ndarray, np.ndarray, str]:
    """Vertex incidence, areas, normals and content key of ``tri`` (its :func:`_range_index` key; kept
    per process for the last triangle set)."""
    key = _key(tri) + _key(front)
    hit = _DILATION.get(key)
    if hit is None:
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).astype(np.float64)
        hit = (vertex_incidence(tri), triangle_areas(tri), normal, _key(tri))
        _DILATION.clear()
        _DILATION[key] = hit
    return hit


def _reachable(tri: np.ndarray, front: np.ndarray, normal: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """(T,) bool: the triangles box [lo, hi] can see a side of (a one-sided one only from its front);
    None when every triangle is two-sided."""
    if not front.any():
        return None
    corner = np.where(normal > 0, hi, lo)
    reach: np.ndarray = ~front | (((corner - tri[:, 0]) * normal).sum(axis=1) > 0)
    return reach


def _may_dilate(tri: np.ndarray, front: np.ndarray, data: tuple, lo: np.ndarray, hi: np.ndarray,
                range_m: float) -> np.ndarray | None:
    """(T,) bool, the triangles the dilation may add for box [lo, hi]: those it can see a side of
    (:func:`_reachable`) within the visibility range; None for all."""
    _vinc, _areas, normal, key = data
    reach = _reachable(tri, front, normal, lo, hi)
    if range_m > 0:
        near = _range_index(tri, key).mask(lo, hi, range_m)
        reach = near if reach is None else reach & near
    return reach


def _dilate_chunk(shared: tuple[np.ndarray, np.ndarray],
                  item: tuple[list[np.ndarray], np.ndarray, np.ndarray, float, float]) -> list[np.ndarray]:
    """:func:`dilate` of a chunk of cells' PVS (``item = (pvs, lo, hi, budget, range_m)``, guarded boxes) in
    the scene ``shared = (triangles, one_sided)``; its vertex incidence, areas, normals and boxes are kept
    per process."""
    tri, front = shared
    data = _dilation_data(tri, front)
    vinc, areas = data[0], data[1]
    pvs, lo, hi, budget, range_m = item
    return [dilate(ids, vinc, areas, budget, _may_dilate(tri, front, data, lo[i], hi[i], range_m))
            for i, ids in enumerate(pvs)]


def _boxes(cells: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([np.asarray(c.min, dtype=np.float64) for c in cells]).reshape(-1, 3)
    hi = np.array([np.asarray(c.max, dtype=np.float64) for c in cells]).reshape(-1, 3)
    if (hi < lo).any():
        raise InputError("a cell has max below min", code="invalid_cells")
    return lo, hi


def _guarded(cells: Sequence[Any], params: PvsParams, stream_index: Sequence[int] | None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells' boxes enlarged by ``guard_m`` and each cell's stream index (default: its position)."""
    lo, hi = _boxes(cells)
    n = len(cells)
    streams = np.arange(n) if stream_index is None else np.asarray(stream_index, dtype=np.int64).reshape(n)
    return lo - params.guard_m, hi + params.guard_m, streams


@contextmanager
def _executing(executor: Executor | None) -> Iterator[Executor]:
    """``executor``, or a default one made and closed here (one passed in is not closed)."""
    if executor is not None:
        yield executor
        return
    ex = default_executor()
    try:
        yield ex
    finally:
        ex.close()


def _map_tasks(ex: Executor, shared: tuple[np.ndarray, np.ndarray], tasks: list[_Task],
               progress: Callable[[float], None] | None, start: float, end: float) -> list[Any]:
    """``_run_task(shared, task)`` for every task through ``ex``, progress from ``start`` to ``end`` as they finish."""
    report = None if progress is None else (lambda f: progress(start + (end - start) * f))
    return map_items(ex, _run_task, tasks, shared=shared, progress=report)


def chunks_of(n: int, chunk_cells: int, workers: int) -> list[np.ndarray]:
    """The positions ``0..n-1`` cut into consecutive tasks (``workers.executor.guided_sizes``): full ones
    of at most ``chunk_cells`` cells, fewer when that leaves under four tasks per worker (so a lost
    worker's share is small), then shrinking ones, so the workers end a map together. The PVS does not
    depend on them (each cell has its own random stream)."""
    ends = np.cumsum([0, *guided_sizes(n, chunk_cells, workers)])
    return [np.arange(a, b) for a, b in zip(ends[:-1].tolist(), ends[1:].tolist(), strict=True)]


def _candidates(fresh: Sequence[np.ndarray], pvs: Sequence[np.ndarray], nbrs: Sequence[Sequence[int]],
                n_tri: int) -> list[np.ndarray]:
    """Per cell i, the sorted ids that its neighbours found last pass (``fresh``) and ``pvs[i]`` lacks:
    ``np.setdiff1d`` of their union and ``pvs[i]``, through one scratch mask over the triangles (no
    sort of the neighbours' ids, which mostly are in ``pvs[i]`` already; the coherence pass's serial
    step in the caller, between two maps)."""
    mark = np.zeros(n_tri, bool)
    out = []
    for i, near_ids in enumerate(nbrs):
        near = [fresh[j] for j in near_ids if len(fresh[j])]
        if not near:
            out.append(np.zeros(0, np.int32))
            continue
        ids = np.concatenate(near)
        mark[ids] = True
        mark[pvs[i]] = False  # marked now: exactly the candidates
        new = ids[mark[ids]]  # the candidates, with repeats
        # sorted and unique: a scan of the mask when that is cheaper than sorting them
        found = np.flatnonzero(mark) if 16 * len(new) >= n_tri else np.unique(new)
        mark[ids] = False
        out.append(found.astype(np.int32, copy=False))
    return out


def compute_pvs_result(cells: Sequence[Any], triangles: np.ndarray, params: PvsParams = PvsParams(),
                       executor: Executor | None = None, *, one_sided: np.ndarray | None = None,
                       progress: Callable[[float], None] | None = None,
                       stream_index: Sequence[int] | None = None,
                       finish: Finish | None = None, finish_shared: Any = None) -> PvsResult:
    """:func:`compute_pvs` with its ray counts (see :class:`PvsResult`); ``progress(fraction)`` is
    called as chunks finish (the first pass is reported as 0..0.85, coherence passes after it).
    ``stream_index``: per cell, the index seeding its random streams (default: its position in
    ``cells``), so a subset of a decomposition's cells samples as the whole decomposition would.
    ``finish`` (a module-level function: :data:`Finish`) runs on each chunk's final PVS where it was
    sampled, with ``finish_shared`` sent once per worker; its values are ``PvsResult.finished``. Without
    coherence passes the first pass's tasks also dilate and finish their cells, so no PVS travels
    between the executor and the caller but the final one."""
    _check(params)
    tri = as_triangles(triangles)
    front = _one_sided(one_sided, len(tri))
    n = len(cells)
    if n == 0:
        return PvsResult(pvs=[], rays=np.zeros(0, np.int64), found_by_pass=[], dilated=[],
                         finished=None if finish is None else [])
    lo, hi, streams = _guarded(cells, params, stream_index)
    cell_lo, cell_hi = _boxes(cells)
    pos = {int(c.id): i for i, c in enumerate(cells)}
    nbrs = [[pos[j] for j in c.neighbors if j in pos] for c in cells]
    fused = params.coherence_passes == 0
    with _executing(executor) as ex:
        given = np.asarray(triangles) if finish is not None else tri
        shared: tuple = (given, front) if finish is None else (given, front, finish, finish_shared)
        chunks = chunks_of(n, params.chunk_cells, parallelism(ex))
        res = _map_tasks(ex, shared, [_Task(lo[c], hi[c], streams[c], None, None, params, 0, fused, cell_lo[c], cell_hi[c])
                                      for c in chunks], progress, 0.0, 0.85)
        pvs = [ids for r in res for ids in r[0]]
        rays = np.array([k for r in res for k in r[1]], dtype=np.int64)
        if fused:
            dilated = [d for r in res for d in r[2]]
            finished = None if finish is None else [v for r in res for v in r[3]]
            sampled = int(sum(len(p) - len(d) for p, d in zip(pvs, dilated, strict=True)))
            return PvsResult(pvs=pvs, rays=rays, found_by_pass=[sampled], dilated=dilated, finished=finished,
                             finish_s=float(sum(r[4] for r in res)))
        found_by_pass = [int(sum(len(p) for p in pvs))]
        fresh = pvs
        for pass_no in range(1, params.coherence_passes + 1):
            cand = _candidates(fresh, pvs, nbrs, len(tri))
            work = [i for i in range(n) if len(cand[i])]
            if not work:
                break
            wchunks = [np.asarray(work)[c] for c in chunks_of(len(work), params.chunk_cells, parallelism(ex))]
            base = 0.85 + 0.15 * (pass_no - 1) / params.coherence_passes
            res = _map_tasks(ex, shared, [_Task(lo[c], hi[c], streams[c], [cand[i] for i in c], [pvs[i] for i in c], params,
                                                pass_no) for c in wchunks],
                             progress, base, base + 0.15 / params.coherence_passes)
            fresh = [np.zeros(0, np.int32)] * n
            added = 0
            for c, r in zip(wchunks, res, strict=True):
                for i, ids, k in zip(c, r[0], r[1], strict=True):
                    rays[i] += k
                    if len(ids):  # sorted, unique and beyond pvs[i] (_Sampler.beyond): a merge
                        pvs[i] = np.insert(pvs[i], np.searchsorted(pvs[i], ids), ids).astype(np.int32, copy=False)
                        fresh[i] = ids
                        added += len(ids)
            found_by_pass.append(added)
            if not added:
                break
        dilated = [np.zeros(0, np.int32)] * n
        finished = None
        finish_s = 0.0
        if params.dilate_budget > 0 or finish is not None:  # one map: the dilation, then finish
            spans = [(int(c[0]), int(c[-1]) + 1) for c in chunks_of(n, params.chunk_cells * 4, parallelism(ex))]
            items = [(pvs[a:b], lo[a:b], hi[a:b], cell_lo[a:b], cell_hi[a:b], params) for a, b in spans]
            parts = map_items(ex, _close_chunk, items, shared=shared)
            pvs = [g for part in parts for g in part[0]]
            dilated = [d for part in parts for d in part[1]]
            if finish is not None:
                finished = [v for part in parts for v in part[2] or []]
            finish_s = float(sum(part[3] for part in parts))
    return PvsResult(pvs=pvs, rays=rays, found_by_pass=found_by_pass, dilated=dilated, finished=finished,
                     finish_s=finish_s)


def compute_pvs(cells: Sequence[Any], triangles: np.ndarray, params: PvsParams = PvsParams(),
                executor: Executor | None = None, *, one_sided: np.ndarray | None = None) -> list[np.ndarray]:
    """Per cell (in the order of ``cells``), the sorted int32 ids of the triangles potentially visible
    from anywhere inside it.

    cells: objects with ``id``, ``min`` (3,), ``max`` (3,), ``neighbors`` (e.g. ``navcells.Cell``),
    boxes of free space (no triangle inside); triangles: (T, 3, 3) map-local metres. ``executor``
    runs the chunks (default: :func:`workers.executor.default_executor`). ``one_sided`` (T,) marks
    triangles seen only from their normal's side (see :func:`scene_for`). Every listed triangle is
    seen by some ray from the cell enlarged by ``guard_m``, or shares a vertex with one (the
    ``dilate_budget``); how many visible triangles are missed is measured by
    :func:`workers.evaluate.reference_hits` and :func:`workers.evaluate.recall` (bench/navcells.py).
    """
    return compute_pvs_result(cells, triangles, params, executor, one_sided=one_sided).pvs


# ----------------------------------------------------------------------------------------------
# updating a PVS after the triangles changed

#: the pass number seeding the random streams of :func:`update_pvs` (the first PVS is pass 0, coherence
#: passes 1, 2, ...)
UPDATE_PASS = 1000
_HOLES: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}


def _hole_units(holes: np.ndarray, sample_edge_m: float) -> tuple[np.ndarray, ...]:
    """Sampling units of the removed triangles ``holes`` (H, 3, 3): parent, v0, e1, e2, normal (kept per process)."""
    key = _key(holes) + f"/{sample_edge_m}"
    hit = _HOLES.get(key)
    if hit is None:
        units, parent = subdivide(holes, sample_edge_m)
        e1 = units[:, 1] - units[:, 0]
        e2 = units[:, 2] - units[:, 0]
        hit = (parent, units[:, 0].copy(), e1, e2, np.cross(e1, e2), np.zeros(len(units), np.bool_))
        _HOLES.clear()
        _HOLES[key] = hit
    return hit


_SHADOW: list[Any] = []


def _shadow_kernel() -> Any:
    """The numba kernel of :func:`in_shadow` (compiled on first use, cached on disk)."""
    if _SHADOW:
        return _SHADOW[0]
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(lo, hi, hlo, hhi, cent, rad, cand):
        out = np.zeros(len(cent), np.bool_)
        bc = np.zeros((4, 2))
        ax = np.zeros((6, 2))
        for u in range(len(cent)):
            if not cand[u]:
                continue
            for k in range(len(hlo)):
                hit = True
                for plane in range(3):  # XY, XZ, YZ: each projection of a segment through H meets H's
                    i = 0 if plane < 2 else 1
                    j = 1 if plane == 0 else 2
                    qx, qy = cent[u, i], cent[u, j]
                    bc[0, 0], bc[0, 1] = lo[i], lo[j]
                    bc[1, 0], bc[1, 1] = hi[i], lo[j]
                    bc[2, 0], bc[2, 1] = hi[i], hi[j]
                    bc[3, 0], bc[3, 1] = lo[i], hi[j]
                    ax[0, 0], ax[0, 1] = 1.0, 0.0
                    ax[1, 0], ax[1, 1] = 0.0, 1.0
                    na = 2
                    for c in range(4):
                        dx, dy = bc[c, 0] - qx, bc[c, 1] - qy
                        nrm = np.sqrt(dx * dx + dy * dy)
                        if nrm > 1e-9:
                            ax[na, 0], ax[na, 1] = -dy / nrm, dx / nrm
                            na += 1
                    cx, cy = 0.5 * (hlo[k, i] + hhi[k, i]), 0.5 * (hlo[k, j] + hhi[k, j])
                    ex, ey = 0.5 * (hhi[k, i] - hlo[k, i]), 0.5 * (hhi[k, j] - hlo[k, j])
                    for a in range(na):
                        axx, axy = ax[a, 0], ax[a, 1]
                        pmin = qx * axx + qy * axy
                        pmax = pmin
                        for c in range(4):
                            v = bc[c, 0] * axx + bc[c, 1] * axy
                            pmin = min(pmin, v)
                            pmax = max(pmax, v)
                        hc = cx * axx + cy * axy
                        hw = ex * abs(axx) + ey * abs(axy) + rad[u]
                        if pmax < hc - hw or pmin > hc + hw:
                            hit = False  # a separating axis: no segment from the box to q meets H here
                            break
                    if not hit:
                        break
                if hit:
                    out[u] = True
                    break
        return out

    _SHADOW.append(kernel)
    return kernel


def in_shadow(lo: np.ndarray, hi: np.ndarray, hole_lo: np.ndarray, hole_hi: np.ndarray, centres: np.ndarray,
              radii: np.ndarray, candidates: np.ndarray | None = None) -> np.ndarray:
    """(U,) bool: the discs of radius ``radii`` around ``centres`` (U, 3) that some segment from box
    [lo, hi] to them passes through one of the boxes ``hole_lo``/``hole_hi`` (K, 3) on the way,
    tested (exactly, per projection) in the XY, XZ and YZ projections: a segment meeting a box meets
    it in every projection, so every such point is flagged (and a few that are not: the test is
    conservative). ``candidates``: (U,) bool, the points to test (default all)."""
    cand = np.ones(len(centres), np.bool_) if candidates is None else np.ascontiguousarray(candidates, np.bool_)
    if not len(hole_lo):
        return np.zeros(len(centres), bool)
    out: np.ndarray = _shadow_kernel()(np.asarray(lo, np.float64), np.asarray(hi, np.float64),
                                       np.ascontiguousarray(hole_lo, np.float64), np.ascontiguousarray(hole_hi, np.float64),
                                       np.ascontiguousarray(centres, np.float64), np.ascontiguousarray(radii, np.float64),
                                       cand)
    return out


@dataclass(frozen=True)
class _UpdateTask:
    """A chunk of cells to update: guarded boxes, stream indices, per cell its kept PVS and the ids (into
    the shared ``holes``) of the removed triangles its old PVS held."""

    lo: np.ndarray
    hi: np.ndarray
    index: np.ndarray
    known: list[np.ndarray]
    holes: list[np.ndarray]
    params: PvsParams


def _unit_discs(sc: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Centroid (U, 3) and radius (U,) (farthest vertex) of every sampling unit of ``sc`` (kept on it)."""
    if sc.centres is None or sc.radii is None:
        v = np.stack([sc.v0, sc.v0 + sc.e1, sc.v0 + sc.e2], axis=1).astype(np.float64)
        sc.centres = v.mean(axis=1)
        sc.radii = np.linalg.norm(v - sc.centres[:, None], axis=2).max(axis=1)
    return sc.centres, sc.radii


def _update_task(shared: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], task: _UpdateTask
                 ) -> tuple[list[np.ndarray], list[int], list[np.ndarray]]:
    """Per cell of ``task``: the triangles found beyond its kept PVS, the rays cast and the triangles the
    dilation added (``shared = (triangles, one_sided, targets, holes)``, see :func:`update_pvs`)."""
    tri, one_sided, targets, holes, hole_group = shared
    p = task.params
    sc = scene_for(tri, one_sided, p.sample_edge_m, p.adjacency_m)
    centres, radii = _unit_discs(sc)
    holes64 = np.asarray(holes, np.float64).reshape(-1, 3, 3)
    h_parent, h_v0, h_e1, h_e2, h_normal, h_front = _hole_units(as_triangles(holes), p.sample_edge_m)
    front = _one_sided(one_sided, len(sc.tri))
    data = _dilation_data(sc.tri, front)
    vinc, areas = data[0], data[1]
    want = np.zeros(len(sc.tri), dtype=bool)
    want[np.asarray(targets, np.int64)] = True
    found_out, rays, dilated = [], [], []
    for j in range(len(task.index)):
        rng = np.random.default_rng([p.seed, int(task.index[j]), UPDATE_PASS])
        known = task.known[j]
        seen = np.asarray(task.holes[j], np.int64)
        mine = np.flatnonzero(np.isin(h_parent, seen))
        # what may join: the targets, and what the removed triangles may have hidden (the units behind a
        # group of the holes the cell saw, as seen from the cell)
        eligible = want.copy()
        behind = np.zeros(len(sc.parent), dtype=bool)
        near = sc.within(task.lo[j], task.hi[j], p.range_m)  # None: no range
        if len(mine):
            groups = hole_group[seen]
            hlo = np.array([holes64[seen[groups == g]].reshape(-1, 3).min(axis=0) for g in np.unique(groups)])
            hhi = np.array([holes64[seen[groups == g]].reshape(-1, 3).max(axis=0) for g in np.unique(groups)])
            free = np.ones(len(sc.tri), dtype=bool)
            free[known] = False
            if near is not None:  # out of range nothing may join: only the units in range are tested
                free &= near
            behind = in_shadow(task.lo[j], task.hi[j], hlo, hhi, centres, radii, free[sc.parent])
            eligible[sc.parent[behind]] = True
        s = _Sampler(sc, task.lo[j], task.hi[j], p, rng, known, eligible, narrow=False, near=near)
        held = s.found.copy()
        new = s.target(np.flatnonzero((want & ~held)[sc.parent] & s.alive), p.initial_rays, False)
        if len(mine) and p.initial_rays:
            new |= s.target(np.flatnonzero(behind & s.alive), p.initial_rays, False)
            # rays through where a removed triangle was: whatever they hit first is seen through it
            new |= s.cast(*targeted_rays(task.lo[j], task.hi[j], h_v0, h_e1, h_e2, mine, p.initial_rays, rng,
                                         front_only=h_front, normal=h_normal))
        s.adapt(new)
        ids = np.flatnonzero(s.found & ~held).astype(np.int32)
        grown = np.zeros(0, np.int32)
        if p.dilate_budget > 0 and len(ids):
            allowed = eligible.copy()
            allowed[known] = False
            reach = _may_dilate(sc.tri, front, data, task.lo[j], task.hi[j], p.range_m)
            if reach is not None:
                allowed &= reach
            grown = np.setdiff1d(dilate(ids, vinc, areas, p.dilate_budget, allowed), ids).astype(np.int32)
        found_out.append(ids)
        rays.append(s.rays)
        dilated.append(grown)
    return found_out, rays, dilated


def update_pvs(cells: Sequence[Any], triangles: np.ndarray, known: Sequence[np.ndarray], targets: np.ndarray,
               holes: np.ndarray, hole_ids: Sequence[np.ndarray], params: PvsParams = PvsParams(),
               executor: Executor | None = None, *, hole_group: np.ndarray | None = None,
               one_sided: np.ndarray | None = None,
               progress: Callable[[float], None] | None = None,
               stream_index: Sequence[int] | None = None) -> PvsResult:
    """The PVS of cells whose triangles changed, from their earlier PVS, without sampling them afresh.

    triangles: (T, 3, 3) the new triangle list; known: per cell, the sorted ids (into ``triangles``) of
    its earlier PVS triangles that are still there, unchanged; targets: ids of the triangles that are new
    (no identical earlier triangle); holes: (H, 3, 3) the earlier triangles that are gone; hole_ids: per
    cell, the ids (into ``holes``) of those its earlier PVS held; hole_group: (H,) a group per hole
    (e.g. its feature; default one group per hole), whose bounding box stands for its holes.

    Per cell: every unit of a target gets ``initial_rays`` targeted rays (the first PVS's budget), as do
    the units not yet in the set that lie behind a group of the holes the cell saw (:func:`in_shadow` of
    the group's box: what the removed triangles may have hidden) and every unit of those holes (aimed at
    where it was, cast in the new triangles: whatever they hit first is seen through it); then the
    adaptive rounds and, for what was found, the dilation (its budget against the found area). Only
    targets and triangles behind the holes may join: a kept triangle the earlier sampling missed
    elsewhere stays out, so a cell's set changes only where the change can be seen from it. The result
    is ``known`` plus what was found: a triangle that stays keeps its place even when a new one hides
    it, so the set stays conservative where a full rebuild would drop it; bench/map_update.py measures
    the result against a full rebuild. Each cell's stream
    is seeded by ``(seed, stream index, UPDATE_PASS)``."""
    _check(params)
    tri = as_triangles(triangles)
    front = _one_sided(one_sided, len(tri))
    n = len(cells)
    if len(known) != n or len(hole_ids) != n:
        raise InputError("update_pvs needs one known PVS and one hole list per cell", code="invalid_pvs")
    if n == 0:
        return PvsResult(pvs=[], rays=np.zeros(0, np.int64), found_by_pass=[], dilated=[])
    hole_tri = np.asarray(holes, np.float32).reshape(-1, 3, 3)
    lo, hi, streams = _guarded(cells, params, stream_index)
    with _executing(executor) as ex:
        groups = np.arange(len(hole_tri)) if hole_group is None else np.asarray(hole_group, np.int64).reshape(len(hole_tri))
        shared = (tri, front, np.asarray(targets, np.int64), hole_tri, groups)
        chunks = chunks_of(n, params.chunk_cells, parallelism(ex))
        tasks = [_UpdateTask(lo[c], hi[c], streams[c], [np.asarray(known[i], np.int64) for i in c.tolist()],
                             [np.asarray(hole_ids[i], np.int64) for i in c.tolist()], params) for c in chunks]
        res = map_items(ex, _update_task, tasks, shared=shared, progress=progress)
    found = [ids for r in res for ids in r[0]]
    rays = np.array([k for r in res for k in r[1]], dtype=np.int64)
    dilated = [g for r in res for g in r[2]]
    pvs = [np.union1d(np.union1d(np.asarray(k, np.int32), f), g).astype(np.int32)
           for k, f, g in zip(known, found, dilated, strict=True)]
    return PvsResult(pvs=pvs, rays=rays, found_by_pass=[int(sum(len(f) for f in found))], dilated=dilated)
