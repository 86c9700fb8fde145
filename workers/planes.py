"""Planar features of a point cloud: unit normal, offset, inliers, concave outline with holes, area, RMS.

The algorithm (documented with its parameters in docs/planes.md):

1. **Voxels.** Points are binned into cubic voxels (edge tied to the point density); each voxel's
   points are fitted by PCA from bincount moments. A voxel is *planar* when its smallest standard
   deviation is within half the point-to-plane threshold and its points spread in two directions.
2. **Regions.** Planar voxels are grown into regions over the 26-neighbour graph: two neighbours
   join when their normals agree within ``angle_deg`` and each centroid lies within the threshold of
   the other's plane.
3. **Hypotheses.** A region whose voxels all agree with its least-squares plane is one hypothesis;
   otherwise (curved terrain, chained facets) RANSAC over the region's oriented voxel centroids
   extracts planes one by one until too little support is left.
4. **Merging.** Hypotheses of the same infinite plane are merged wherever they are: from the largest
   down, a hypothesis joins a larger one whose plane fits its points within half the threshold (RMS)
   and whose normal is within ``merge_angle_deg``; done again on the points after growing.
5. **Growing.** Each plane grows from its voxels over the 26-neighbour graph (two rings at once,
   then ring by ring): a voxel where at least half the points lie within the threshold (4σ) is claimed
   by the plane and passes the growth on; claimed voxels are closed to other planes, and planar
   voxels whose normal disagrees are never entered. The plane is refitted by least squares to the
   points within the threshold of every voxel it examined, and they are tested again. A point
   claimed by several planes goes to the nearest.
6. **Splitting.** Each plane's inliers are rasterised in its 2D frame at a cell tied to the point
   spacing (at most ``split_gap_m / 2``); every 8-connected component becomes a separate plane,
   refitted, filtered to the threshold, outlined (workers/outline.py) and kept when it has
   ``min_points`` inliers and ``min_area_m2`` of outline.
7. **Small objects.** Optionally, planes whose whole structure (the connected non-terrain points
   around them) has a footprint below ``min_object_m2`` are dropped as vehicles and street furniture.

Everything is vectorised over voxels and points; Python loops run over regions and planes only.
Deterministic for a given input and ``seed``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix, csr_matrix, identity
from scipy.sparse.csgraph import connected_components

from schemas.errors import InputError
from workers import outline as ol

LABEL_NONE = -1
_MAX_GROWTH = 500  # growth steps (voxel rings) at most


@dataclass(frozen=True)
class PlaneParams:
    """How planes are found. Lengths in metres, angles in degrees.

    sigma_m: sensor noise σ along the surface normal.
    threshold_m: point-to-plane inlier distance; None means 4σ (0.2 m for σ = 5 cm).
    min_points: fewest inliers a plane may have.
    min_area_m2: smallest outline area a plane may have.
    angle_deg: largest normal angle between neighbouring voxels grown into one region, and between a
        voxel and a plane for the voxel to count as that plane's support.
    merge_angle_deg: largest normal angle between a hypothesis and the plane of a larger one it may join
        (it joins when its points fit that plane within half the threshold, RMS).
    voxel_m: voxel edge; None picks it from the density (about ``voxel_points`` points in the 3×3×3
        neighbourhood of a surface voxel, where its local plane is fitted).
    voxel_points: the wanted points per voxel neighbourhood when ``voxel_m`` is None.
    max_voxels: when ``voxel_m`` is None, the voxel edge also grows until the surface needs at most
        about this many voxels (dense clouds: speed, at no loss while the edge stays small).
    voxel_range_m: the (smallest, largest) voxel edge chosen automatically.
    split_gap_m: coplanar supports separated by a gap at least this wide become separate planes
        (the raster cell is at most half of it; with sparser points the cell follows the spacing).
    ransac_samples: hypotheses tried per extracted plane when a region has to be split by RANSAC.
    min_object_m2: planes whose structure (the connected points off the terrain planes around them)
        has a footprint below this are dropped as vehicles or street furniture; 0 keeps everything.
    max_object_height_m: only structures no taller than this above the terrain can be dropped so.
    seed: seed of the RANSAC sampler.
    """

    sigma_m: float = 0.05
    threshold_m: float | None = None
    min_points: int = 30
    min_area_m2: float = 1.0
    angle_deg: float = 10.0
    merge_angle_deg: float = 10.0
    voxel_m: float | None = None
    voxel_points: float = 30.0
    max_voxels: int = 250_000
    voxel_range_m: tuple[float, float] = (0.25, 1.0)
    split_gap_m: float = 1.0
    ransac_samples: int = 64
    min_object_m2: float = 40.0
    max_object_height_m: float = 4.0
    seed: int = 0

    @property
    def threshold(self) -> float:
        return 4.0 * self.sigma_m if self.threshold_m is None else float(self.threshold_m)


@dataclass(frozen=True)
class Plane:
    """One planar feature. ``normal · p + offset = 0``, ``|normal| = 1`` (upward for non-vertical planes).

    inliers: number of points; point_indices: (inliers,) int64 indices into the input cloud.
    boundary: (K, 3) outer outline on the plane, counter-clockwise seen from the normal side.
    holes: (H, 3) rings on the plane, clockwise. area: outline area minus holes (m²).
    rms: RMS point-to-plane distance of the inliers (m).
    """

    id: int
    normal: np.ndarray
    offset: float
    inliers: int
    area: float
    boundary: np.ndarray
    holes: list[np.ndarray]
    rms: float
    point_indices: np.ndarray


@dataclass(frozen=True)
class PlaneSet:
    """planes sorted by inliers (ids 0..P-1); labels (N,) int32 plane id or -1; timings: seconds per stage."""

    planes: list[Plane]
    labels: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    voxel_m: float = 0.0


# ----------------------------------------------------------------------------------------------
# small vectorised helpers


def _ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Concatenate ``arange(s, s + n)`` for every (start, length) pair (K,) -> (sum(lengths),)."""
    lengths = lengths.astype(np.int64, copy=False)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    nz = lengths > 0
    starts, lengths = starts[nz].astype(np.int64), lengths[nz]
    ends = np.cumsum(lengths)
    steps = np.ones(total, dtype=np.int64)
    steps[0] = starts[0]
    steps[ends[:-1]] = starts[1:] - (starts[:-1] + lengths[:-1] - 1)
    return np.cumsum(steps)


