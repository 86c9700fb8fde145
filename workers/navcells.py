"""Navigation cells: the free space of a map's navigable bands cut into axis-aligned boxes.

The algorithm (documented with its parameters in docs/navcells.md):

1. **Occupancy.** A voxel grid (edge ``voxel_m``) spans the map's footprint from one voxel below
   the lowest geometry to ``clearance_m`` plus one voxel above the highest. Every triangle marks
   each voxel it may touch (a conservative rasterisation: the triangle is clipped to each voxel
   column along its dominant normal axis, and the plane's range over the column is marked), and
   every voxel holding at least ``min_points_per_voxel`` points is marked. The marks are dilated by
   ``ceil(clearance_m / voxel_m)`` voxels (Chebyshev), so a free voxel is at least ``clearance_m``
   from every triangle and every counted point along each axis.
2. **Ground surface.** Per voxel column the lowest mark, measured on the fine lattice of step 3
   (the middle of its lowest run of marked fine layers, at most 0.5 m deep), grey-opened over
   ``ground_window_m`` so roofs of floorless buildings (peaks narrower than the window) fall to the
   street level around them; columns with no geometry take the nearest column's value.
3. **Bands.** Free voxels connected (6-neighbours) to the top of the grid are reachable; closed
   interiors and the space under the terrain are not. Up to the first voxel plane at or above
   ``ground_height_m`` over the ground (level across each ground parent tile) the space is
   ``ground``, above that up to the ceiling (``ceiling_m`` above the lowest ground) it is
   ``aerial``. Above the grid everything is free and ``aerial``. The ground band is cut on a
   lattice ``voxel_m / ground_voxel_z_m`` times finer along z (the same marks; points count where
   their coarse voxel holds enough of them; dilated by ``ceil(clearance_m / ground_voxel_z_m)``
   fine layers along z), so where it begins does not depend on where the coarse lattice falls
   relative to the street (docs/navcells.md has the measurements).
4. **Boxes.** Voxels of one kind are merged greedily into boxes: runs along z, then runs of equal
   runs along x, then along y, never crossing a multiple of the kind's maximum cell size (the
   parent tiles), so every box stays inside one parent tile and hugs the occupied space. The free
   sky above the grid is cut into ``sky_cell_m`` tiles.
5. **Neighbours.** Two cells are neighbours when they share a face with positive area.

A later decomposition of the same map after a local change can start from the earlier one's
:class:`Marks` (``decompose_grid(..., reuse=(marks, changed_xy))``): where the caller says the
geometry may have changed (XY boxes) the voxel columns are marked again from the triangles and points
there, everywhere else the stored marks stand; the result is the same as marking every column again.

All coordinates are map-local metres; boxes are stored as float ``min``/``max`` corners on the
voxel lattice (``origin + integer · voxel_m``; ground cells' z on the fine lattice). Deterministic for a given input.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from scipy import ndimage

from schemas.errors import InputError
from tiles.tolerance import tol

CellKind = Literal["ground", "aerial"]
KINDS: tuple[str, str] = ("ground", "aerial")
_GROUND, _AERIAL = 1, 2
_MAX_VOXELS = 60_000_000


@dataclass(frozen=True)
class CellParams:
    """How free space is cut into cells. Lengths in metres.

    voxel_m: edge of the occupancy voxels (the resolution of every cell face).
    clearance_m: minimum distance (along each axis) from any cell to any triangle or counted point.
    ground_height_m: the ``ground`` band is this deep above the ground surface.
    ceiling_m: the ``aerial`` band ends this far above the lowest ground.
    ground_window_m: width of the grey opening that turns the lowest surface into the ground
        surface; must exceed the widest floorless building.
    max_ground_cell_m, max_aerial_cell_m: parent-tile size (x, y, z) of each kind inside the grid;
        no cell of that kind is larger.
    sky_cell_m: edge of the tiles of the free sky above the grid (x, y, z).
    min_points_per_voxel: a voxel holding fewer points is not occupied by points (isolated
        outliers do not block the air).
    """

    voxel_m: float = 1.0
    clearance_m: float = 1.0
    ground_height_m: float = 3.0
    ceiling_m: float = 120.0
    ground_window_m: float = 40.0
    max_ground_cell_m: tuple[float, float, float] = (6.0, 6.0, 3.0)
    max_aerial_cell_m: tuple[float, float, float] = (8.0, 8.0, 8.0)
    sky_cell_m: tuple[float, float, float] = (20.0, 20.0, 25.0)
    min_points_per_voxel: int = 3
    ground_voxel_z_m: float = 0.125


@dataclass
class Cell:
    """One navigation cell: an axis-aligned box of free space.

    id: index in the decomposition's list; kind: ``ground`` or ``aerial``; min, max: (3,) corners
    in map-local metres; neighbors: ids of the cells sharing a face (positive area), ascending.
    """

    id: int
    kind: CellKind
    min: np.ndarray
    max: np.ndarray
    neighbors: list[int] = field(default_factory=list)

    @property
    def size(self) -> np.ndarray:
        return self.max - self.min

    @property
    def volume(self) -> float:
        return float(np.prod(self.max - self.min))

    def to_json(self) -> dict:
        return {"id": self.id, "kind": self.kind, "min": [float(v) for v in self.min],
                "max": [float(v) for v in self.max], "neighbors": list(self.neighbors)}


@dataclass(frozen=True)
class Grid:
    """The voxel lattice: voxel (i, j, k) spans ``origin + (i, j, k) · voxel`` to ``+ voxel``."""

    origin: np.ndarray
    voxel: float
    shape: tuple[int, int, int]


@dataclass
class Decomposition:
    """Everything :func:`decompose_grid` computed: the cells and the voxel fields behind them.

    grid: the lattice; occupied: (nx, ny, nz) bool, dilated occupancy; kind: (nx, ny, nz) int8
    (0 none, 1 ground, 2 aerial) of the free band voxels on the coarse lattice; ground_z: (nx, ny) ground surface height;
    ceiling_z: absolute top of the aerial band; cells: the boxes.
    """

    grid: Grid
    occupied: np.ndarray
    kind: np.ndarray
    ground_z: np.ndarray
    ceiling_z: float
    cells: list[Cell]
    #: the marks the occupancy was dilated from (what a later decomposition of the map can reuse)
    marks: Marks | None = None
    #: with earlier marks: how many voxel columns were marked again (None: every column was)
    columns_marked: int | None = None


@dataclass
class Marks:
    """The voxel marks of a decomposition, before dilation: ``surf`` (nx, ny, nz) on the coarse lattice
    and ``surf_f`` (nx, ny, nzf) on the ground slab's fine one, which starts ``ext0`` coarse layers up
    with ``sub`` fine layers per coarse one; ``key`` names the lattice (origin, shape and the
    parameters the marks depend on)."""

    key: dict
    surf: np.ndarray
    surf_f: np.ndarray
    ext0: int
    sub: int

    def to_bytes(self) -> bytes:
        """The marks as a compressed npz of packed bits (a few MB for a square kilometre)."""
        out = io.BytesIO()
        np.savez_compressed(out, key=np.array(json.dumps(self.key)), ext0=self.ext0, sub=self.sub,
                            surf=np.packbits(self.surf, axis=None), surf_shape=self.surf.shape,
                            surf_f=np.packbits(self.surf_f, axis=None), surf_f_shape=self.surf_f.shape)
        return out.getvalue()

    def save(self, path: Path) -> None:
        Path(path).write_bytes(self.to_bytes())

    @staticmethod
    def load(path: Path | io.BytesIO) -> Marks:
        with np.load(path) as z:
            def bits(name: str) -> np.ndarray:
                shape = tuple(int(v) for v in z[f"{name}_shape"])
                return np.unpackbits(z[name], count=int(np.prod(shape))).astype(bool).reshape(shape)
            return Marks(key=json.loads(str(z["key"])), surf=bits("surf"), surf_f=bits("surf_f"),
                         ext0=int(z["ext0"]), sub=int(z["sub"]))


def _marks_key(origin: np.ndarray, shape: tuple[int, int, int], p: CellParams) -> dict:
    return {"origin": [float(v) for v in origin], "shape": [int(v) for v in shape], "voxel_m": float(p.voxel_m),
            "min_points_per_voxel": int(p.min_points_per_voxel), "ground_voxel_z_m": float(p.ground_voxel_z_m)}


def changed_columns(boxes: np.ndarray, grid: Grid) -> np.ndarray:
    """(nx, ny) bool: the voxel columns within one column of any XY box (B, 4) ``xmin, ymin, xmax, ymax``
    (map metres): the columns a triangle or point inside a box may mark."""
    nx, ny = grid.shape[:2]
    out = np.zeros((nx + 1, ny + 1), np.int64)
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    if len(b):
        v = float(np.broadcast_to(np.asarray(grid.voxel, np.float64), (3,))[0])
        i0 = np.clip(np.floor((b[:, 0] - grid.origin[0]) / v).astype(np.int64) - 1, 0, nx)
        j0 = np.clip(np.floor((b[:, 1] - grid.origin[1]) / v).astype(np.int64) - 1, 0, ny)
        i1 = np.clip(np.floor((b[:, 2] - grid.origin[0]) / v).astype(np.int64) + 2, 0, nx)
        j1 = np.clip(np.floor((b[:, 3] - grid.origin[1]) / v).astype(np.int64) + 2, 0, ny)
        ok = (i1 > i0) & (j1 > j0)
        i0, j0, i1, j1 = i0[ok], j0[ok], i1[ok], j1[ok]
        np.add.at(out, (i0, j0), 1)
        np.add.at(out, (i1, j0), -1)
        np.add.at(out, (i0, j1), -1)
        np.add.at(out, (i1, j1), 1)
    return np.asarray(out.cumsum(axis=0).cumsum(axis=1)[:nx, :ny] > 0)


def _in_columns(cols: np.ndarray, i0: np.ndarray, j0: np.ndarray, i1: np.ndarray, j1: np.ndarray) -> np.ndarray:
    """Per box of columns [i0, i1] × [j0, j1] (inclusive, clipped here): whether it holds a ``cols`` column."""
    nx, ny = cols.shape
    sat = np.zeros((nx + 1, ny + 1), np.int64)
    sat[1:, 1:] = cols.astype(np.int64).cumsum(axis=0).cumsum(axis=1)
    a0, b0 = np.clip(i0, 0, nx), np.clip(j0, 0, ny)
    a1, b1 = np.clip(i1 + 1, 0, nx), np.clip(j1 + 1, 0, ny)
    ok = (a1 > a0) & (b1 > b0)
    total = sat[a1, b1] - sat[a0, b1] - sat[a1, b0] + sat[a0, b0]
    return np.asarray(ok & (total > 0))


def _check(p: CellParams) -> None:
    checks = [
        (p.voxel_m > 0 and math.isfinite(p.voxel_m), "voxel_m", "a positive voxel edge in metres"),
        (p.clearance_m >= 0, "clearance_m", "a clearance of 0 m or more"),
        (p.ground_height_m > 0, "ground_height_m", "a positive ground band depth"),
        (p.ceiling_m > p.ground_height_m, "ceiling_m", "a ceiling above the ground band"),
        (p.ground_window_m > 0, "ground_window_m", "a positive opening window"),
        (p.min_points_per_voxel >= 1, "min_points_per_voxel", "at least 1 point"),
        (0 < p.ground_voxel_z_m <= p.voxel_m, "ground_voxel_z_m", "a vertical step in (0, voxel_m]"),
    ]
    for size_name in ("max_ground_cell_m", "max_aerial_cell_m", "sky_cell_m"):
        size = getattr(p, size_name)
        checks.append((len(size) == 3 and all(s >= p.voxel_m for s in size), size_name,
                       "three sizes (x, y, z), each at least one voxel"))
    for ok, name, want in checks:
        if not ok:
            raise InputError(f"cell parameter {name}={getattr(p, name)!r} is invalid: use {want}",
                             code="invalid_cell_params", details={"field": name})


def _triangles(triangles: np.ndarray | None) -> np.ndarray:
    if triangles is None:
        return np.zeros((0, 3, 3))
    tri = np.asarray(triangles, dtype=np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise InputError(f"triangles must have shape (T, 3, 3), got {tri.shape}", code="invalid_triangles")
    if not np.isfinite(tri).all():
        raise InputError("triangles hold NaN or infinite coordinates: drop or fix them", code="invalid_triangles")
    return tri


def _points(points: np.ndarray | None) -> np.ndarray:
    if points is None:
        return np.zeros((0, 3))
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {pts.shape}", code="invalid_points")
    return pts[np.isfinite(pts).all(axis=1)]


def rasterize_triangles(tri: np.ndarray, grid: Grid) -> np.ndarray:
    """(K, 3) int voxel indices (possibly repeated, inside the grid) of every voxel a triangle may touch.

    tri: (T, 3, 3); ``grid.voxel`` is one edge or (3,) edges per axis. Conservative: every voxel
    whose closed box meets a triangle is listed. Each
    triangle is cut into columns along its dominant normal axis ``a``: for every row of the other
    two axes (b, c), the triangle clipped to the row strip gives the exact b-range, each voxel
    column of that range gets the plane's a-range over the column's square (clipped to the
    triangle's a-range). Zero-area triangles are skipped (nothing can hit them).
    """
    v = np.broadcast_to(np.asarray(grid.voxel, dtype=np.float64), (3,))
    org = grid.origin
    shape = np.asarray(grid.shape)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    n = np.cross(e1, e2)
    nlen = np.linalg.norm(n, axis=1)
    scale = np.maximum(np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1))
    keep = nlen > tol.zero * np.maximum(scale, 1.0) ** 2
    tri = tri[keep]
    # the normal in lattice units (the lattice may be finer along z than across)
    n = np.cross((tri[:, 1] - tri[:, 0]) / v, (tri[:, 2] - tri[:, 0]) / v)
    dom = np.argmax(np.abs(n), axis=1)
    out: list[np.ndarray] = []
    for a in range(3):
        sel = dom == a
        if not sel.any():
            continue
        b, c = [ax for ax in range(3) if ax != a]
        t = tri[sel]
        nn = n[sel]
        # local lattice coordinates (voxel units, grid origin at 0)
        P = (t - org) / v  # (m, 3, 3)
        pb, pc, pa = P[:, :, b], P[:, :, c], P[:, :, a]
        rows_lo = np.floor(pc.min(axis=1) - tol.voxel).astype(np.int64)
        rows_hi = np.floor(pc.max(axis=1) + tol.voxel).astype(np.int64)
        rows_lo = np.maximum(rows_lo, 0)
        rows_hi = np.minimum(rows_hi, shape[c] - 1)
        nrows = np.maximum(rows_hi - rows_lo + 1, 0)
        tid = np.repeat(np.arange(len(t)), nrows)
        if not len(tid):
            continue
        row = np.repeat(rows_lo, nrows) + (np.arange(len(tid)) - np.repeat(np.cumsum(nrows) - nrows, nrows))
        w0 = row.astype(np.float64)
        w1 = w0 + 1.0
        qb, qc = pb[tid], pc[tid]  # (R, 3)
        cand = np.full((len(tid), 9), np.nan)
        inside = (qc >= w0[:, None] - tol.voxel) & (qc <= w1[:, None] + tol.voxel)
        cand[:, :3] = np.where(inside, qb, np.nan)
        k = 3
        for i in range(3):
            j = (i + 1) % 3
            db = qb[:, j] - qb[:, i]
            dc = qc[:, j] - qc[:, i]
            with np.errstate(divide="ignore", invalid="ignore"):
                for wl in (w0, w1):
                    s = (wl - qc[:, i]) / dc
                    ok = (dc != 0) & (s >= -tol.voxel) & (s <= 1 + tol.voxel)
                    cand[:, k] = np.where(ok, qb[:, i] + s * db, np.nan)
                    k += 1
        # edges are 3 × 2 = 6 candidates: k ran 3..8
        valid = ~np.isnan(cand).all(axis=1)
        bmin = np.nanmin(np.where(valid[:, None], cand, 0.0), axis=1)
        bmax = np.nanmax(np.where(valid[:, None], cand, 0.0), axis=1)
        tid, row, bmin, bmax = tid[valid], row[valid], bmin[valid], bmax[valid]
        cols_lo = np.maximum(np.floor(bmin - tol.voxel).astype(np.int64), 0)
        cols_hi = np.minimum(np.floor(bmax + tol.voxel).astype(np.int64), shape[b] - 1)
        ncols = np.maximum(cols_hi - cols_lo + 1, 0)
        tid2 = np.repeat(tid, ncols)
        if not len(tid2):
            continue
        col = np.repeat(cols_lo, ncols) + (np.arange(len(tid2)) - np.repeat(np.cumsum(ncols) - ncols, ncols))
        row2 = np.repeat(row, ncols)
        # plane a(b, c) over the column square [col, col+1] × [row, row+1] (lattice units)
        nb, nc, na = nn[tid2, b], nn[tid2, c], nn[tid2, a]
        p0 = P[tid2, 0]
        ub = col + 0.5 - p0[:, b]
        uc = row2 + 0.5 - p0[:, c]
        a_mid = p0[:, a] - (nb * ub + nc * uc) / na
        half = 0.5 * (np.abs(nb) + np.abs(nc)) / np.abs(na)
        amin_t, amax_t = pa.min(axis=1)[tid2], pa.max(axis=1)[tid2]
        alo = np.maximum(a_mid - half, amin_t)
        ahi = np.minimum(a_mid + half, amax_t)
        lay_lo = np.maximum(np.floor(alo - tol.voxel).astype(np.int64), 0)
        lay_hi = np.minimum(np.floor(ahi + tol.voxel).astype(np.int64), shape[a] - 1)
        nlay = np.maximum(lay_hi - lay_lo + 1, 0)
        m = np.repeat(np.arange(len(tid2)), nlay)
        lay = np.repeat(lay_lo, nlay) + (np.arange(len(m)) - np.repeat(np.cumsum(nlay) - nlay, nlay))
        idx = np.zeros((len(m), 3), dtype=np.int64)
        idx[:, a] = lay
        idx[:, b] = col[m]
        idx[:, c] = row2[m]
        out.append(idx)
    return np.concatenate(out) if out else np.zeros((0, 3), dtype=np.int64)


def _grey_open_ground(low: np.ndarray, window: int) -> np.ndarray:
    """(nx, ny) ground height from the lowest-surface height ``low`` (inf where a column is empty)."""
    big = np.where(np.isfinite(low), low, np.inf)
    eroded = ndimage.minimum_filter(big, size=window, mode="nearest")
    opened = ndimage.maximum_filter(eroded, size=window, mode="nearest")
    opened = np.minimum(opened, big)
    bad = ~np.isfinite(opened)
    if bad.all():
        return np.zeros_like(low)
    if bad.any():
        _, (ii, jj) = ndimage.distance_transform_edt(bad, return_indices=True)
        opened = opened[ii, jj]
    return opened


def _tile_min(a: np.ndarray, cx: int, cy: int) -> np.ndarray:
    """(nx, ny) array whose every value is the minimum of ``a`` over its (cx, cy) lattice tile."""
    nx, ny = a.shape
    px, py = -nx % cx, -ny % cy
    padded = np.pad(a, ((0, px), (0, py)), mode="edge")
    t = padded.reshape((nx + px) // cx, cx, (ny + py) // cy, cy).min(axis=(1, 3))
    return np.repeat(np.repeat(t, cx, axis=0), cy, axis=1)[:nx, :ny]


def _runs(labels: np.ndarray, cap: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Runs of equal non-zero labels along the last axis of (R, L) ``labels``, cut at multiples of ``cap[label]``.

    Returns (row, start, stop, label) arrays of the runs, in row-major order.
    """
    R, L = labels.shape
    x = np.arange(L)
    lab = labels
    nz = lab != 0
    prev = np.concatenate([np.zeros((R, 1), lab.dtype), lab[:, :-1]], axis=1)
    nxt = np.concatenate([lab[:, 1:], np.zeros((R, 1), lab.dtype)], axis=1)
    capl = cap[lab]
    start = nz & ((prev != lab) | (x[None, :] % capl == 0))
    stop = nz & ((nxt != lab) | ((x[None, :] + 1) % capl == 0))
    rs, xs = np.nonzero(start)
    re, xe = np.nonzero(stop)
    return rs, xs, xe + 1, lab[rs, xs]


def _merge(keys: np.ndarray, pos: np.ndarray, cap: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge items with equal ``keys`` rows at consecutive ``pos`` (not across multiples of ``cap``).

    keys: (M, K) int (the last column is the label, indexing ``cap``); pos: (M,) int.
    Returns (first item index of each group, group start pos, group stop pos).
    """
    order = np.lexsort((pos,) + tuple(keys[:, i] for i in range(keys.shape[1] - 1, -1, -1)))
    k = keys[order]
    p = pos[order]
    same = np.zeros(len(order), dtype=bool)
    if len(order) > 1:
        same[1:] = (k[1:] == k[:-1]).all(axis=1) & (p[1:] == p[:-1] + 1) & (p[1:] % cap[k[1:, -1]] != 0)
    starts = np.flatnonzero(~same)
    stops = np.append(starts[1:], len(order)) - 1
    return order[starts], p[starts], p[stops] + 1


def _merge_boxes(lo: np.ndarray, hi: np.ndarray, lab: np.ndarray, axis: int,
                 cap: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge chains of boxes that touch along ``axis`` with equal extents on the other axes.

    lo, hi: (B, 3) int; lab: (B,) labels indexing ``cap`` (the parent tile size along ``axis``);
    two boxes never merge across a multiple of the cap, so merged boxes stay in their parent tile.
    """
    o = [ax for ax in range(3) if ax != axis]
    keys = np.stack([lab, lo[:, o[0]], hi[:, o[0]], lo[:, o[1]], hi[:, o[1]]], axis=1)
    order = np.lexsort((lo[:, axis],) + tuple(keys[:, i] for i in range(4, -1, -1)))
    k = keys[order]
    a0 = lo[order, axis]
    a1 = hi[order, axis]
    same = np.zeros(len(order), dtype=bool)
    if len(order) > 1:
        same[1:] = (k[1:] == k[:-1]).all(axis=1) & (a0[1:] == a1[:-1]) & (a0[1:] % cap[k[1:, 0]] != 0)
    starts = np.flatnonzero(~same)
    stops = np.append(starts[1:], len(order)) - 1
    first = order[starts]
    nlo = lo[first].copy()
    nhi = hi[first].copy()
    nhi[:, axis] = a1[stops]
    return nlo, nhi, lab[first]


def greedy_boxes(kind: np.ndarray, caps: dict[int, tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Non-overlapping boxes that exactly cover the non-zero voxels of ``kind``, one label per box.

    kind: (nx, ny, nz) small int labels (0 = empty); caps: label -> (cx, cy, cz) parent tile size
    in voxels. Returns lo (B, 3) int, hi (B, 3) int (exclusive), label (B,). Runs along z first,
    then equal runs are merged along x, then equal rectangles along y; then any two boxes whose
    union is a box inside one parent tile are merged, until none is left.
    """
    nx, ny, nz = kind.shape
    nlab = int(kind.max()) + 1 if kind.size else 1
    cap = np.ones((3, max(nlab, 3)), dtype=np.int64)
    for label, c in caps.items():
        cap[:, label] = c
    # 1. runs along z
    r, z0, z1, lab = _runs(kind.reshape(nx * ny, nz), cap[2])
    if not len(r):  # nothing to cover (e.g. no free voxel of this lattice's kind)
        empty = np.zeros((0, 3), dtype=np.int64)
        return empty, empty.copy(), np.zeros(0, dtype=kind.dtype)
    ix, iy = np.divmod(r, ny)
    # 2. merge along x: keys (y, z0, z1, label), pos x
    first, x0, x1 = _merge(np.stack([iy, z0, z1, lab], axis=1), ix, cap[0])
    iy, z0, z1, lab = iy[first], z0[first], z1[first], lab[first]
    # 3. merge along y: keys (x0, x1, z0, z1, label), pos y
    first, y0, y1 = _merge(np.stack([x0, x1, z0, z1, lab], axis=1), iy, cap[1])
    lo = np.stack([x0[first], y0, z0[first]], axis=1)
    hi = np.stack([x1[first], y1, z1[first]], axis=1)
    lab = lab[first]
    # 4. boxes whose union is a box are merged, axis after axis, until nothing changes
    while True:
        n = len(lo)
        for a in (2, 0, 1):
            lo, hi, lab = _merge_boxes(lo, hi, lab, a, cap[a])
        if len(lo) == n:
            return lo, hi, lab


def box_neighbors(lo: np.ndarray, hi: np.ndarray) -> list[list[int]]:
    """Neighbour lists of integer boxes: pairs sharing a face with positive area.

    lo, hi: (B, 3) int, boxes ``[lo, hi)`` that do not overlap. Returns one ascending list per box.
    Pairs are found per face plane by broadcasting, so this suits up to a few thousand boxes per
    plane (see :func:`grid_neighbor_pairs` for boxes painted on a voxel grid).
    """
    pairs: list[np.ndarray] = []
    for a in range(3):
        o = [ax for ax in range(3) if ax != a]
        ha = hi[:, a]
        la = lo[:, a]
        order_h = np.argsort(ha, kind="stable")
        order_l = np.argsort(la, kind="stable")
        vals_h, start_h = np.unique(ha[order_h], return_index=True)
        vals_l, start_l = np.unique(la[order_l], return_index=True)
        end_h = np.append(start_h[1:], len(order_h))
        end_l = np.append(start_l[1:], len(order_l))
        _, ih, il = np.intersect1d(vals_h, vals_l, return_indices=True)
        for i, j in zip(ih, il, strict=True):
            A = order_h[start_h[i]:end_h[i]]
            B = order_l[start_l[j]:end_l[j]]
            ov = np.ones((len(A), len(B)), dtype=bool)
            for ax in o:
                ov &= (np.maximum(lo[A, ax][:, None], lo[B, ax][None, :])
                       < np.minimum(hi[A, ax][:, None], hi[B, ax][None, :]))
            ai, bi = np.nonzero(ov)
            if len(ai):
                pairs.append(np.stack([A[ai], B[bi]], axis=1))
    return _lists(np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64), len(lo))


def _lists(pairs: np.ndarray, n: int) -> list[list[int]]:
    """Symmetric ascending neighbour lists of ``n`` items from (P, 2) index pairs."""
    nbrs: list[list[int]] = [[] for _ in range(n)]
    if not len(pairs):
        return nbrs
    pr = np.concatenate([pairs, pairs[:, ::-1]]).astype(np.int64)
    pr = np.unique(pr[:, 0] * n + pr[:, 1])
    a, b = np.divmod(pr, n)
    split = np.searchsorted(a, np.arange(n + 1))
    for i in range(n):
        nbrs[i] = b[split[i]:split[i + 1]].tolist()
    return nbrs


def paint(lo: np.ndarray, hi: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(shape) int32 grid holding each box's index on its voxels, -1 elsewhere (boxes must not overlap)."""
    ids = np.full(shape, -1, dtype=np.int32)
    for i, (b0, b1) in enumerate(zip(lo.tolist(), hi.tolist(), strict=True)):
        ids[tuple(slice(a, b) for a, b in zip(b0, b1, strict=True))] = i
    return ids


def grid_neighbor_pairs(ids: np.ndarray) -> np.ndarray:
    """(P, 2) unique index pairs of boxes painted on ``ids`` (any dimension) that touch across a voxel face."""
    n = int(ids.max()) + 1 if ids.size else 0
    out: list[np.ndarray] = []
    for a in range(ids.ndim):
        s0 = [slice(None)] * ids.ndim
        s1 = [slice(None)] * ids.ndim
        s0[a] = slice(0, -1)
        s1[a] = slice(1, None)
        u, w = ids[tuple(s0)], ids[tuple(s1)]
        m = (u != w) & (u >= 0) & (w >= 0)
        code = u[m].astype(np.int64) * n + w[m]
        # runs of equal codes along the scan are frequent: drop repeats before sorting
        if len(code) > 1:
            code = code[np.append(True, code[1:] != code[:-1])]
        out.append(np.unique(code))
    codes = np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)
    return np.stack(np.divmod(codes, max(n, 1)), axis=1)


def _fine_ground(surf_f: np.ndarray, oz: float, vz: float, max_run_m: float) -> np.ndarray:
    """(nx, ny) height of the lowest surface from fine marks (nan where a column has none).

    The lowest run of consecutive marked layers (at most ``max_run_m`` deep) is the surface with its
    noise; its middle is the surface height.
    """
    has = surf_f.any(axis=2)
    m0 = np.argmax(surf_f, axis=2)
    cap = max(int(round(max_run_m / vz)), 1)
    nzf = surf_f.shape[2]
    run = np.ones_like(m0)
    alive = has.copy()
    for d in range(1, cap):
        idx = np.minimum(m0 + d, nzf - 1)
        nxt = np.take_along_axis(surf_f, idx[:, :, None], axis=2)[:, :, 0] & (m0 + d < nzf)
        alive &= nxt
        run += alive
    return np.where(has, oz + (m0 + 0.5 * run) * vz, np.nan)


def _point_bounds(points: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
    """(min, max) of ``points`` (N >= 1, 3) when every point is finite (as float64), else None."""
    if points is None:
        return None
    raw = np.asarray(points)
    if raw.ndim != 2 or raw.shape[1] != 3 or not len(raw):
        return None
    lo, hi = raw.min(axis=0).astype(np.float64), raw.max(axis=0).astype(np.float64)
    return (lo, hi) if np.isfinite(lo).all() and np.isfinite(hi).all() else None


def decompose_grid(triangles: np.ndarray | None, points: np.ndarray | None,
                   params: CellParams = CellParams(),
                   reuse: tuple[Marks, np.ndarray] | None = None) -> Decomposition:
    """The cells with the voxel fields they were cut from (see the module docstring).

    triangles: (T, 3, 3) map-local metres or None; points: (N, 3) or None. At least one must hold
    geometry (it defines the map's footprint).
    reuse: (marks of an earlier decomposition of this map, (B, 4) XY boxes ``xmin, ymin, xmax, ymax``
    holding every triangle and point that is not in the earlier one's input). Columns away from the
    boxes keep the marks; the result is the one without ``reuse``. Marks of another lattice (the
    change moved the map's bounds, the ground slab or the parameters) are not used.
    """
    _check(params)
    tri = _triangles(triangles)
    bounds = _point_bounds(points) if reuse is not None else None
    pmin: np.ndarray | None
    pmax: np.ndarray | None
    if bounds is not None:  # every point is finite: only those near the change are read below
        raw = np.asarray(points)
        pts = np.zeros((0, 3))
        pmin, pmax = bounds
    else:
        raw = None
        pts = _points(points)
        pmin, pmax = (pts.min(axis=0), pts.max(axis=0)) if len(pts) else (None, None)
    if not len(tri) and pmin is None:
        raise InputError("no geometry to cut cells from: give triangles or points", code="no_geometry")
    v = params.voxel_m
    ends = [tri.reshape(-1, 3)] + ([] if pmin is None or pmax is None else [pmin[None], pmax[None]])
    allp = np.concatenate(ends)
    gmin, gmax = allp.min(axis=0), allp.max(axis=0)
    k_dil = math.ceil(params.clearance_m / v - tol.snap)
    origin = np.floor(gmin / v) * v
    origin[2] -= v
    top = gmax[2] + params.clearance_m + v
    nx = max(int(math.ceil((gmax[0] - origin[0]) / v - tol.snap)), 1)
    ny = max(int(math.ceil((gmax[1] - origin[1]) / v - tol.snap)), 1)
    nz = max(int(math.ceil((top - origin[2]) / v - tol.snap)), 1)
    if nx * ny * nz > _MAX_VOXELS:
        raise InputError(
            f"the map needs {nx}×{ny}×{nz} voxels of {v} m, more than {_MAX_VOXELS}: use a larger voxel_m",
            code="too_many_voxels", details={"shape": [nx, ny, nz], "voxel_m": v})
    grid = Grid(origin=origin, voxel=v, shape=(nx, ny, nz))
    key = _marks_key(origin, grid.shape, params)
    marks = None
    if reuse is not None and reuse[0].key == key:
        marks = reuse[0]
    elif raw is not None:  # the marks are of another lattice: mark everything (all points read)
        return decompose_grid(triangles, points, params)
    cols = None if marks is None else changed_columns(reuse[1], grid)  # type: ignore[index]
    if cols is not None:
        # the triangles that may mark a changed column, and the points in (or next to) one
        tlo = np.floor((tri[:, :, :2].min(axis=1) - origin[:2]) / v).astype(np.int64) - 1
        thi = np.floor((tri[:, :, :2].max(axis=1) - origin[:2]) / v).astype(np.int64) + 1
        tri_near = _in_columns(cols, tlo[:, 0], tlo[:, 1], thi[:, 0], thi[:, 1])
        ci, cj = np.flatnonzero(cols.any(axis=1)), np.flatnonzero(cols.any(axis=0))
        if len(ci) and raw is not None:
            x0, x1 = origin[0] + (ci[0] - 1) * v, origin[0] + (ci[-1] + 2) * v
            y0, y1 = origin[1] + (cj[0] - 1) * v, origin[1] + (cj[-1] + 2) * v
            near = (raw[:, 0] >= x0) & (raw[:, 0] <= x1) & (raw[:, 1] >= y0) & (raw[:, 1] <= y1)
            pts = np.asarray(raw[near], np.float64)
    surf = np.zeros((nx, ny, nz), dtype=bool) if marks is None else marks.surf.copy()
    if cols is not None:
        surf[cols] = False
        idx = rasterize_triangles(tri[tri_near], grid)
        idx = idx[cols[idx[:, 0], idx[:, 1]]]
    else:
        idx = rasterize_triangles(tri, grid)
    surf[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    dense_grid = None  # (nx, ny, nz): the voxels holding enough points, where the points were read
    counted = np.zeros(0, np.int64)  # the same as ascending flat indices, when only some columns were
    if len(pts):
        pi = np.floor((pts - origin) / v).astype(np.int64)
        ok = ((pi >= 0) & (pi < np.asarray(grid.shape))).all(axis=1)
        if cols is not None:
            ok[ok] = cols[pi[ok, 0], pi[ok, 1]]
        flat = np.ravel_multi_index(pi[ok].T, grid.shape)
        if cols is None:
            dense_grid = np.bincount(flat, minlength=nx * ny * nz).reshape(grid.shape) >= params.min_points_per_voxel
            surf |= dense_grid
        else:
            u, per_voxel = np.unique(flat, return_counts=True)
            counted = u[per_voxel >= params.min_points_per_voxel]
            surf.reshape(-1)[counted] = True
    # a first ground surface from the coarse marks: where the fine ground slab goes
    has = surf.any(axis=2)
    low = np.where(has, origin[2] + (np.argmax(surf, axis=2) + 0.5) * v, np.inf)
    window = max(int(round(params.ground_window_m / v)), 1)
    ground_coarse = _grey_open_ground(low, window)
    occ = ndimage.binary_dilation(surf, structure=np.ones((3, 3, 3), bool), iterations=k_dil) if k_dil else surf
    free = ~occ
    # reachable free space: components touching the top layer
    lab, _ = ndimage.label(free)
    top_labels = np.unique(lab[:, :, -1])
    reach = np.isin(lab, top_labels[top_labels > 0])

    def vox(size: tuple[float, float, float]) -> tuple[int, int, int]:
        return tuple(max(int(round(s / v)), 1) for s in size)  # type: ignore[return-value]

    gcap = vox(params.max_ground_cell_m)
    acap = vox(params.max_aerial_cell_m)
    # --- the ground slab: the same occupancy on a lattice `sub` times finer along z
    sub = max(int(math.ceil(v / params.ground_voxel_z_m - tol.snap)), 1)
    vz = v / sub
    kz_dil = math.ceil(params.clearance_m / vz - tol.snap)
    core0 = int(math.floor((float(ground_coarse.min()) - origin[2]) / v)) - 1
    core0 = max(core0 - core0 % gcap[2], 0)  # starts on a ground parent tile's floor
    core1 = min(int(math.ceil((float(ground_coarse.max()) + params.ground_height_m - origin[2]) / v)) + 2, nz)
    core1 = max(core1, core0 + 1)
    ext0, ext1 = max(core0 - k_dil - 1, 0), min(core1 + k_dil + 1, nz)
    nzf = (ext1 - ext0) * sub
    if nx * ny * nzf > _MAX_VOXELS:
        raise InputError(
            f"the ground band needs {nx}×{ny}×{nzf} voxels, more than {_MAX_VOXELS}: use a larger voxel_m "
            "or ground_voxel_z_m", code="too_many_voxels", details={"shape": [nx, ny, nzf], "voxel_m": v})
    oz_f = origin[2] + ext0 * v
    fgrid = Grid(origin=np.array([origin[0], origin[1], oz_f]), voxel=(v, v, vz), shape=(nx, ny, nzf))  # type: ignore[arg-type]
    zlo, zhi = oz_f - v, oz_f + (ext1 - ext0 + 1) * v
    tz = tri[:, :, 2]
    sel = (tz.min(axis=1) <= zhi) & (tz.max(axis=1) >= zlo)
    if marks is not None and (marks.ext0, marks.sub, marks.surf_f.shape) != (ext0, sub, (nx, ny, nzf)):
        # the ground slab moved: its marks are of another lattice
        return decompose_grid(triangles, points, params)
    surf_f = np.zeros((nx, ny, nzf), dtype=bool) if marks is None else marks.surf_f.copy()
    if cols is not None:
        surf_f[cols] = False
        fi = rasterize_triangles(tri[sel & tri_near], fgrid)
        fi = fi[cols[fi[:, 0], fi[:, 1]]]
    else:
        fi = rasterize_triangles(tri[sel], fgrid)
    surf_f[fi[:, 0], fi[:, 1], fi[:, 2]] = True
    if dense_grid is not None or len(counted):
        # a fine voxel holding a point is marked when its coarse voxel holds enough points
        q = (pts - fgrid.origin) / np.array([v, v, vz])
        qi = np.floor(q).astype(np.int64)
        ok = ((qi >= 0) & (qi < np.asarray(fgrid.shape))).all(axis=1)
        qi = qi[ok]
        if dense_grid is not None:
            dense = dense_grid[qi[:, 0], qi[:, 1], ext0 + qi[:, 2] // sub]
        else:
            qi = qi[cols[qi[:, 0], qi[:, 1]]]  # type: ignore[index]
            coarse_at = np.ravel_multi_index((qi[:, 0], qi[:, 1], ext0 + qi[:, 2] // sub), grid.shape)
            at = np.minimum(np.searchsorted(counted, coarse_at), len(counted) - 1)
            dense = counted[at] == coarse_at
        qi = qi[dense]
        surf_f[qi[:, 0], qi[:, 1], qi[:, 2]] = True
    # the ground surface: the middle of the lowest fine run of marks (coarse where the slab has none)
    fine_low = _fine_ground(surf_f, oz_f, vz, 0.5)
    low = np.where(np.isfinite(fine_low) & (fine_low < low + v), fine_low, low)
    ground_z = _grey_open_ground(low, window)
    ceiling_z = float(ground_z.min() + params.ceiling_m)
    if k_dil or kz_dil:
        occ_f = ndimage.maximum_filter(surf_f, size=(2 * k_dil + 1, 2 * k_dil + 1, 2 * kz_dil + 1),
                                       mode="constant", cval=False)
    else:
        occ_f = surf_f
    c0, c1 = (core0 - ext0) * sub, (core1 - ext0) * sub
    free_f = ~occ_f[:, :, c0:c1]
    # reachable: a fine free component holding a voxel whose coarse voxel is reachable
    lab_f, _ = ndimage.label(free_f)
    reach_up = np.repeat(reach[:, :, core0:core1], sub, axis=2)
    good = np.unique(lab_f[reach_up & free_f])
    reach_f = np.isin(lab_f, good[good > 0])
    # the top of the ground band: level across each ground parent tile (ground_height_m over its
    # lowest column), on the first coarse lattice plane at or above it, so the aerial band above
    # keeps the coarse lattice
    top_z = _tile_min(ground_z + params.ground_height_m, gcap[0], gcap[1])
    kt = np.ceil((top_z - origin[2]) / v - tol.snap).astype(np.int64)
    kt = np.clip(kt, core0, core1)
    zc = origin[2] + (np.arange(nz) + 0.5) * v
    h = zc[None, None, :] - ground_z[:, :, None]
    band = reach & (h >= 0) & (zc[None, None, :] < ceiling_z)
    under = np.arange(nz)[None, None, :] < kt[:, :, None]
    kind = np.zeros(grid.shape, dtype=np.int8)
    kind[band & under] = _GROUND
    kind[band & ~under] = _AERIAL
    coarse = np.where(kind == _AERIAL, kind, 0).astype(np.int8)
    gf = np.arange(c0, c1) + ext0 * sub  # global fine layer index of each core layer
    zcf = origin[2] + (gf + 0.5) * vz
    kind_f = np.zeros(free_f.shape, dtype=np.int8)
    gmask = (reach_f & (zcf[None, None, :] >= ground_z[:, :, None]) & (zcf[None, None, :] < ceiling_z)
             & (gf[None, None, :] < (kt * sub)[:, :, None]))
    kind_f[gmask] = _GROUND

    lo, hi, labs = greedy_boxes(coarse, {_AERIAL: acap})
    flo, fhi, flabs = greedy_boxes(kind_f, {_GROUND: (gcap[0], gcap[1], gcap[2] * sub)})
    ids = paint(lo, hi, grid.shape)
    pairs = [grid_neighbor_pairs(ids)]
    n_in = len(lo)
    # the slab with the aerial boxes over it, on the fine lattice: every pair that touches there
    ids_f = paint(flo, fhi, free_f.shape)
    comb = np.repeat(ids[:, :, core0:core1], sub, axis=2)
    comb = np.where(ids_f >= 0, ids_f.astype(np.int64) + n_in, comb).astype(np.int64)
    # the sky above the grid, tiled; its tiles form a lattice, painted one voxel per tile
    kz_ceiling = int(math.floor((ceiling_z - origin[2]) / v + tol.snap))
    slo = np.zeros((0, 3), np.int64)
    shi = np.zeros((0, 3), np.int64)
    n_sky = 0
    top_ids = ids[:, :, -1].astype(np.int64)
    if core1 == nz:
        top_f = comb[:, :, -1]
        top_ids = np.where(top_ids >= 0, top_ids, top_f)
    if kz_ceiling > nz:
        step = np.array(vox(params.sky_cell_m))
        axes = [np.arange(0, nx, step[0]), np.arange(0, ny, step[1]), np.arange(nz, kz_ceiling, step[2])]
        gx, gy, gz = np.meshgrid(*axes, indexing="ij")
        slo = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
        shi = np.minimum(slo + step, np.array([nx, ny, kz_ceiling]))
        n_sky = len(slo)
    # numbering: coarse in-grid boxes, fine ground boxes, sky tiles
    sky_offset = n_in + len(flo)
    comb_pairs = grid_neighbor_pairs(comb.astype(np.int32)) if comb.size else np.zeros((0, 2), np.int64)
    pairs.append(comb_pairs)
    if n_sky:
        lattice = np.arange(n_sky, dtype=np.int32).reshape(gx.shape)
        pairs.append(sky_offset + grid_neighbor_pairs(lattice))
        low_t = np.flatnonzero(slo[:, 2] == nz)
        sky_img = paint(slo[low_t, :2], shi[low_t, :2], (nx, ny))
        m = (top_ids >= 0) & (sky_img >= 0)
        if m.any():
            pairs.append(np.unique(np.stack([top_ids[m], sky_offset + low_t[sky_img[m]]], axis=1).astype(np.int64), axis=0))
    # corners in fine z units (sub per voxel) so all boxes sort and convert alike
    all_lo = np.concatenate([lo * [1, 1, sub], flo + [0, 0, ext0 * sub + c0], slo * [1, 1, sub]]).astype(np.int64)
    all_hi = np.concatenate([hi * [1, 1, sub], fhi + [0, 0, ext0 * sub + c0], shi * [1, 1, sub]]).astype(np.int64)
    labs = np.concatenate([labs, flabs, np.full(n_sky, _AERIAL, dtype=labs.dtype)])
    # ids follow the lowest corner: z, then y, then x
    order = np.lexsort((all_lo[:, 0], all_lo[:, 1], all_lo[:, 2]))
    rank = np.zeros(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    nbrs = _lists(rank[np.concatenate(pairs).astype(np.int64)], len(all_lo))
    all_lo, all_hi, labs = all_lo[order], all_hi[order], labs[order]

    def world(b: np.ndarray) -> np.ndarray:
        out = origin + b * v
        out[:, 2] = origin[2] + (b[:, 2] // sub) * v + (b[:, 2] % sub) * vz
        return out

    mins, maxs = world(all_lo), world(all_hi)
    cells = [Cell(id=i, kind=KINDS[int(labs[i]) - 1], min=mins[i], max=maxs[i], neighbors=nbrs[i])  # type: ignore[arg-type]
             for i in range(len(all_lo))]
    return Decomposition(grid=grid, occupied=occ, kind=kind, ground_z=ground_z, ceiling_z=ceiling_z, cells=cells,
                         marks=Marks(key=key, surf=surf, surf_f=surf_f, ext0=ext0, sub=sub),
                         columns_marked=None if cols is None else int(cols.sum()))


def decompose(triangles: np.ndarray | None, points: np.ndarray | None,
              params: CellParams = CellParams()) -> list[Cell]:
    """Cells of the free space in the ground and aerial bands of a map.

    triangles: (T, 3, 3) map-local metres (or None); points: (N, 3) map-local metres (or None).
    Cells never come within ``params.clearance_m`` (per axis) of a triangle or of a voxel holding
    ``min_points_per_voxel`` points, never overlap, and cover every free band voxel; ``neighbors``
    is symmetric. Ids are list indices, ordered by the box's lowest corner (z, then y, then x).
    """
    return decompose_grid(triangles, points, params).cells


def locate(cells: list[Cell], xyz: np.ndarray) -> int | None:
    """Id of the cell holding the point ``xyz`` (3,), or None when it is in no cell.

    Boxes are half-open ``[min, max)`` so a point on a shared face belongs to one cell; a point on
    the outer boundary of the cells falls back to the closed box of lowest id.
    """
    p = np.asarray(xyz, dtype=np.float64).reshape(3)
    if not len(cells) or not np.isfinite(p).all():
        return None
    lo = np.array([c.min for c in cells])
    hi = np.array([c.max for c in cells])
    inside = ((p >= lo) & (p < hi)).all(axis=1)
    hit = np.flatnonzero(inside)
    if not len(hit):
        hit = np.flatnonzero(((p >= lo) & (p <= hi)).all(axis=1))
    return int(cells[int(hit[0])].id) if len(hit) else None
