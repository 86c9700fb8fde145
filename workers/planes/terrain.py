"""Stage 7 of plane extraction: terrain, and the planes of small objects (vehicles, street furniture).

The terrain planes are the low near-horizontal ones; the points off them and above the terrain form
26-connected structures, and the planes whose structures are small and low are dropped
(:func:`drop_small_objects`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from workers import voxels
from workers.planes.fit import sorted_unique, unique_inverse
from workers.planes.model import Piece, PlaneParams


def terrain_height(xyz: np.ndarray, pieces: list[Piece]) -> tuple[np.ndarray, np.ndarray]:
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
    vkeys, inverse, counts = unique_inverse(voxels.pack(ijk))
    typical = float(np.median(counts[inverse]))  # the occupancy of the voxel a typical point is in
    dense = counts >= max(1, round(0.1 * typical))
    kept = np.flatnonzero(dense)
    vkeys = vkeys[kept]
    remap = np.full(dense.size, -1, dtype=np.int64)
    remap[kept] = np.arange(kept.size)
    count, vlab = voxels.components(vkeys)
    columns = sorted_unique(vlab.astype(np.int64) << 42 | (vkeys >> 21))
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


def drop_small_objects(xyz: np.ndarray, pieces: list[Piece], params: PlaneParams) -> list[Piece]:
    """The pieces that are not part of a small, low structure (a vehicle, street furniture).

    Structures are the 26-connected 0.5 m voxels of the points more than 0.25 m above the terrain
    (:func:`terrain_height`) that are not terrain inliers (a regular subsample of at most about 2 M
    of them); a piece is dropped when the structures its
    inliers fall in have a footprint below ``min_object_m2`` together and none is taller (98th
    percentile of its points' heights) than ``max_object_height_m``. Pieces wholly at terrain level, and everything where no terrain is known,
    are kept.
    """
    if params.min_object_m2 <= 0 or not pieces:
        return pieces
    above, terrain = terrain_height(xyz, pieces)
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
        labs = sorted_unique(label[p.idx])
        labs = labs[labs >= 0]
        small = labs.size > 0 and footprint[labs].sum() < params.min_object_m2 \
            and height[labs].max() <= params.max_object_height_m
        if not small:
            out.append(p)
    return out
