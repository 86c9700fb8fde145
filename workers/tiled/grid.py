"""The XY tile grid of a map and the spill of its points into tiles (core + margin), chunk by chunk.

A tile's *core* is a square cell of the grid (edge ``edge_m``, the last row and column holding the
map's far edge); its *margin* is the band of ``margin_m`` around the core. Every point lies in exactly
one core and in the margins of the tiles whose cores are within ``margin_m`` of it (at most 3 more).

Spill layout (one folder, three raw files per tile, rows in the order of the cloud)::

    t<k>.xyz   (M, 3) float32  the tile's core and margin points
    t<k>.idx   (M,)   int64    i for a core point with cloud index i, -1 - i for a margin point
    t<k>.rgb   (M, 3) uint8    their colours (when the map has colour)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class TileParams:
    """How a map is cut into tiles for the tiled build.

    tile_points: the most points a tile's core should hold on average. The map's XY bounds are cut
        into ``nx × ny`` equal cores, at least ``ceil(N / tile_points)`` and ``min_tiles`` of them, as
        near square as the bounds allow (unless ``tile_m``).
    min_tiles: the fewest tiles of a map whose cores can be ``min_edge_m`` wide (so that a map of one
        tile's points still spreads over a pool's workers; the tiling, and so the build, does not
        depend on how many workers there are).
    tile_m: the core edge in metres (None: from ``tile_points``); the last row and column hold the rest.
    margin_m: the band around a core whose points its tile also sees (planes near a border are found
        whole in the tile holding them; structures up to this size are seen whole for the small-object
        filter). At least the largest vehicle or street furniture (``PlaneParams.min_object_m2``).
    min_edge_m: the smallest core edge chosen from ``tile_points`` (a core is much larger than its margin).
    chunk_points: rows read at once while spilling and while writing labels.
    touch_m: two parts of a plane from neighbouring tiles are one plane when their supports come within
        this distance (they meet at the border they were cut at) and their planes agree.
    """

    tile_points: int = 2_000_000
    min_tiles: int = 4
    tile_m: float | None = None
    margin_m: float = 6.0
    min_edge_m: float = 30.0
    chunk_points: int = 1_000_000
    touch_m: float = 0.25


@dataclass(frozen=True)
class Grid:
    """Tiles ``k = iy * nx + ix`` with cores ``[x0 + ix·edge_x, x0 + (ix+1)·edge_x) × [y0 + iy·edge_y, ...)``."""

    x0: float
    y0: float
    edge_x: float
    edge_y: float
    nx: int
    ny: int
    margin: float

    @property
    def tiles(self) -> int:
        return self.nx * self.ny

    def core(self, k: int) -> tuple[float, float, float, float]:
        """(x_lo, y_lo, x_hi, y_hi) of tile k's core (the last column/row extends to infinity)."""
        ix, iy = k % self.nx, k // self.nx
        x_hi = math.inf if ix == self.nx - 1 else self.x0 + (ix + 1) * self.edge_x
        y_hi = math.inf if iy == self.ny - 1 else self.y0 + (iy + 1) * self.edge_y
        x_lo = -math.inf if ix == 0 else self.x0 + ix * self.edge_x
        y_lo = -math.inf if iy == 0 else self.y0 + iy * self.edge_y
        return x_lo, y_lo, x_hi, y_hi

    def view(self, k: int) -> tuple[float, float, float, float]:
        """(x_lo, y_lo, x_hi, y_hi) where tile k's view (core + margin) cuts the map (±inf: the map ends)."""
        x_lo, y_lo, x_hi, y_hi = self.core(k)
        m = self.margin
        return x_lo - m, y_lo - m, x_hi + m, y_hi + m

    def neighbours(self, k: int) -> list[int]:
        """Tiles whose cores touch tile k's (8-neighbourhood), ascending."""
        ix, iy = k % self.nx, k // self.nx
        return sorted(j * self.nx + i for j in range(max(0, iy - 1), min(self.ny, iy + 2))
                      for i in range(max(0, ix - 1), min(self.nx, ix + 2)) if (i, j) != (ix, iy))

    def cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ix, iy) int64 of the cores holding points (x, y)."""
        ix = np.clip(np.floor((x - self.x0) / self.edge_x), 0, self.nx - 1).astype(np.int64)
        iy = np.clip(np.floor((y - self.y0) / self.edge_y), 0, self.ny - 1).astype(np.int64)
        return ix, iy


def _split(wx: float, wy: float, want: int, min_edge: float) -> tuple[int, int]:
    """(nx, ny): at least ``want`` equal cores over wx × wy, as near square as they come, none
    narrower than ``min_edge`` (fewer cores if the bounds cannot hold ``want`` of them)."""
    nx_max, ny_max = max(1, math.floor(wx / min_edge)), max(1, math.floor(wy / min_edge))
    edge = math.sqrt(wx * wy / want)
    nx = min(nx_max, max(1, round(wx / edge)))
    ny = min(ny_max, max(1, round(wy / edge)))
    while nx * ny < want and (nx < nx_max or ny < ny_max):
        # one more row or column across the longer of the cores' sides
        if (wx / nx >= wy / ny and nx < nx_max) or ny >= ny_max:
            nx += 1
        else:
            ny += 1
    return nx, ny


def make_grid(bounds_min: tuple[float, ...], bounds_max: tuple[float, ...], points: int, params: TileParams) -> Grid:
    """The grid of a map with these XY bounds and ``points`` points (see :class:`TileParams`)."""
    x0, y0 = float(bounds_min[0]), float(bounds_min[1])
    wx = max(float(bounds_max[0]) - x0, 1e-6)
    wy = max(float(bounds_max[1]) - y0, 1e-6)
    if params.tile_m is not None:
        edge = float(params.tile_m)
        return Grid(x0, y0, edge, edge, max(1, math.ceil(wx / edge)), max(1, math.ceil(wy / edge)),
                    float(params.margin_m))
    want = max(math.ceil(points / max(params.tile_points, 1)), params.min_tiles, 1)
    nx, ny = _split(wx, wy, want, params.min_edge_m)
    return Grid(x0, y0, wx / nx, wy / ny, nx, ny, float(params.margin_m))


def _header(f) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran order, dtype) of the ``.npy`` file open at its start; leaves it at the data."""
    major, _minor = np.lib.format.read_magic(f)
    if major == 1:
        return np.lib.format.read_array_header_1_0(f)
    return np.lib.format.read_array_header_2_0(f)