def _unique(a: np.ndarray) -> np.ndarray:
    """Sorted distinct values of an int array (M,), by sorting (numpy's hash-based unique can be slow
    on structured keys)."""
    a = np.sort(a, kind="stable")
    if a.size == 0:
        return a
    return a[np.concatenate([[True], a[1:] != a[:-1]])]


def _unique_inverse(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted distinct values (U,), the index (M,) of each element's value, and the counts (U,)."""
    order = np.argsort(a, kind="stable")
    sa = a[order]
    first = np.concatenate([[True], sa[1:] != sa[:-1]]) if a.size else np.zeros(0, dtype=bool)
    ids = np.cumsum(first) - 1
    inverse = np.zeros(a.size, dtype=np.int64)
    inverse[order] = ids
    starts = np.flatnonzero(first)
    counts = np.diff(np.concatenate([starts, [a.size]]))
    return sa[starts], inverse, counts


# Moments of point groups are (G, 10) float64 arrays with the columns
# n, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz (coordinates of the shifted working frame).
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _moments(xyz: np.ndarray, group: np.ndarray | None, count: int) -> np.ndarray:
    """Moments (count, 10) of (M, 3) points per group id (M,) in [0, count); all in one group when None."""
    m = np.zeros((count, 10))
    if group is None:
        m[0, 0] = xyz.shape[0]
        m[0, 1:4] = xyz.sum(axis=0)
        prod = xyz.T @ xyz
        m[0, 4:] = [prod[a, b] for a, b in _PAIRS]
        return m
    m[:, 0] = np.bincount(group, minlength=count)
    for a in range(3):
        m[:, 1 + a] = np.bincount(group, weights=xyz[:, a], minlength=count)
    for k, (a, b) in enumerate(_PAIRS):
        m[:, 4 + k] = np.bincount(group, weights=xyz[:, a] * xyz[:, b], minlength=count)
    return m


def _group_sum(m: np.ndarray, group: np.ndarray, count: int) -> np.ndarray:
    """Moments (count, 10) of groups of groups: row k of ``m`` (K, 10) goes to group ``group[k]``."""
    out = np.zeros((count, 10))
    for c in range(10):
        out[:, c] = np.bincount(group, weights=m[:, c], minlength=count)
    return out


def _fit(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares planes of moment rows (G, 10): normals (G, 3), offsets (G,), centroids (G, 3) and
    ascending covariance eigenvalues (G, 3)."""
    n = np.maximum(m[:, 0], 1e-300)
    mu = m[:, 1:4] / n[:, None]
    cov = np.zeros((m.shape[0], 3, 3))
    for k, (a, b) in enumerate(_PAIRS):
        cov[:, a, b] = cov[:, b, a] = m[:, 4 + k] / n - mu[:, a] * mu[:, b]
    if cov.shape[0] <= 64:  # few matrices: LAPACK has less overhead than the vectorised solution
        w, vec = np.linalg.eigh(cov)
        normal = vec[:, :, 0]
    else:
        w, normal = _eig_sym3(cov)
    return normal, -(normal * mu).sum(axis=1), mu, np.maximum(w, 0.0)


def _eig_sym3(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (G, 3) ascending and the unit eigenvector (G, 3) of the smallest one, of symmetric
    (G, 3, 3) matrices, in closed form (trigonometric solution; the vector from cross products of the
    rows of A - λI). Accurate when the smallest eigenvalue is separated from the others, the only case
    a plane fit relies on; for isotropic matrices some unit vector is returned."""
    a00, a11, a22 = a[:, 0, 0], a[:, 1, 1], a[:, 2, 2]
    a01, a02, a12 = a[:, 0, 1], a[:, 0, 2], a[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    safe = np.where(p > 0, p, 1.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02))
    r = np.clip(det / (2.0 * safe ** 3), -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    hi = q + 2.0 * p * np.cos(phi)
    lo = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    w = np.stack([lo, 3.0 * q - hi - lo, hi], axis=1)
    d00, d11, d22 = a00 - lo, a11 - lo, a22 - lo
    # cross products of the row pairs of A - λI: (r0 × r1, r0 × r2, r1 × r2), each (G, 3)
    c = np.stack([
        np.stack([a01 * a12 - a02 * d11, a02 * a01 - d00 * a12, d00 * d11 - a01 * a01], axis=1),
        np.stack([a01 * d22 - a02 * a12, a02 * a02 - d00 * d22, d00 * a12 - a01 * a02], axis=1),
        np.stack([d11 * d22 - a12 * a12, a12 * a02 - a01 * d22, a01 * a12 - d11 * a02], axis=1),
    ], axis=1)  # (G, 3, 3)
    norms = np.einsum("gkj,gkj->gk", c, c)
    best = np.argmax(norms, axis=1)
    vec = c[np.arange(a.shape[0]), best]
    length = np.sqrt(norms[np.arange(a.shape[0]), best])
    vec = np.where(length[:, None] > 0, vec / np.where(length > 0, length, 1.0)[:, None], np.array([0.0, 0.0, 1.0]))
    return w, vec


def _rms_to(m: np.ndarray, normal: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """RMS distance of the points of each moment row (G, 10) to the planes ``normal`` (G, 3), ``offset`` (G,)."""
    n = np.maximum(m[:, 0], 1e-300)
    second = np.zeros(m.shape[0])
    for k, (a, b) in enumerate(_PAIRS):
        second += (1.0 if a == b else 2.0) * normal[:, a] * normal[:, b] * m[:, 4 + k]
    lin = (normal * m[:, 1:4]).sum(axis=1)
    msd = (second + 2.0 * offset * lin) / n + offset * offset
    return np.sqrt(np.maximum(msd, 0.0))


def _orient(normal: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical signs: n_z > 0 unless the plane is near-vertical, then the larger of n_x, n_y positive."""
    n = np.atleast_2d(normal)
    key = np.where(np.abs(n[:, 2]) > 0.05, n[:, 2],
                   np.where(np.abs(n[:, 0]) >= np.abs(n[:, 1]), n[:, 0], n[:, 1]))
    sign = np.where(key < 0, -1.0, 1.0)
    return n * sign[:, None], np.asarray(offset) * sign


# ----------------------------------------------------------------------------------------------
# 1. voxels


@dataclass
class _Voxels:
    size: float
    order: np.ndarray  # (N,) point indices sorted by voxel
    start: np.ndarray  # (V,) first position in ``order``
    count: np.ndarray  # (V,)
    of_point: np.ndarray  # (N,) voxel of each point
    moments: np.ndarray  # (V, 10) own points
    centroid: np.ndarray  # (V, 3)
    normal: np.ndarray  # (V, 3)
    planar: np.ndarray  # (V,) bool
    nbr_ptr: np.ndarray  # (V + 1,) CSR of the 26-neighbourhood
    nbr: np.ndarray
    adj: csr_matrix  # (V, V) the same as a sparse matrix


def _auto_voxel(xyz: np.ndarray, params: PlaneParams) -> float:
    """A voxel edge giving about ``voxel_points`` points per 3×3×3 neighbourhood of a surface voxel and
    at most about ``max_voxels`` surface voxels, from the number of occupied 1 m cells (each holds
    about 1 m² of surface)."""
    if params.voxel_m is not None:
        return float(params.voxel_m)
    occupied = _occupied_cells(xyz, 1.0)  # about the surface area in m²
    density = xyz.shape[0] / max(occupied, 1)  # points per m² of surface, roughly
    lo, hi = params.voxel_range_m
    edge = max(math.sqrt(params.voxel_points / (9.0 * density)), math.sqrt(occupied / params.max_voxels))
    return float(min(max(edge, lo), hi))


def _occupied_cells(xyz: np.ndarray, cell: float) -> int:
    """How many cubic cells of edge ``cell`` hold a surface, from (N, 3) non-negative points: cells with
    at least a tenth of the points of the cell a typical point is in (isolated outliers do not count)."""
    ijk = (xyz / cell).astype(np.int64)
    dims = np.array([ijk[:, k].max() for k in range(3)]) + 1
    if int(np.prod(dims)) <= 20_000_000:
        flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        counts = np.bincount(flat)
        typical = float(np.median(counts[flat[:: max(1, flat.size // 200_000)]]))
    else:
        _, inverse, counts = _unique_inverse(_keys(ijk))
        typical = float(np.median(counts[inverse[:: max(1, inverse.size // 200_000)]]))
    return int(np.count_nonzero(counts >= max(1.0, 0.1 * typical)))


def _keys(ijk: np.ndarray) -> np.ndarray:
    """(M, 3) non-negative int64 cell indices -> (M,) int64 keys, 21 bits per axis."""
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


_HALF = [(di, dj, dk) for di in (-1, 0, 1) for dj in (-1, 0, 1) for dk in (-1, 0, 1) if (di, dj, dk) > (0, 0, 0)]


def _voxelise(xyz: np.ndarray, size: float, params: PlaneParams) -> _Voxels:
    """Voxels of edge ``size`` of the (N, 3) non-negative points, their moments, local planes and
    26-neighbourhood."""
    n_pts = xyz.shape[0]
    ijk_pt = (xyz / size).astype(np.int64) + 1  # one empty layer below: neighbour keys never wrap
    dims = np.array([ijk_pt[:, k].max() for k in range(3)]) + 2
    if int(dims.max()) >= (1 << 21):
        raise InputError(
            "the cloud is too large for its voxel size; crop it or raise voxel_m",
            code="cloud_extent_too_large", details={"voxel_m": size, "cells": int(dims.max())},
        )
    dense = int(np.prod(dims)) < (1 << 31)  # linear keys fit int32: a faster sort
    stride = (int(dims[1] * dims[2]), int(dims[2])) if dense else (1 << 42, 1 << 21)
    key = ijk_pt[:, 0] * stride[0] + ijk_pt[:, 1] * stride[1] + ijk_pt[:, 2]
    del ijk_pt
    order = np.argsort(key.astype(np.int32) if dense else key, kind="stable")
    sk = key[order]
    del key
    first = np.flatnonzero(np.concatenate([[True], sk[1:] != sk[:-1]]))
    count = np.diff(np.concatenate([first, [n_pts]]))
    vkeys = sk[first]
    del sk
    n_vox = first.size
    of_point = np.zeros(n_pts, dtype=np.int64)
    of_point[order] = np.repeat(np.arange(n_vox), count)
    moments = _moments(xyz, of_point, n_vox)
    # 26-neighbourhood as CSR (both directions)
    a_list, b_list = [], []
    for di, dj, dk in _HALF:
        nk = vkeys + (di * stride[0] + dj * stride[1] + dk)
        pos = np.searchsorted(vkeys, nk)
        pos = np.minimum(pos, n_vox - 1)
        hit = vkeys[pos] == nk
        a_list.append(np.flatnonzero(hit))
        b_list.append(pos[hit])
    a = np.concatenate(a_list + b_list)
    b = np.concatenate(b_list + a_list)
    adj = coo_matrix((np.ones(a.size), (a, b)), shape=(n_vox, n_vox)).tocsr()
    adj.sort_indices()
    nbr_ptr, nbr = adj.indptr.astype(np.int64), adj.indices.astype(np.int64)
    # the local plane of each voxel is fitted to its 3x3x3 neighbourhood: enough points even where a
    # surface straddles a voxel face or the cloud is sparse
    hood = moments + adj @ moments
    normal, _, centroid, eig = _fit(hood)
    thr = params.threshold
    planar = (hood[:, 0] >= 8) & (eig[:, 0] <= (0.5 * thr) ** 2) & (eig[:, 1] >= (size / 4.0) ** 2)
    return _Voxels(size, order, first, count, of_point, moments, centroid, normal, planar, nbr_ptr, nbr, adj)


def _neighbours(vox: _Voxels, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """26-neighbours of voxels ``ids`` (K,): (owner position in ids, neighbour voxel) arrays."""
    deg = vox.nbr_ptr[ids + 1] - vox.nbr_ptr[ids]
    pos = _ranges(vox.nbr_ptr[ids], deg)
    return np.repeat(np.arange(ids.size), deg), vox.nbr[pos]


# ----------------------------------------------------------------------------------------------
# 2-4. regions, hypotheses, merging


def _regions(vox: _Voxels, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Region label (V,) of planar voxels (-1 for the others) and the region count."""
    cos_a = math.cos(math.radians(params.angle_deg))
    tol = params.threshold + 0.5 * vox.size * math.sin(math.radians(params.angle_deg))
    a = np.repeat(np.arange(vox.count.size), np.diff(vox.nbr_ptr))
    b = vox.nbr
    keep = (a < b) & vox.planar[a] & vox.planar[b]
    a, b = a[keep], b[keep]
    na, nb = vox.normal[a], vox.normal[b]
    d = vox.centroid[b] - vox.centroid[a]
    ok = (np.abs((na * nb).sum(1)) >= cos_a) & (np.abs((na * d).sum(1)) <= tol) & (np.abs((nb * d).sum(1)) <= tol)
    a, b = a[ok], b[ok]
    n_vox = vox.count.size
    graph = coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n_vox, n_vox))
    _, comp = connected_components(graph, directed=False)
    comp = np.where(vox.planar, comp, -1)
    # renumber the planar components densely
    uniq, dense, _ = _unique_inverse(comp[vox.planar])
    label = np.full(n_vox, -1, dtype=np.int64)
    label[vox.planar] = dense
    return label, uniq.size


def _ransac_split(vox: _Voxels, ids: np.ndarray, params: PlaneParams, rng: np.random.Generator) -> list[np.ndarray]:
    """Planes of one incoherent region by RANSAC over its oriented voxel centroids: voxel id arrays."""
    thr = params.threshold
    cos_a = math.cos(math.radians(params.angle_deg))
    c, nrm, w = vox.centroid[ids], vox.normal[ids], vox.count[ids].astype(np.float64)
    remaining = np.ones(ids.size, dtype=bool)
    out: list[np.ndarray] = []
    while True:
        idx = np.flatnonzero(remaining)
        if idx.size < 2 or w[idx].sum() < params.min_points:
            break
        k = min(params.ransac_samples, idx.size)
        seeds = rng.choice(idx, size=k, replace=False, p=w[idx] / w[idx].sum())
        hn = nrm[seeds]
        hd = -(hn * c[seeds]).sum(1)
        dist = np.abs(c[idx] @ hn.T + hd)
        agree = np.abs(nrm[idx] @ hn.T) >= cos_a
        score = (w[idx, None] * ((dist <= thr) & agree)).sum(0)
        best = int(np.argmax(score))
        n_best, d_best = hn[best], hd[best]
        inl = idx[(dist[:, best] <= thr) & agree[:, best]]
        for _ in range(2):  # least-squares refinement from the inlier voxels' moments
            n_ls, d_ls, _, _ = _fit(vox.moments[ids[inl]].sum(axis=0, keepdims=True))
            n_best, d_best = n_ls[0], d_ls[0]
            ok = (np.abs(c[idx] @ n_best + d_best) <= thr) & (np.abs(nrm[idx] @ n_best) >= cos_a)
            if not ok.any():
                break
            inl = idx[ok]
        if w[inl].sum() < params.min_points:
            break
        out.append(ids[inl])
        remaining[inl] = False
    return out


def _hypotheses(vox: _Voxels, region: np.ndarray, n_regions: int, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Hypothesis label (V,) per voxel (-1 for none) and the hypothesis count."""
    thr = params.threshold
    cos_a = math.cos(math.radians(params.angle_deg))
    planar = np.flatnonzero(region >= 0)
    reg = region[planar]
    rm = _group_sum(vox.moments[planar], reg, n_regions)
    rn, rd, _, _ = _fit(rm)
    n_vox_region = np.bincount(reg, minlength=n_regions)
    big = (rm[:, 0] >= params.min_points / 4) & (n_vox_region >= 2)
    dist = np.abs((vox.centroid[planar] * rn[reg]).sum(1) + rd[reg])
    agree = np.abs((vox.normal[planar] * rn[reg]).sum(1)) >= cos_a
    good_w = np.bincount(reg, weights=vox.count[planar] * ((dist <= thr) & agree), minlength=n_regions)
    coherent = good_w >= 0.9 * rm[:, 0]
    hyp = np.full(vox.count.size, -1, dtype=np.int64)
    ids_coherent = np.flatnonzero(big & coherent)
    remap = np.full(n_regions, -1, dtype=np.int64)
    remap[ids_coherent] = np.arange(ids_coherent.size)
    hyp[planar] = remap[reg]
    n_hyp = ids_coherent.size
    rng = np.random.default_rng(params.seed)
    split = np.flatnonzero(big & ~coherent)
    if split.size:
        order = np.argsort(reg, kind="stable")
        bounds = np.searchsorted(reg[order], np.stack([split, split + 1]))
        for r, (lo, hi) in zip(split, bounds.T, strict=True):
            del r
            for piece in _ransac_split(vox, planar[order[lo:hi]], params, rng):
                hyp[piece] = n_hyp
                n_hyp += 1
    return hyp, n_hyp


def _merge_groups(moments: np.ndarray, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Cluster id (H,) of each moment row (H, 10) after merging the groups that lie on one infinite plane,
    and the cluster count.

    Greedy by decreasing support: a group joins the cluster whose current plane is within
    ``merge_angle_deg`` of its own and fits its points within half the threshold (RMS); otherwise it
    starts a cluster. Only the larger side's plane is trusted: a small group's plane extrapolates badly.
    """
    n_h = moments.shape[0]
    hn, hd, _, _ = _fit(moments)
    cos_m = math.cos(math.radians(params.merge_angle_deg))
    tol = 0.5 * params.threshold
    order = np.argsort(-moments[:, 0], kind="stable")
    cluster = np.full(n_h, -1, dtype=np.int64)
    cm = np.zeros((n_h, 10))
    cn = np.zeros((n_h, 3))
    cd = np.zeros(n_h)
    n_cl = 0
    for h in order:
        j = -1
        if n_cl:
            dot = cn[:n_cl] @ hn[h]
            cand = np.flatnonzero(np.abs(dot) >= cos_m)
            if cand.size:
                to_c = _rms_to(np.repeat(moments[h][None], cand.size, 0), cn[cand], cd[cand])
                ok = np.flatnonzero(to_c <= tol)
                if ok.size:
                    j = int(cand[ok[np.argmin(to_c[ok])]])
        if j < 0:
            j = n_cl
            n_cl += 1
            cm[j] = moments[h]
        else:
            cm[j] += moments[h]
        cluster[h] = j
        n_new, d_new, _, _ = _fit(cm[j][None])
        cn[j], cd[j] = n_new[0], d_new[0]
    return cluster, n_cl


def _merge(vox: _Voxels, hyp: np.ndarray, n_hyp: int, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Cluster label (V,) per voxel after merging the hypotheses of one infinite plane, and the count."""
    sel = np.flatnonzero(hyp >= 0)
    cluster, n_cl = _merge_groups(_group_sum(vox.moments[sel], hyp[sel], n_hyp), params)
    out = np.full(vox.count.size, -1, dtype=np.int64)
    out[sel] = cluster[hyp[sel]]
    return out, n_cl


# ----------------------------------------------------------------------------------------------
# 5. growing and exclusive assignment


def _candidates(xyz: np.ndarray, vox: _Voxels, keys: np.ndarray, cn: np.ndarray, cd: np.ndarray, thr: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points of the (plane, voxel) pairs ``keys`` (K,) = plane · V + voxel within ``thr`` of their plane:
    (pt, cl, dist) arrays, and the number of such points per pair (K,). ``xyz`` (N, 3) is in voxel
    order and ``pt`` are positions in it."""
    n_vox = vox.count.size
    cl_k, v_k = keys // n_vox, keys % n_vox
    pt = _ranges(vox.start[v_k], vox.count[v_k])
    pair = np.repeat(np.arange(keys.size), vox.count[v_k])
    cl = cl_k[pair]
    dist = (xyz[pt, 0] * cn[cl, 0] + xyz[pt, 1] * cn[cl, 1] + xyz[pt, 2] * cn[cl, 2]) + cd[cl]
    inl = np.abs(dist) <= thr
    hits = np.bincount(pair[inl], minlength=keys.size)
    return pt[inl], cl[inl], dist[inl], hits


def _grow(xyz: np.ndarray, vox: _Voxels, cl_vox: np.ndarray, n_cl: int, params: PlaneParams
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Inliers of every plane: (pt, cl, dist) arrays (one entry per point), the planes' normals
    (C, 3) and offsets (C,), and C (clusters merged after the refit are renumbered).
    ``xyz`` (N, 3) holds the points in voxel order (``vox.order``): the gathers stay local; the
    returned ``pt`` are indices of the original points.

    Region growing over voxels: a plane starts from its hypothesis voxels and two rings around them;
    every voxel where at least half the points lie within the threshold passes the growth on to its
    26 neighbours, until no new voxel does. Planar voxels whose own normal disagrees with the plane
    are never examined. The points within the threshold of all examined voxels are the candidates.
    """
    thr = params.threshold
    cos_2a = math.cos(math.radians(min(2.0 * params.angle_deg, 60.0)))
    n_vox = vox.count.size
    base = np.flatnonzero(cl_vox >= 0)
    cn, cd, _, _ = _fit(_group_sum(vox.moments[base], cl_vox[base], n_cl))

    claimed = np.full(n_vox, -1, dtype=np.int64)  # the plane a voxel passes growth on for
    claimed[base] = cl_vox[base]

    def allowed(keys: np.ndarray) -> np.ndarray:
        v, c = keys % n_vox, keys // n_vox
        ok = (claimed[v] < 0) | (claimed[v] == c)
        return keys[ok & (~vox.planar[v] | (np.abs((vox.normal[v] * cn[c]).sum(1)) >= cos_2a))]

    def claim(keys: np.ndarray, hits: np.ndarray) -> np.ndarray:
        """Unclaimed voxels where at least half the points fit go to the plane fitting most of them."""
        v = keys % n_vox
        ok = (hits * 2 >= vox.count[v]) & (claimed[v] < 0)
        k, h = keys[ok], hits[ok]
        o = np.lexsort((k // n_vox, -h, k % n_vox))
        k = k[o]
        first = np.concatenate([[True], (k[1:] % n_vox) != (k[:-1] % n_vox)]) if k.size else np.zeros(0, bool)
        won = k[first]
        claimed[won % n_vox] = won // n_vox
        return won

    member = csr_matrix((np.ones(base.size, dtype=np.float32), (cl_vox[base], base)), shape=(n_cl, n_vox))
    step = vox.adj.astype(np.float32) + identity(n_vox, dtype=np.float32, format="csr")
    rings = (member @ step @ step).tocoo()
    keys = allowed(np.sort(rings.row.astype(np.int64) * n_vox + rings.col))
    visited = [keys]
    pt, cl, dist, hits = _candidates(xyz, vox, keys, cn, cd, thr)
    found = [(pt, cl, dist)]
    frontier = claim(keys, hits)
    for _ in range(_MAX_GROWTH):
        if frontier.size == 0:
            break
        owner, nb = _neighbours(vox, frontier % n_vox)
        new = _unique((frontier // n_vox)[owner] * n_vox + nb)
        for seen in visited:
            pos = np.minimum(np.searchsorted(seen, new), seen.size - 1)
            new = new[seen[pos] != new]
        new = allowed(new)
        if new.size == 0:
            break
        visited.append(new)
        pt, cl, dist, hits = _candidates(xyz, vox, new, cn, cd, thr)
        found.append((pt, cl, dist))
        frontier = claim(new, hits)
    pt = np.concatenate([f[0] for f in found])
    cl = np.concatenate([f[1] for f in found])
    dist = np.concatenate([f[2] for f in found])

    def dist_of(pt_: np.ndarray, cl_: np.ndarray) -> np.ndarray:
        return (xyz[pt_, 0] * cn[cl_, 0] + xyz[pt_, 1] * cn[cl_, 1] + xyz[pt_, 2] * cn[cl_, 2]) + cd[cl_]

    # least-squares refit on the inliers, then test them again
    m = _moments(xyz[pt], cl, n_cl)
    has = m[:, 0] >= 3
    rn, rd, _, _ = _fit(m)
    cn[has], cd[has] = rn[has], rd[has]
    dist = dist_of(pt, cl)
    inl = np.abs(dist) <= thr
    pt, cl, dist = pt[inl], cl[inl], dist[inl]
    # planes fitted to their points are accurate enough to merge the pieces the voxel hypotheses
    # left apart (thin strips of voxels give poor normals)
    merged, n_new = _merge_groups(m, params)
    if n_new < n_cl:
        cl = merged[cl]
        n_cl = n_new
        twice = np.flatnonzero(np.bincount(pt, minlength=xyz.shape[0])[pt] > 1)
        if twice.size:  # one pair per point and merged plane
            key = pt[twice] * n_cl + cl[twice]
            o = np.argsort(key, kind="stable")
            dup = np.zeros(pt.size, dtype=bool)
            dup[twice[o[1:][key[o][1:] == key[o][:-1]]]] = True
            pt, cl = pt[~dup], cl[~dup]
        cn, cd, _, _ = _fit(_group_sum(m, merged, n_cl))
        dist = dist_of(pt, cl)
        inl = np.abs(dist) <= thr
        pt, cl, dist = pt[inl], cl[inl], dist[inl]
    # exclusive assignment: a point claimed by several planes goes to the nearest
    claims = np.bincount(pt, minlength=xyz.shape[0])
    multi = claims[pt] > 1
    keep = ~multi
    sub = np.flatnonzero(multi)
    if sub.size:
        o = np.lexsort((cl[sub], np.abs(dist[sub]), pt[sub]))
        sp = pt[sub][o]
        first = np.concatenate([[True], sp[1:] != sp[:-1]])
        keep[sub[o[first]]] = True
    return vox.order[pt[keep]], cl[keep], dist[keep], cn, cd, n_cl


# ----------------------------------------------------------------------------------------------
# 6. splitting into connected supports, final fit and outline


@dataclass
class _Piece:
    idx: np.ndarray  # (M,) point indices
    normal: np.ndarray
    offset: float
    rms: float
    area: float
    boundary: np.ndarray
    holes: list[np.ndarray]


def _cell_for(uv: np.ndarray, n_pts: int, coarse: float, params: PlaneParams) -> float:
    """Raster cell for a support: 1.5 × the point spacing, at most split_gap/2 unless the points are sparser."""
    lo, hi = ol.bounds(uv)
    i = ((uv[:, 0] - lo[0]) / coarse).astype(np.int64)
    j = ((uv[:, 1] - lo[1]) / coarse).astype(np.int64)
    occ = np.zeros((int((hi[0] - lo[0]) / coarse) + 1, int((hi[1] - lo[1]) / coarse) + 1), dtype=bool)
    occ[i, j] = True
    occupied = int(np.count_nonzero(occ))
    density = n_pts / (occupied * coarse * coarse)
    spacing = 1.0 / math.sqrt(density)
    cell = 1.5 * spacing
    cap = params.split_gap_m / 2.0
    if cell > cap:
        cell = max(cap, 1.1 * spacing)
    extent = hi - lo
    cells = (extent[0] / cell + 5) * (extent[1] / cell + 5)
    if cells > 6e6:  # keep the raster small on huge supports
        cell *= math.sqrt(cells / 6e6)
    return float(cell)


def _split(xyz: np.ndarray, pts: np.ndarray, normal: np.ndarray, offset: float, coarse: float,
           params: PlaneParams) -> tuple[list[np.ndarray], float]:
    """The 8-connected supports (sorted point index arrays) of one plane's inliers ``pts`` (M,, sorted)
    in its 2D frame, and the raster cell they were found at."""
    u, v = ol.plane_basis(normal)
    uv = ol.to_plane(xyz[pts], -offset * normal, u, v)
    cell = _cell_for(uv, pts.size, coarse, params)
    grid = ol.grid_for(uv, cell, pad=2)
    i, j = ol.cell_index(uv, grid)
    lab, count = ol.label_components(ol.occupancy(i, j, grid.shape))
    pl = lab[i, j]
    sizes = np.bincount(pl, minlength=count + 1)
    sizes[0] = 0
    keep = np.flatnonzero(sizes >= params.min_points)
    if keep.size == 0:
        return [], 0.0
    if keep.size == 1:
        return [pts[pl == keep[0]]], cell
    order = np.argsort(pl, kind="stable")
    bounds = np.searchsorted(pl[order], np.stack([keep, keep + 1]))
    return [pts[order[lo:hi]] for lo, hi in bounds.T], cell


def _finish(xyz: np.ndarray, idx: np.ndarray, cell: float, params: PlaneParams) -> _Piece | None:
    """Refit one connected support (sorted point indices ``idx`` (M,)), keep its inliers, outline it;
    None when too small."""
    thr = params.threshold
    p = xyz[idx]
    n, d, _, _ = _fit(_moments(p, None, 1))
    n, d = n[0], float(d[0])
    dist = p @ n + d
    ok = np.abs(dist) <= thr
    if ok.sum() < params.min_points:
        return None
    idx, dist, p = idx[ok], dist[ok], p[ok]
    n_o, d_o = _orient(n, np.array([d]))
    n, d = n_o[0], float(d_o[0])
    u, v = ol.plane_basis(n)
    origin = -d * n
    uv = ol.to_plane(p, origin, u, v)
    outlines = ol.support_outline(uv, cell, close_cells=1, max_hole_area=max(params.min_area_m2, 4 * cell * cell))
    if not outlines or outlines[0].area < params.min_area_m2:
        return None
    best = outlines[0]
    rms = float(np.sqrt(np.mean(dist * dist)))
    boundary = ol.to_space(best.outer, origin, u, v)
    holes = [ol.to_space(h, origin, u, v) for h in best.holes]
    return _Piece(idx=idx, normal=n, offset=d, rms=rms, area=best.area, boundary=boundary, holes=holes)


# ----------------------------------------------------------------------------------------------
# 7. small objects


def _terrain_height(xyz: np.ndarray, pieces: list[_Piece]) -> tuple[np.ndarray, np.ndarray]:
    """Height above the terrain (N,) of every point (inf where no terrain is known) and a (N,) mask
    of the terrain planes' inliers.

    Terrain planes are the near-horizontal pieces (within 15°) whose inliers lie, by median, less than
    1.5 m above the lowest near-horizontal inlier within 25 m. The terrain surface is the mean height
    of their inliers on a 2 m grid, extended to the empty cells from the nearest filled one.
    """
    n = xyz.shape[0]
    flat = [p for p in pieces if abs(p.normal[2]) >= math.cos(math.radians(15.0))]
    terrain = np.zeros(n, dtype=bool)
    if not flat:
        return np.full(n, np.inf), terrain
    lo = np.array([xyz[:, 0].min(), xyz[:, 1].min()])
    hi = np.array([xyz[:, 0].max(), xyz[:, 1].max()])
    idx = np.concatenate([p.idx for p in flat])
    idx = idx[:: max(1, idx.size // 200_000)]  # a lowest point per 5 m cell needs no more
    coarse = 5.0
    ci = ((xyz[idx, :2] - lo) / coarse).astype(np.int64)
    shape = tuple(int(x) + 1 for x in (hi - lo) // coarse)
    low = np.full(shape, np.inf)
    np.minimum.at(low, (ci[:, 0], ci[:, 1]), xyz[idx, 2])
    low = ndimage.minimum_filter(low, size=11, mode="nearest")
    for p in flat:
        sample = p.idx[:: max(1, p.idx.size // 5000)]
        c = ((xyz[sample, :2] - lo) / coarse).astype(np.int64)
        if np.median(xyz[sample, 2] - low[c[:, 0], c[:, 1]]) < 1.5:
            terrain[p.idx] = True
    t_idx = np.flatnonzero(terrain)
    if t_idx.size == 0:
        return np.full(n, np.inf), terrain
    fine = 2.0
    gi = ((xyz[:, :2] - lo) / fine).astype(np.int64)
    shape = tuple(int(x) + 1 for x in (hi - lo) // fine)
    flat_i = gi[t_idx, 0] * shape[1] + gi[t_idx, 1]
    total = np.bincount(flat_i, weights=xyz[t_idx, 2], minlength=shape[0] * shape[1])
    count = np.bincount(flat_i, minlength=shape[0] * shape[1])
    empty = (count == 0).reshape(shape)
    surface = (total / np.maximum(count, 1)).reshape(shape)
    if empty.any():
        nearest = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        surface = surface[nearest[0], nearest[1]]
    return xyz[:, 2] - surface[gi[:, 0], gi[:, 1]], terrain


def _structures(xyz: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, int]:
    """26-connected structures of (M, 3) points on a voxel grid of edge ``cell``: a label (M,) per point
    (-1 for points in voxels too sparse to count), the footprint (L,) of each structure (m², occupied
    grid columns) and L. Voxels holding fewer than a tenth of the points of the voxel a typical point
    is in (isolated outliers, in a dense cloud) are ignored."""
    ijk = ((xyz - np.array([xyz[:, k].min() for k in range(3)])) / cell).astype(np.int64) + 1
    vkeys, inverse, counts = _unique_inverse(_keys(ijk))
    typical = float(np.median(counts[inverse]))  # the occupancy of the voxel a typical point is in
    dense = counts >= max(1, round(0.1 * typical))
    kept = np.flatnonzero(dense)
    vkeys = vkeys[kept]
    remap = np.full(dense.size, -1, dtype=np.int64)
    remap[kept] = np.arange(kept.size)
    vijk = np.stack([vkeys >> 42, (vkeys >> 21) & ((1 << 21) - 1), vkeys & ((1 << 21) - 1)], axis=1)
    a_list, b_list = [], []
    for off in _HALF:
        nk = _keys(vijk + np.array(off))
        pos = np.minimum(np.searchsorted(vkeys, nk), vkeys.size - 1)
        hit = vkeys[pos] == nk
        a_list.append(np.flatnonzero(hit))
        b_list.append(pos[hit])
    a, b = np.concatenate(a_list), np.concatenate(b_list)
    graph = coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(vkeys.size, vkeys.size))
    count, vlab = connected_components(graph, directed=False)
    columns = _unique(vlab.astype(np.int64) << 42 | (vkeys >> 21))
    footprint = np.bincount(columns >> 42, minlength=count) * cell * cell
    point_voxel = remap[inverse]
    return np.where(point_voxel >= 0, vlab[np.maximum(point_voxel, 0)], -1), footprint, count


def _quantile_by(values: np.ndarray, group: np.ndarray, count: int, q: float) -> np.ndarray:
    """The q-quantile (count,) of ``values`` (M,) per group id (M,) in [0, count); -inf for empty groups.

    One sort of ``group + scaled value`` (the value mapped into [0, 0.5)) orders by group, then value."""
    out = np.full(count, -np.inf)
    if values.size == 0:
        return out
    lo, span = float(values.min()), float(values.max() - values.min()) or 1.0
    key = np.sort(group + 0.5 * (values - lo) / span)
    size = np.bincount(group, minlength=count)
    start = np.concatenate([[0], np.cumsum(size)[:-1]])
    has = size > 0
    pick = key[start[has] + np.floor(q * (size[has] - 1)).astype(np.int64)]
    out[has] = lo + (pick - np.floor(pick)) * 2.0 * span
    return out


def _small_objects(xyz: np.ndarray, pieces: list[_Piece], params: PlaneParams) -> list[_Piece]:
    """The pieces that are not part of a small, low structure (a vehicle, street furniture).

    Structures are the 26-connected 0.5 m voxels of the points more than 0.25 m above the terrain
    (:func:`_terrain_height`) that are not terrain inliers (a regular subsample of at most about 2 M
    of them); a piece is dropped when the structures its
    inliers fall in have a footprint below ``min_object_m2`` together and none is taller (98th
    percentile of its points' heights) than ``max_object_height_m``. Pieces wholly at terrain level, and everything where no terrain is known,
    are kept.
    """
    if params.min_object_m2 <= 0 or not pieces:
        return pieces
    above, terrain = _terrain_height(xyz, pieces)
    rest = np.flatnonzero(~terrain & (above > 0.25) & np.isfinite(above))
    rest = rest[:: max(1, rest.size // 1_000_000)]  # occupancy at 0.5 m needs no more points
    if rest.size == 0:
        return pieces
    lab_rest, footprint, count = _structures(xyz[rest], 0.5)
    counted = lab_rest >= 0
    height = _quantile_by(above[rest][counted], lab_rest[counted], count, 0.98)
    label = np.full(xyz.shape[0], -1, dtype=np.int64)
    label[rest] = lab_rest
    out = []
    for p in pieces:
        labs = _unique(label[p.idx])
        labs = labs[labs >= 0]
        small = labs.size > 0 and footprint[labs].sum() < params.min_object_m2 \
            and height[labs].max() <= params.max_object_height_m
        if not small:
            out.append(p)
    return out


# ----------------------------------------------------------------------------------------------
# entry point


def _check(xyz: np.ndarray, params: PlaneParams) -> None:
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError("points must be an (N, 3) array of x, y, z", code="invalid_points_shape",
                         details={"shape": list(xyz.shape)})
    if not np.isfinite(xyz).all():
        raise InputError("points contain NaN or infinite coordinates; drop them before plane extraction",
                         code="non_finite_points")
    if params.sigma_m <= 0 or params.threshold <= 0:
        raise InputError("sigma_m and threshold_m must be positive", code="invalid_plane_params",
                         details={"sigma_m": params.sigma_m, "threshold_m": params.threshold_m})
    if params.min_points < 3 or params.angle_deg <= 0 or params.split_gap_m <= 0:
        raise InputError("min_points must be at least 3, angle_deg and split_gap_m positive",
                         code="invalid_plane_params",
                         details={"min_points": params.min_points, "angle_deg": params.angle_deg})


def extract_planes(xyz: np.ndarray, params: PlaneParams = PlaneParams(),
                   progress: Callable[[float], None] | None = None) -> PlaneSet:
    """Planes of (N, 3) points (map-local metres, any float dtype).

    Returns a :class:`PlaneSet`: planes sorted by inlier count, ``labels`` (N,) int32 with each point's
    plane id or -1, and per-stage ``timings``. No point belongs to two planes; every inlier lies within
    ``params.threshold`` of its plane. Raises InputError for a malformed array or parameters.
    """
    report = progress or (lambda _f: None)
    xyz_in = np.asarray(xyz)
    _check(xyz_in, params)
    n_pts = xyz_in.shape[0]
    timings: dict[str, float] = {}
    t = time.perf_counter()
    labels = np.full(n_pts, LABEL_NONE, dtype=np.int32)
    if n_pts < params.min_points:
        return PlaneSet([], labels, {"total": 0.0})
    shift = np.floor([xyz_in[:, k].min() for k in range(3)]) - 1.0
    pts = xyz_in.astype(np.float64) - shift

    def lap(name: str, fraction: float) -> None:
        nonlocal t
        now = time.perf_counter()
        timings[name] = now - t
        t = now
        report(fraction)

    size = _auto_voxel(pts, params)
    vox = _voxelise(pts, size, params)
    lap("voxels", 0.2)
    region, n_regions = _regions(vox, params)
    hyp, n_hyp = _hypotheses(vox, region, n_regions, params)
    lap("hypotheses", 0.3)
    if n_hyp == 0:
        timings["total"] = sum(timings.values())
        return PlaneSet([], labels, timings, size)
    cl_vox, n_cl = _merge(vox, hyp, n_hyp, params)
    lap("merge", 0.35)
    pt, cl, _, cn, cd, n_cl = _grow(pts[vox.order], vox, cl_vox, n_cl, params)
    lap("grow", 0.55)
    order = np.argsort(cl * n_pts + pt)  # by plane, then by point: every support's indices come sorted
    bounds = np.searchsorted(cl[order], np.arange(n_cl + 1))
    pieces: list[_Piece] = []
    for c in range(n_cl):
        sel = order[bounds[c]:bounds[c + 1]]
        if sel.size < params.min_points:
            continue
        comps, cell = _split(pts, pt[sel], cn[c], float(cd[c]), size, params)
        for comp in comps:
            piece = _finish(pts, comp, cell, params)
            if piece is not None:
                pieces.append(piece)
        report(min(0.55 + 0.4 * (c + 1) / n_cl, 0.95))
    lap("split_outline", 0.95)
    pieces = _small_objects(pts, pieces, params)
    lap("small_objects", 0.97)
    pieces.sort(key=lambda p: (-p.idx.size, int(p.idx[0])))
    planes: list[Plane] = []
    for k, p in enumerate(pieces):
        labels[p.idx] = k
        offset = p.offset - float(p.normal @ shift)
        planes.append(Plane(
            id=k, normal=p.normal, offset=offset, inliers=int(p.idx.size), area=p.area,
            boundary=p.boundary + shift, holes=[h + shift for h in p.holes], rms=p.rms,
            point_indices=p.idx,
        ))
    lap("finish", 1.0)
    timings["total"] = sum(timings.values())
    return PlaneSet(planes, labels, timings, size)
