"""Adaptive octree partition of a point cloud into tiles, vectorised with numpy.

The points are sorted once by their 63-bit Morton code (21 bits per axis) inside the bounding
cube of the cloud, so the points of any octree node form a contiguous run of the sorted order.

Sampling: every point gets a random priority (a seeded permutation) and a *level*: the
coarsest grid level ``L`` at which it has the lowest priority of the points in its grid cell
(cells of edge ``side / 2**L``). Representatives are nested (a cell's representative also
represents its sub-cell), so the points of level ≤ L are exactly one point per occupied cell
of level L. A node keeps, of the points that its ancestors did not keep, the
``max_points`` smallest by (level, priority): all of some complete levels plus a random part
of the next one, i.e. an evenly spread subsample. The rest go to its children. Empty octants
are never created, so for flat aerial data the octree spends its levels on x and y only.

Geometric error: if a node keeps points up to (level ``l``, priority ``p``), then every cell of
level ``l - 1`` in the node has its representative shown by the node or its ancestors, so
every point not shown lies within a cell diagonal ``√3 · side / 2**(l-1)`` of a shown point.
That bound is the node's geometric error (0 for leaves); it halves per level for uniformly
dense data and can never increase from a node to its children.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MORTON_BITS = 21
_LEVEL_SHIFT = np.uint64(32)
_SEED = 0x6E617674  # fixed: the same input always gives the same tiles


@dataclass(frozen=True)
class TilePlan:
    """Which input points each tile holds, in tileset order (parents before children).

    members: (N,) int64 indices into the input; tile ``t`` holds ``members[offsets[t]:offsets[t+1]]``.
    offsets: (T+1,) int64.
    depth: (T,) int64, 0 for the root.
    parent: (T,) int64, -1 for the root.
    key: (T,) uint64 Morton prefix of the node at its depth.
    chunk: (T,) int64, -1 for octree nodes, ≥ 0 for the extra leaves that split a finest-level
        cell holding more than ``max_points`` points (only duplicated or near-duplicated points).
    geometric_error: (T,) float64, metres.
    """

    members: np.ndarray
    offsets: np.ndarray
    depth: np.ndarray
    parent: np.ndarray
    key: np.ndarray
    chunk: np.ndarray
    geometric_error: np.ndarray

    @property
    def tiles(self) -> int:
        return int(self.depth.shape[0])

    def counts(self) -> np.ndarray:
        """(T,) int64 points per tile."""
        return np.diff(self.offsets)


def _split_bits(v: np.ndarray) -> np.ndarray:
    """Spread the low 21 bits of each uint64 so that bit i moves to bit 3i."""
    v = v & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


def morton_codes(cells: np.ndarray) -> np.ndarray:
    """(N,3) integer cell coordinates in [0, 2**21) → (N,) uint64 Morton codes (x in bit 0)."""
    c = np.asarray(cells).astype(np.uint64)
    return _split_bits(c[:, 0]) | (_split_bits(c[:, 1]) << np.uint64(1)) | (_split_bits(c[:, 2]) << np.uint64(2))


def bounding_cube(xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """(min corner (3,), edge) of the cube the octree subdivides; edge > 0 even for one point."""
    lo = xyz.min(axis=0)
    side = float((xyz.max(axis=0) - lo).max())
    if not side > 0.0:
        side = 1.0
    return lo, side


def _segment_starts(keys: np.ndarray) -> np.ndarray:
    """Start indices of the runs of equal values in a sorted 1-D array (non-empty)."""
    return np.concatenate(([0], np.flatnonzero(keys[1:] != keys[:-1]) + 1))


def sample_levels(codes_sorted: np.ndarray, priority: np.ndarray) -> np.ndarray:
    """Level of each point (see module doc): (N,) uint8, ``MORTON_BITS + 1`` for points never a representative.

    codes_sorted: (N,) uint64 ascending Morton codes. priority: (N,) int64, a permutation of 0..N-1.
    """
    n = codes_sorted.shape[0]
    level = np.full(n, MORTON_BITS + 1, dtype=np.uint8)
    where_priority = np.zeros(n, dtype=np.int64)
    where_priority[priority] = np.arange(n)
    for lev in range(MORTON_BITS + 1):
        starts = _segment_starts(codes_sorted >> np.uint64(3 * (MORTON_BITS - lev)))
        reps = where_priority[np.minimum.reduceat(priority, starts)]
        reps = reps[level[reps] > lev]
        level[reps] = lev
        if starts.shape[0] == n:
            break
    return level


def _rank_within_segments(seg: np.ndarray, seg_starts: np.ndarray, rank_key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Order elements by (segment, rank_key); return (order, rank of order[i] within its segment).

    seg: (M,) int64 non-decreasing segment index; seg_starts: (S,) first element of each segment;
    rank_key: (M,) uint64 unique keys below 2**37.
    """
    if seg.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if int(seg[-1]) < (1 << 27):
        order = np.argsort((seg.astype(np.uint64) << np.uint64(37)) | rank_key)
    else:
        order = np.lexsort((rank_key, seg))
    rank = np.arange(seg.shape[0], dtype=np.int64) - seg_starts[seg]
    return order, rank


