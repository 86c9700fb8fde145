"""How the inspector's scene looks: the colours of cells, LODs and features, the L colour scale of a
cell's PVS, line widths, and the colour and outside-the-PVS modes."""

from __future__ import annotations

import colorsys

import numpy as np

#: bins of log10 L for the PVS colours
L_BINS = 16
#: the low end of the L colour scale, 1/m (a surface seen head-on from 1 km); the top is 1 / d_min_m
L_FLOOR = 1e-3

KIND_COLORS: dict[str, tuple[int, int, int]] = {"ground": (60, 180, 75), "aerial": (70, 130, 230)}
LEVEL_COLORS: dict[str, tuple[int, int, int]] = {"fine": (220, 50, 47), "medium": (240, 170, 30),
                                                 "coarse": (60, 110, 220)}
SELECTED_COLOR = (255, 230, 0)
NEIGHBOR_COLOR = (255, 255, 255)
GRAPH_COLOR = (200, 120, 255)
DIM_COLOR = (150, 150, 150)
DIM_OPACITY = 0.2
#: line width (pixels) of the cell boxes: other cells, the selected cell's neighbours, the selected cell
CELL_THICKNESS = (1.0, 2.0, 3.5)
#: mesh colour modes of the meshes layer
COLOR_MODES = ("feature", "LOD in cell")
#: what happens to the triangles (and, in ``LOD in cell`` mode, the features) the selected cell cannot see
OUTSIDE_MODES = ("dimmed", "hidden")
# viridis, sampled at 0, 0.25, 0.5, 0.75, 1
_RAMP = np.array([(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)], dtype=np.float64)


def ramp(t: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of ``t`` (N,) in [0, 1] (clipped) on a perceptual ramp (viridis)."""
    x = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(x.astype(np.int64), len(_RAMP) - 2)
    f = (x - i)[:, None]
    return np.round(_RAMP[i] * (1 - f) + _RAMP[i + 1] * f).astype(np.uint8)


def feature_color(feature: int) -> tuple[int, int, int]:
    """A stable colour per feature id: planes spread around the hue circle, residual pieces grey-brown."""
    if feature < 0:
        v = 0.45 + 0.25 * ((-feature * 0.6180339887) % 1.0)
        r, g, b = colorsys.hsv_to_rgb(0.08, 0.25, v)
    else:
        r, g, b = colorsys.hsv_to_rgb((feature * 0.6180339887) % 1.0, 0.65, 0.92)
    return int(round(255 * r)), int(round(255 * g)), int(round(255 * b))


def l_bins(values: np.ndarray, top: float, bins: int = L_BINS, floor: float = L_FLOOR) -> np.ndarray:
    """Bin (N,) int of each L value (1/m) on a log scale from ``floor`` (bin 0, and below) to ``top``."""
    lv = np.asarray(values, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.log10(np.maximum(lv, floor)) - np.log10(floor)) / (np.log10(top) - np.log10(floor))
    t = np.nan_to_num(t, nan=0.0, posinf=1.0)
    return np.clip((t * bins).astype(np.int64), 0, bins - 1)


def bin_colors(bins: int = L_BINS) -> np.ndarray:
    """(bins, 3) uint8 colour of each L bin."""
    return ramp((np.arange(bins) + 0.5) / bins)
