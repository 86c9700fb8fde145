"""Packed voxel keys and the 26-connected components of occupied voxels.

A voxel's non-negative int64 indices (i, j, k), each below 2**21, pack into one int64 key with 21 bits
per axis (``i << 42 | j << 21 | k``), so a sorted key array is searched for neighbours with
``searchsorted``. Indices start at 1 where neighbours are looked up, so no neighbour key wraps.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

AXIS_BITS = 21
_MASK = (1 << AXIS_BITS) - 1

#: one offset of each ± pair of the 26 neighbour offsets (the lexicographically positive ones)
HALF_NEIGHBOURS = [(di, dj, dk) for di in (-1, 0, 1) for dj in (-1, 0, 1) for dk in (-1, 0, 1) if (di, dj, dk) > (0, 0, 0)]


def pack(ijk: np.ndarray) -> np.ndarray:
    """(M, 3) non-negative int64 voxel indices -> (M,) int64 keys, 21 bits per axis."""
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def unpack(keys: np.ndarray) -> np.ndarray:
    """(M,) int64 keys -> (M, 3) int64 voxel indices (the inverse of :func:`pack`)."""
    return np.stack([keys >> 42, (keys >> 21) & _MASK, keys & _MASK], axis=1)


def components(keys: np.ndarray) -> tuple[int, np.ndarray]:
    """The 26-connected components of the voxels with sorted, distinct, non-empty keys (K,): their
    number and a label (K,) per voxel (labels numbered by the lowest voxel of each component)."""
    ijk = unpack(keys)
    rows, cols = [], []
    for off in HALF_NEIGHBOURS:
        nk = pack(ijk + np.array(off))
        pos = np.minimum(np.searchsorted(keys, nk), keys.size - 1)
        hit = keys[pos] == nk
        rows.append(np.flatnonzero(hit))
        cols.append(pos[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(keys.size, keys.size))
    count, labels = connected_components(graph, directed=False)
    return int(count), labels
