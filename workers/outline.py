"""Concave outlines (with holes) of planar point supports, by rasterising in the plane's 2D frame.

A support is rasterised at a cell size tied to its point spacing, cleaned (morphological closing,
small holes filled, diagonal-only contacts removed so that 4- and 8-connectivity agree), and the
boundary of each connected component is traced along the cell edges into rings: the outer ring
counter-clockwise, holes clockwise, both seen from the plane's normal side. Rings are then
simplified by Douglas-Peucker with a tolerance below one cell.

All functions are pure; 2D coordinates are ``(u, v)`` in the plane basis of :func:`plane_basis`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from shapely import Polygon
from shapely.geometry.polygon import orient

_EIGHT = np.ones((3, 3), dtype=bool)
_FOUR = ndimage.generate_binary_structure(2, 1)


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(u, v)`` (3,) spanning the plane of the unit ``normal`` (3,), ``u × v = normal``.

    For a near-vertical plane u is horizontal and v points up; for a near-horizontal one u is the
    x axis projected onto the plane.
    """
    nx, ny, nz = (float(c) for c in normal)
    if abs(nz) > 0.9:  # u: x axis minus its normal component
        u = np.array([1.0 - nx * nx, -nx * ny, -nx * nz])
    else:  # u: z × n, horizontal
        u = np.array([-ny, nx, 0.0])
    u /= math.sqrt(float(u @ u))
    v = np.array([ny * u[2] - nz * u[1], nz * u[0] - nx * u[2], nx * u[1] - ny * u[0]])  # n × u
    return u, v / math.sqrt(float(v @ v))


