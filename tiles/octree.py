"""Adaptive octree partition of a point cloud into tiles, vectorised with numpy.

The points are sorted once by their 63-bit Morton code (21 bits per axis) inside the bounding
cube of the cloud, so the points of any octree node form a contiguous run of the sorted order.

Sampling: every point gets a pseudo-random priority (a fixed hash of its rank in Morton
order, so the same input always gives the same tiles) and a *level*: the
coarsest grid level ``L`` at which it has the lowest priority of the points in its grid cell
(cells of edge ``side / 2**L``). Representatives are nested (a cell's representative also
represents its sub-cell), so the points of level ≤ L are exactly one point per occupied cell
of level L. A node keeps, of the points that its ancestors did not keep, the
``max_points`` smallest by (level, priority): all of some complete levels plus a random part
of the next one, i.e. an evenly spread subsample. The rest go to its children. Empty octants
are never created, so for flat aerial data the octree spends its levels on x and y only.
Adjacent sibling octants that are leaves share one tile while their points fit in it, so an
over-full node's remainder does not scatter into up to eight tiny tiles.

Geometric error: if a node keeps points up to (level ``l``, priority ``p``), then every cell of
level ``l - 1`` in the node has its representative shown by the node or its ancestors, so
every point not shown lies within a cell diagonal ``√3 · side / 2**(l-1)`` of a shown point.
That bound is the node's geometric error (0 for leaves); it halves per level for uniformly
dense data and can never increase from a node to its children.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MORTON_BITS = 21
_FIRST_LEVELS = 8  # levels computed up front; finer ones on demand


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


def bounding_cube(xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """(min corner (3,) float64, edge) of the cube the octree subdivides; edge > 0 even for one point."""
    lo = np.array([float(xyz[:, i].min()) for i in range(3)])
    hi = np.array([float(xyz[:, i].max()) for i in range(3)])
    side = float((hi - lo).max())
    if not side > 0.0:
        side = 1.0
    return lo, side


def cube_codes(xyz: np.ndarray, lo: np.ndarray, side: float) -> np.ndarray:
    """(N,) uint64 Morton codes of (N,3) points in the cube [lo, lo + side]^3 at 2**21 cells per axis.

    Computed in the input's float precision: rounding only moves a point across a cell border,
    which changes the partition, never its validity (boxes come from the points themselves).
    """
    res = 1 << MORTON_BITS
    scale = res / side
    codes = np.zeros(xyz.shape[0], dtype=np.uint64)
    for i in range(3):
        cell = ((xyz[:, i] - float(lo[i])) * scale).astype(np.int64)
        np.clip(cell, 0, res - 1, out=cell)
        codes |= _split_bits(cell.view(np.uint64)) << np.uint64(i)
    return codes


def hash_priority(n: int) -> np.ndarray:
    """(n,) uint64 distinct pseudo-random priorities below 2**31: a fixed bijective hash of 0..n-1
    on ``k = ceil(log2 n)`` bits (odd multipliers and xor-shifts are bijections mod 2**k)."""
    k = max(1, int(n - 1).bit_length())
    mask = np.uint64((1 << k) - 1)
    x = np.arange(n, dtype=np.uint64)
    x = (x * np.uint64(0x9E3779B1)) & mask
    x ^= x >> np.uint64((k + 1) // 2)
    x = (x * np.uint64(0x85EBCA77)) & mask
    x ^= x >> np.uint64(k // 2 + 1)
    x = (x * np.uint64(0xC2B2AE3D)) & mask
    x ^= x >> np.uint64((k + 1) // 2)
    return x


def _segment_starts(keys: np.ndarray) -> np.ndarray:
    """Start indices of the runs of equal values in a sorted 1-D array (non-empty)."""
    return np.concatenate(([0], np.flatnonzero(keys[1:] != keys[:-1]) + 1))


def boundary_levels(codes_sorted: np.ndarray) -> np.ndarray:
    """(N-1,) uint8: for each adjacent pair of sorted Morton codes, the coarsest level whose
    cells separate them (``MORTON_BITS + 1`` for equal codes)."""
    x = codes_sorted[1:] ^ codes_sorted[:-1]
    thresholds = np.uint64(8) ** np.arange(MORTON_BITS + 1, dtype=np.uint64)
    # j = 1 + max{k : 8**k <= x}: the codes first differ in octal digit j - 1, i.e. at level
    # MORTON_BITS - (j - 1); x == 0 gives j = 0, level MORTON_BITS + 1
    j = np.searchsorted(thresholds, x, side="right")
    return (MORTON_BITS + 1 - j).astype(np.uint8)


class SampleLevels:
    """Lazily computed level of each point (see module doc), coarse to fine.

    ``level[i]`` is exact for levels ≤ ``done``; points whose level is finer than ``done`` (or
    that never have the lowest priority of their cell, i.e. share their finest cell) hold
    ``MORTON_BITS + 1``. Only the levels the tree needs are computed.

    codes_sorted: (N,) uint64 ascending Morton codes. priority: (N,) uint64 distinct, < 2**31.
    """

    def __init__(self, codes_sorted: np.ndarray, priority: np.ndarray):
        n = codes_sorted.shape[0]
        # min over a run of (priority, position) keys names the run's lowest-priority point
        self.keys = (priority << np.uint64(31)) | np.arange(n, dtype=np.uint64)
        self.level = np.full(n, MORTON_BITS + 1, dtype=np.uint8)
        self.bl = boundary_levels(codes_sorted)
        self.done = -1

    def ensure(self, upto: int) -> None:
        """Compute every level ≤ ``upto`` (capped at MORTON_BITS)."""
        n = self.level.shape[0]
        position_mask = np.uint64((1 << 31) - 1)
        while self.done < min(upto, MORTON_BITS):
            lev = self.done + 1
            starts = np.concatenate(([0], np.flatnonzero(self.bl <= lev) + 1))
            reps = (np.minimum.reduceat(self.keys, starts) & position_mask).astype(np.int64)
            reps = reps[self.level[reps] > lev]
            self.level[reps] = lev
            self.done = lev
            if starts.shape[0] == n:  # every point is alone in its cell: all levels known
                self.done = MORTON_BITS


def _take_per_node(
    seg: np.ndarray, level: np.ndarray, priority: np.ndarray, nseg: int, max_points: int, known: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """Pick, in each node, the ``max_points`` elements smallest by (level, priority).

    seg: (M,) int64 non-decreasing node index in [0, nseg), every node with > max_points elements;
    level: (M,) uint8, exact up to level ``known``; priority: (M,) uint64 distinct, < 2**31.
    Returns ((M,) bool taken, (nseg,) int64 level l* such that a node takes every element of
    level < l* and some of level l*), or None when some l* is finer than ``known``.
    """
    nl = MORTON_BITS + 2
    hist = np.bincount(seg * nl + level, minlength=nseg * nl).reshape(nseg, nl)
    cum = np.cumsum(hist, axis=1)
    lstar = np.argmax(cum > max_points, axis=1)
    if int(lstar.max()) > known:
        return None
    rows = np.arange(nseg)
    need = max_points - (cum[rows, lstar] - hist[rows, lstar])
    lstar_e = lstar[seg]
    taken = level < lstar_e
    b_idx = np.flatnonzero(level == lstar_e)
    b_seg = seg[b_idx]
    order = np.argsort((b_seg.astype(np.uint64) << np.uint64(31)) | priority[b_idx])
    b_counts = hist[rows, lstar]
    b_starts = np.concatenate(([0], np.cumsum(b_counts)[:-1]))
    rank = np.arange(b_idx.shape[0]) - b_starts[b_seg]
    taken[b_idx[order[rank < need[b_seg]]]] = True
    return taken, lstar


def _merge_sibling_leaves(parent_keys: np.ndarray, counts: np.ndarray, big: np.ndarray, max_points: int) -> np.ndarray:
    """Group runs of adjacent sibling leaves into tiles of at most ``max_points`` points.

    parent_keys, counts, big: (S,) per node of one depth, in Morton order. An octant holding
    few points would make a tiny tile (the remainder of an over-full parent spreads over up to
    eight octants); consecutive leaf octants of the same parent share one tile instead, filled
    greedily in Morton order. Nodes with more than max_points (``big``) stay alone.
    Returns (G,) int64 index of the first node of each group, ascending.
    """
    firsts: list[int] = []
    acc = 0
    prev_parent = None
    prev_big = True
    for i, (parent, count, is_big) in enumerate(zip(parent_keys.tolist(), counts.tolist(), big.tolist(), strict=True)):
        if is_big or prev_big or parent != prev_parent or acc + count > max_points:
            firsts.append(i)
            acc = 0
        acc += count
        prev_parent, prev_big = parent, is_big
    return np.asarray(firsts, dtype=np.int64)


def plan_tiles(xyz: np.ndarray, max_points: int, progress: Callable[[float], None] | None = None) -> TilePlan:
    """Partition (N,3) float points (N ≥ 1, finite, N < 2**31) into tiles of at most ``max_points``.

    Every point lands in exactly one tile and no tile holds more than ``max_points`` points: a
    finest-level cell (edge ``side / 2**21``) that still has more is split into extra leaf
    tiles (``chunk`` ≥ 0), which only happens for duplicated or near-duplicated points.
    progress: optional callable taking a float in [0, 1].
    """
    xyz = np.asarray(xyz)
    if xyz.dtype not in (np.float32, np.float64):
        xyz = xyz.astype(np.float64)
    n = xyz.shape[0]
    lo, side = bounding_cube(xyz)
    codes = cube_codes(xyz, lo, side)
    order = np.argsort(codes)
    codes_s = codes[order]
    del codes
    if progress:
        progress(0.3)
    priority = hash_priority(n)
    levels = SampleLevels(codes_s, priority)
    levels.ensure(_FIRST_LEVELS)
    if progress:
        progress(0.6)

    member_parts: list[np.ndarray] = []
    counts_parts: list[np.ndarray] = []
    depth_parts: list[np.ndarray] = []
    key_parts: list[np.ndarray] = []
    chunk_parts: list[np.ndarray] = []
    ge_parts: list[np.ndarray] = []
    parent_key_parts: list[np.ndarray] = []

    def emit(
        members: np.ndarray, counts: np.ndarray, d: int, keys: np.ndarray, chunk: np.ndarray,
        ge: np.ndarray, parent_keys: np.ndarray,
    ) -> None:
        """Record one depth's tiles: their members (grouped, in order) and per-tile arrays."""
        member_parts.append(members)
        counts_parts.append(counts)
        depth_parts.append(np.full(counts.shape[0], d, dtype=np.int64))
        key_parts.append(keys)
        chunk_parts.append(chunk)
        ge_parts.append(ge)
        parent_key_parts.append(parent_keys)

    rem = np.arange(n, dtype=np.int64)  # sorted positions not yet in a tile, in Morton order
    for d in range(MORTON_BITS + 1):
        if rem.shape[0] == 0:
            break
        keys = codes_s[rem] >> np.uint64(3 * (MORTON_BITS - d))
        starts = _segment_starts(keys)
        counts = np.diff(np.append(starts, rem.shape[0]))
        node_keys = keys[starts]
        big = counts > max_points
        nbig = int(big.sum())
        in_tile = np.ones(rem.shape[0], dtype=bool)
        ge = np.zeros(starts.shape[0])
        if nbig:
            seg_id = np.repeat(np.arange(starts.shape[0]), counts)
            big_pos = np.flatnonzero(big[seg_id])
            big_seg = (np.cumsum(big) - 1)[seg_id[big_pos]]
            s_elems = rem[big_pos]
            while True:
                known = levels.done if levels.done < MORTON_BITS else MORTON_BITS + 1
                picked = _take_per_node(
                    big_seg, levels.level[s_elems], priority[s_elems], nbig, max_points, known
                )
                if picked is not None:
                    break
                levels.ensure(levels.done + 2)
            taken, lstar = picked
            in_tile[big_pos[~taken]] = False
            ge[big] = np.sqrt(3.0) * side * np.exp2(1.0 - lstar.astype(np.float64))
        node_counts = np.where(big, max_points, counts)
        first = _merge_sibling_leaves(node_keys >> np.uint64(3), node_counts, big, max_points)
        merged_counts = np.add.reduceat(node_counts, first)
        emit(
            rem[in_tile], merged_counts, d, node_keys[first], np.full(first.shape[0], -1, np.int64), ge[first],
            node_keys[first] >> np.uint64(3),
        )
        rem = rem[~in_tile]
        if d == MORTON_BITS and rem.shape[0]:
            # finest cells still over-full: extra leaves of max_points each, in Morton order
            keys = codes_s[rem]
            starts = _segment_starts(keys)
            counts = np.diff(np.append(starts, rem.shape[0]))
            seg_id = np.repeat(np.arange(starts.shape[0]), counts)
            chunk_no = (np.arange(rem.shape[0]) - starts[seg_id]) // max_points
            group_starts = _segment_starts(seg_id * (n + 1) + chunk_no)
            group_counts = np.diff(np.append(group_starts, rem.shape[0]))
            group_keys = keys[group_starts]
            emit(rem, group_counts, d + 1, group_keys, chunk_no[group_starts], np.zeros(group_starts.shape[0]), group_keys)
            rem = rem[:0]
        if progress:
            progress(0.6 + 0.4 * (1.0 - rem.shape[0] / n))

    depth = np.concatenate(depth_parts)
    key = np.concatenate(key_parts)
    chunk = np.concatenate(chunk_parts)
    parent_key = np.concatenate(parent_key_parts)
    ge_all = np.concatenate(ge_parts)

    # parent: the tile one depth up whose key is parent_key (chunks: the finest node they split)
    parent = np.full(depth.shape[0], -1, dtype=np.int64)
    max_depth = int(depth.max())
    first_of_depth = np.searchsorted(depth, np.arange(max_depth + 2))
    for d in range(1, max_depth + 1):
        lo_i, hi_i = first_of_depth[d], first_of_depth[d + 1]
        p_lo, p_hi = first_of_depth[d - 1], first_of_depth[d]
        idx = np.searchsorted(key[p_lo:p_hi], parent_key[lo_i:hi_i]) + p_lo
        if not np.array_equal(key[np.minimum(idx, p_hi - 1)], parent_key[lo_i:hi_i]):
            raise AssertionError("octree parent lookup failed")
        parent[lo_i:hi_i] = idx
        # the bound cannot grow downwards; keep it so against rounding too
        ge_all[lo_i:hi_i] = np.minimum(ge_all[lo_i:hi_i], ge_all[idx])

    offsets = np.concatenate(([0], np.cumsum(np.concatenate(counts_parts)))).astype(np.int64)
    return TilePlan(
        members=order[np.concatenate(member_parts)],
        offsets=offsets,
        depth=depth,
        parent=parent,
        key=key,
        chunk=chunk,
        geometric_error=ge_all,
    )