def npy_rows(path: Path, chunk: int) -> Iterator[tuple[int, np.ndarray]]:
    """``(start, rows)`` of a 2-D ``.npy`` file read ``chunk`` rows at a time with plain reads (no mmap:
    only one chunk is ever resident)."""
    with open(path, "rb") as f:
        shape, fortran, dtype = _header(f)
        if fortran:
            raise ValueError(f"{path} is in Fortran order")
        width = int(np.prod(shape[1:])) if len(shape) > 1 else 1
        n = int(shape[0])
        start = 0
        while start < n:
            k = min(chunk, n - start)
            rows = np.fromfile(f, dtype=dtype, count=k * width).reshape((k, *shape[1:]))
            yield start, rows
            start += k


def spill(xyz_path: Path, rgb_path: Path | None, grid: Grid, out: Path, chunk: int,
          progress: Callable[[float], None] | None = None) -> np.ndarray:
    """Write every point into its tiles' spill files under ``out`` (layout: module doc), reading the
    cloud ``chunk`` rows at a time. Returns (T,) int64 core points per tile."""
    out.mkdir(parents=True, exist_ok=True)
    for k in range(grid.tiles):
        for ext in ("xyz", "idx") + (("rgb",) if rgb_path is not None else ()):
            (out / f"t{k}.{ext}").write_bytes(b"")
    rgb_iter = npy_rows(rgb_path, chunk) if rgb_path is not None else None
    cores = np.zeros(grid.tiles, dtype=np.int64)
    n_total = None
    for start, xyz in npy_rows(xyz_path, chunk):
        rgb = next(rgb_iter)[1] if rgb_iter is not None else None
        if n_total is None:
            with open(xyz_path, "rb") as f:
                n_total = int(_header(f)[0][0])
        x, y = xyz[:, 0].astype(np.float64), xyz[:, 1].astype(np.float64)
        ix, iy = grid.cell(x, y)
        rows = np.arange(len(xyz), dtype=np.int64)
        tile_parts, row_parts, core_parts = [ix + iy * grid.nx], [rows], [np.ones(len(xyz), bool)]
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                jx, jy = ix + dx, iy + dy
                ok = (jx >= 0) & (jx < grid.nx) & (jy >= 0) & (jy < grid.ny)
                # within the margin of the neighbour's core along each axis that moved
                if dx:
                    edge_x = grid.x0 + (ix + (dx > 0)) * grid.edge_x
                    ok &= np.abs(x - edge_x) <= grid.margin
                if dy:
                    edge_y = grid.y0 + (iy + (dy > 0)) * grid.edge_y
                    ok &= np.abs(y - edge_y) <= grid.margin
                sel = np.flatnonzero(ok)
                tile_parts.append(jx[sel] + jy[sel] * grid.nx)
                row_parts.append(sel)
                core_parts.append(np.zeros(sel.size, bool))
        tile = np.concatenate(tile_parts)
        row = np.concatenate(row_parts)
        core = np.concatenate(core_parts)
        order = np.lexsort((row, tile))
        tile, row, core = tile[order], row[order], core[order]
        bounds = np.searchsorted(tile, np.arange(grid.tiles + 1))
        cores += np.bincount(tile[core], minlength=grid.tiles)
        for k in np.flatnonzero(np.diff(bounds)).tolist():
            sel = row[bounds[k]:bounds[k + 1]]
            gidx = sel + start
            signed = np.where(core[bounds[k]:bounds[k + 1]], gidx, -1 - gidx).astype(np.int64)
            with open(out / f"t{k}.xyz", "ab") as f:
                f.write(np.ascontiguousarray(xyz[sel], dtype=np.float32).tobytes())
            with open(out / f"t{k}.idx", "ab") as f:
                f.write(signed.tobytes())
            if rgb is not None:
                with open(out / f"t{k}.rgb", "ab") as f:
                    f.write(np.ascontiguousarray(rgb[sel], dtype=np.uint8).tobytes())
        if progress is not None and n_total:
            progress((start + len(xyz)) / n_total)
    return cores


def read_tile(spill_dir: Path, k: int, with_rgb: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(xyz (M, 3) float32, signed idx (M,) int64, rgb (M, 3) uint8 or None) of tile k's spill."""
    xyz = np.fromfile(spill_dir / f"t{k}.xyz", dtype=np.float32).reshape(-1, 3)
    idx = np.fromfile(spill_dir / f"t{k}.idx", dtype=np.int64)
    rgb = np.fromfile(spill_dir / f"t{k}.rgb", dtype=np.uint8).reshape(-1, 3) if with_rgb else None
    return xyz, idx, rgb