def to_plane(xyz: np.ndarray, origin: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(M, 3) points -> (M, 2) coordinates along ``u`` and ``v`` relative to ``origin`` (3,)."""
    rel = np.asarray(xyz, dtype=np.float64) - origin
    out = np.zeros((rel.shape[0], 2), order="F")  # column-major: fast per-axis reductions
    out[:, 0] = rel @ u
    out[:, 1] = rel @ v
    return out


def bounds(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis (2,) minimum and maximum of (M, 2) coordinates."""
    return (np.array([uv[:, 0].min(), uv[:, 1].min()]), np.array([uv[:, 0].max(), uv[:, 1].max()]))


def to_space(uv: np.ndarray, origin: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(K, 2) plane coordinates -> (K, 3) points ``origin + u·a + v·b`` (on the plane when origin is)."""
    uv = np.asarray(uv, dtype=np.float64)
    return origin + uv[:, :1] * u + uv[:, 1:2] * v


@dataclass(frozen=True)
class Grid:
    """A raster over a 2D support: cell (i, j) covers ``origin + [i, i+1) × [j, j+1) · cell``."""

    origin: np.ndarray  # (2,)
    cell: float
    shape: tuple[int, int]


def grid_for(uv: np.ndarray, cell: float, pad: int = 2) -> Grid:
    """The grid of cell size ``cell`` covering (M, 2) ``uv`` with ``pad`` empty cells on every side."""
    lo, hi = bounds(uv)
    lo, hi = lo - pad * cell, hi + pad * cell
    shape = np.floor((hi - lo) / cell).astype(np.int64) + 1
    return Grid(origin=lo, cell=float(cell), shape=(int(shape[0]), int(shape[1])))


def cell_index(uv: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """(M, 2) ``uv`` -> the (M,) row and column indices of their cells in ``grid``."""
    i = ((uv[:, 0] - grid.origin[0]) / grid.cell).astype(np.int64)
    j = ((uv[:, 1] - grid.origin[1]) / grid.cell).astype(np.int64)
    return i, j


def occupancy(i: np.ndarray, j: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A (H, W) bool mask with True at the cells ``(i, j)`` (M,)."""
    mask = np.zeros(shape, dtype=bool)
    mask[i, j] = True
    return mask


def label_components(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected components of a (H, W) bool mask: (H, W) int32 labels (0 = empty) and their count."""
    labels, count = ndimage.label(mask, structure=_EIGHT)
    return labels.astype(np.int32, copy=False), int(count)


def remove_pinches(mask: np.ndarray) -> np.ndarray:
    """Fill one cell of every 2×2 block occupied only on a diagonal, until none is left.

    Afterwards 4- and 8-connected components are the same and every boundary vertex has a single
    outgoing edge, so tracing is unambiguous. Returns a new (H, W) mask.
    """
    m = mask.copy()
    for _ in range(64):
        a, b, c, d = m[:-1, :-1], m[1:, 1:], m[:-1, 1:], m[1:, :-1]
        p1 = a & b & ~c & ~d
        p2 = c & d & ~a & ~b
        if not (p1.any() or p2.any()):
            break
        m[:-1, 1:] |= p1
        m[:-1, :-1] |= p2
    return m


def clean_mask(mask: np.ndarray, close_cells: int, max_hole_cells: int) -> np.ndarray:
    """Close gaps of up to ``2·close_cells`` cells, fill holes of at most ``max_hole_cells`` cells, and
    remove diagonal pinches. The (H, W) mask needs ``close_cells`` empty cells of padding on every side."""
    m = mask
    if close_cells > 0:
        m = ndimage.binary_closing(m, structure=_EIGHT, iterations=close_cells)
    holes, count = ndimage.label(~m, structure=_FOUR)
    if count > 1:
        sizes = np.bincount(holes.ravel())
        small = sizes <= max_hole_cells
        small[0] = False
        for edge in (holes[0], holes[-1], holes[:, 0], holes[:, -1]):
            small[edge] = False
        m = m | small[holes]
    return remove_pinches(m)


def trace_rings(mask: np.ndarray) -> list[np.ndarray]:
    """The boundary rings of a (H, W) pinch-free bool mask, as (K, 2) float arrays of cell-corner
    coordinates ``(i, j)``; the foreground is on the left of each ring, so outer rings are
    counter-clockwise and holes clockwise. Only corner vertices are kept. The mask's border cells
    must be empty."""
    m = mask
    h, w = m.shape
    width = w + 1
    i, j = np.nonzero(m)
    starts, ends = [], []
    # bottom edges (cell below empty): (i, j) -> (i+1, j)
    s = ~m[i, j - 1]
    starts.append(i[s] * width + j[s])
    ends.append((i[s] + 1) * width + j[s])
    # right edges: (i+1, j) -> (i+1, j+1)
    s = ~m[i + 1, j]
    starts.append((i[s] + 1) * width + j[s])
    ends.append((i[s] + 1) * width + j[s] + 1)
    # top edges: (i+1, j+1) -> (i, j+1)
    s = ~m[i, j + 1]
    starts.append((i[s] + 1) * width + j[s] + 1)
    ends.append(i[s] * width + j[s] + 1)
    # left edges: (i, j+1) -> (i, j)
    s = ~m[i - 1, j]
    starts.append(i[s] * width + j[s] + 1)
    ends.append(i[s] * width + j[s])
    start = np.concatenate(starts)
    end = np.concatenate(ends)
    if start.size == 0:
        return []
    order = np.argsort(start, kind="stable")
    start, end = start[order], end[order]
    nxt = np.searchsorted(start, end).tolist()  # position of the edge leaving each edge's end
    visited = bytearray(start.size)
    rings: list[np.ndarray] = []
    for first in range(start.size):
        if visited[first]:
            continue
        seq = []
        k = first
        while not visited[k]:
            visited[k] = 1
            seq.append(k)
            k = nxt[k]
        verts = start[np.asarray(seq)]
        pts = np.column_stack([verts // width, verts % width]).astype(np.float64)
        rings.append(_corners(pts))
    return rings


def _corners(ring: np.ndarray) -> np.ndarray:
    """Drop the vertices of a closed (K, 2) axis-aligned ring where the direction does not change."""
    closed = np.concatenate([ring[-1:], ring, ring[:1]])
    d_in = closed[1:-1] - closed[:-2]
    d_out = closed[2:] - closed[1:-1]
    turn = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    return ring[turn != 0]


def signed_area(ring: np.ndarray) -> float:
    """Shoelace area of a closed (K, 2) ring: positive when counter-clockwise."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]) + x[-1] * y[0] - x[0] * y[-1])


@dataclass(frozen=True)
class Outline:
    """One connected support: ``outer`` (K, 2) counter-clockwise, ``holes`` clockwise (H, 2) rings,
    ``area`` of the outer ring minus the holes, in the units of the uv coordinates."""

    outer: np.ndarray
    holes: list[np.ndarray]
    area: float


def mask_outlines(mask: np.ndarray, grid: Grid, simplify_tol: float) -> list[Outline]:
    """The outlines of the components of a cleaned, padded (H, W) mask in uv coordinates, largest first.

    Rings are simplified with Douglas-Peucker (topology preserved) at ``simplify_tol`` (uv units);
    holes whose simplified area vanishes are dropped.
    """
    rings = trace_rings(mask)
    outers = [r for r in rings if signed_area(r) > 0]
    holes = [r for r in rings if signed_area(r) < 0]
    scale = grid.cell
    polys: list[tuple[Polygon, list[np.ndarray]]] = [(Polygon(o), []) for o in outers]
    if len(polys) == 1:
        polys[0][1].extend(holes)
    elif holes:
        for hole in holes:
            # the hole's first edge has the foreground on its left: a point just left of it is inside
            a, b = hole[0], hole[1]
            d = (b - a) / np.linalg.norm(b - a)
            probe = (a + b) / 2 + 0.25 * np.array([-d[1], d[0]])
            for poly, hs in polys:
                if poly.contains(_point(probe)):
                    hs.append(hole)
                    break
    out: list[Outline] = []
    for poly, hs in polys:
        shell = np.asarray(poly.exterior.coords)[:-1]
        full = Polygon(grid.origin + shell * scale, [grid.origin + h * scale for h in hs])
        simple = full.simplify(simplify_tol, preserve_topology=True) if simplify_tol > 0 else full
        if not isinstance(simple, Polygon) or simple.is_empty or not simple.is_valid:
            simple = full
        simple = orient(simple, 1.0)
        outer = np.asarray(simple.exterior.coords)[:-1]
        inner = [np.asarray(r.coords)[:-1] for r in simple.interiors if Polygon(r).area > 0]
        out.append(Outline(outer=outer, holes=inner, area=float(simple.area)))
    out.sort(key=lambda o: -o.area)
    return out


def _point(xy: np.ndarray):
    from shapely import Point

    return Point(float(xy[0]), float(xy[1]))


def support_outline(uv: np.ndarray, cell: float, close_cells: int = 1, max_hole_area: float = 0.0,
                    simplify_tol: float | None = None) -> list[Outline]:
    """Outlines of the support of (M, 2) points ``uv``: rasterised at ``cell``, closed by ``close_cells``,
    holes up to ``max_hole_area`` (uv units²) filled, simplified at ``simplify_tol`` (default 0.7 cell).
    One :class:`Outline` per connected component, largest first; empty for no points."""
    if len(uv) == 0:
        return []
    grid = grid_for(uv, cell, pad=close_cells + 2)
    i, j = cell_index(uv, grid)
    mask = occupancy(i, j, grid.shape)
    max_hole_cells = int(max_hole_area / (cell * cell))
    mask = clean_mask(mask, close_cells, max_hole_cells)
    tol = 0.7 * cell if simplify_tol is None else simplify_tol
    return mask_outlines(mask, grid, tol)