def plan_tiles(xyz: np.ndarray, max_points: int, progress=None) -> TilePlan:
    """Partition (N,3) float points (N ≥ 1, finite) into tiles of at most ``max_points`` points.

    Every point lands in exactly one tile. A tile holds more than ``max_points`` points never:
    a finest-level cell (edge ``side / 2**21``) with more points than that is split into
    extra leaf tiles by priority.
    progress: optional callable taking a float in [0, 1].
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    n = xyz.shape[0]
    lo, side = bounding_cube(xyz)
    res = 1 << MORTON_BITS
    cells = np.clip(np.floor((xyz - lo) * (res / side)), 0, res - 1).astype(np.int64)
    codes = morton_codes(cells)
    order = np.argsort(codes, kind="stable")
    codes_s = codes[order]
    del codes, cells
    if progress:
        progress(0.3)
    priority = np.random.default_rng(_SEED).permutation(n).astype(np.int64)
    level = sample_levels(codes_s, priority)
    rank_key = (level.astype(np.uint64) << _LEVEL_SHIFT) | priority.astype(np.uint64)
    if progress:
        progress(0.6)

    member_parts: list[np.ndarray] = []
    counts_parts: list[np.ndarray] = []
    depth_parts: list[np.ndarray] = []
    key_parts: list[np.ndarray] = []
    chunk_parts: list[np.ndarray] = []
    ge_parts: list[np.ndarray] = []
    parent_key_parts: list[np.ndarray] = []

    rem = np.arange(n, dtype=np.int64)  # sorted positions not yet in a tile, in Morton order
    for d in range(MORTON_BITS + 1):
        if rem.shape[0] == 0:
            break
        keys = codes_s[rem] >> np.uint64(3 * (MORTON_BITS - d))
        starts = _segment_starts(keys)
        counts = np.diff(np.append(starts, rem.shape[0]))
        seg_id = np.repeat(np.arange(starts.shape[0]), counts)
        big = counts > max_points
        small_elem = ~big[seg_id]

        big_idx = np.flatnonzero(big)
        big_counts = counts[big]
        big_starts = np.concatenate(([0], np.cumsum(big_counts)[:-1])).astype(np.int64)
        s_elems = rem[~small_elem]
        s_seg = (np.cumsum(big) - 1)[seg_id[~small_elem]]
        s_order, s_rank = _rank_within_segments(s_seg, big_starts, rank_key[s_elems])
        take = s_order[s_rank < max_points]
        last = s_order[big_starts + max_points - 1] if big_idx.shape[0] else np.zeros(0, np.int64)
        tau_level = level[s_elems[last]].astype(np.float64)

        # members of this depth's tiles, grouped by node in Morton order
        node_counts = np.where(big, max_points, counts)
        members = np.zeros(int(node_counts.sum()), dtype=np.int64)
        node_offsets = np.concatenate(([0], np.cumsum(node_counts)[:-1]))
        small_pos = np.flatnonzero(small_elem)
        # small nodes: all their points, in place
        dest_small = node_offsets[seg_id[small_pos]] + (small_pos - starts[seg_id[small_pos]])
        members[dest_small] = rem[small_pos]
        if big_idx.shape[0]:
            # ``take`` lists each big node's max_points members in a block, nodes in order
            dest_big = np.repeat(node_offsets[big_idx], max_points) + np.tile(
                np.arange(max_points, dtype=np.int64), big_idx.shape[0]
            )
            members[dest_big] = s_elems[take]

        ge = np.zeros(starts.shape[0])
        ge[big] = np.sqrt(3.0) * side * np.exp2(1.0 - tau_level)
        member_parts.append(members)
        counts_parts.append(node_counts)
        depth_parts.append(np.full(starts.shape[0], d, dtype=np.int64))
        key_parts.append(keys[starts])
        chunk_parts.append(np.full(starts.shape[0], -1, dtype=np.int64))
        ge_parts.append(ge)
        parent_key_parts.append(keys[starts] >> np.uint64(3))

        keep = np.ones(s_elems.shape[0], dtype=bool)
        keep[take] = False
        rem = s_elems[keep]
        if d == MORTON_BITS and rem.shape[0]:
            # finest cells still over-full: extra leaves in priority order, max_points each
            left = s_order[s_rank >= max_points]
            left_seg = s_seg[left]
            chunk_no = (s_rank[s_rank >= max_points] // max_points) - 1
            group = left_seg * (n + 1) + chunk_no
            gstarts = _segment_starts(group)
            gcounts = np.diff(np.append(gstarts, group.shape[0]))
            member_parts.append(s_elems[left])
            counts_parts.append(gcounts)
            depth_parts.append(np.full(gstarts.shape[0], d + 1, dtype=np.int64))
            key_parts.append(keys[starts][big_idx[left_seg[gstarts]]])
            chunk_parts.append(chunk_no[gstarts])
            ge_parts.append(np.zeros(gstarts.shape[0]))
            parent_key_parts.append(keys[starts][big_idx[left_seg[gstarts]]])
            rem = rem[:0]
        if progress:
            progress(0.6 + 0.4 * (1.0 - rem.shape[0] / n))

    depth = np.concatenate(depth_parts)
    key = np.concatenate(key_parts)
    chunk = np.concatenate(chunk_parts)
    parent_key = np.concatenate(parent_key_parts)
    counts_all = np.concatenate(counts_parts)
    ge_all = np.concatenate(ge_parts)

    # parent index: the tile one depth up with key == parent_key (chunks: the node they split)
    parent = np.full(depth.shape[0], -1, dtype=np.int64)
    max_depth = int(depth.max())
    first_of_depth = np.searchsorted(depth, np.arange(max_depth + 2))
    for d in range(1, max_depth + 1):
        lo_i, hi_i = first_of_depth[d], first_of_depth[d + 1]
        p_lo, p_hi = first_of_depth[d - 1], first_of_depth[d]
        idx = np.searchsorted(key[p_lo:p_hi], parent_key[lo_i:hi_i]) + p_lo
        if not np.array_equal(key[idx], parent_key[lo_i:hi_i]):
            raise AssertionError("octree parent lookup failed")
        parent[lo_i:hi_i] = idx
    # the bound cannot grow downwards; keep it so even against rounding
    for d in range(1, max_depth + 1):
        sl = slice(first_of_depth[d], first_of_depth[d + 1])
        ge_all[sl] = np.minimum(ge_all[sl], ge_all[parent[sl]])

    offsets = np.concatenate(([0], np.cumsum(counts_all))).astype(np.int64)
    members_sorted = np.concatenate(member_parts)
    return TilePlan(
        members=order[members_sorted],
        offsets=offsets,
        depth=depth,
        parent=parent,
        key=key,
        chunk=chunk,
        geometric_error=ge_all,
    )
