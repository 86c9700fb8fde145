"""The cells layer: ``/cells/{id}``, one wireframe box per cell coloured by kind; ``/graph``, the
neighbour graph between the centres of neighbour cells; ``/selected/box``, the selected cell."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import viser

from server.cli.inspector.style import (
    CELL_THICKNESS,
    DIM_COLOR,
    GRAPH_COLOR,
    KIND_COLORS,
    NEIGHBOR_COLOR,
    SELECTED_COLOR,
)
from workers.navcells import Cell


def box_edges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(12, 2, 3) float32: the edges of the axis-aligned box [lo, hi], as segments."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    corner = np.array([[(hi if (k >> a) & 1 else lo)[a] for a in range(3)] for k in range(8)])
    pairs = [(k, k | (1 << a)) for k in range(8) for a in range(3) if not (k >> a) & 1]
    return np.array([[corner[i], corner[j]] for i, j in pairs], dtype=np.float32)


def uniform(segments: np.ndarray, color: tuple[int, int, int]) -> np.ndarray:
    """(N, 2, 3) uint8: one colour for every end of ``segments`` (N, 2, 3)."""
    return np.broadcast_to(np.array(color, dtype=np.uint8), np.shape(segments)).copy()


class CellLayer:
    """The cell boxes (``boxes``: id → node), the neighbour graph (``graph``) over the cells in ``shown``,
    and the selected cell's translucent box (``selection``, hidden until a cell is placed in it).

    cells: the map's cells; kinds, lo, hi: each one's kind and (N, 3) corners.
    """

    def __init__(self, scene: viser.SceneApi, cells: Sequence[Cell], kinds: list[str], lo: np.ndarray,
                 hi: np.ndarray, *, shown: set[int], graph_visible: bool):
        self.cells = cells
        self.kinds = kinds
        self.centre = 0.5 * (lo + hi)
        self.boxes: dict[int, viser.LineSegmentsHandle] = {}
        for c in cells:
            edges = box_edges(c.min, c.max)
            self.boxes[c.id] = scene.add_line_segments(
                f"/cells/{c.id}", edges, uniform(edges, self.kind_color(c.id)), thickness=CELL_THICKNESS[0],
                thickness_units="screen")
        seg = self._graph_segments(shown)
        self.graph = scene.add_line_segments("/graph", seg, uniform(seg, GRAPH_COLOR), thickness=2.0,
                                             thickness_units="screen", visible=graph_visible)
        self.selection = scene.add_box("/selected/box", color=SELECTED_COLOR, dimensions=(1.0, 1.0, 1.0),
                                       opacity=0.3, visible=False, cast_shadow=False, receive_shadow=False)

    def kind_color(self, cell: int) -> tuple[int, int, int]:
        return KIND_COLORS.get(self.kinds[cell], DIM_COLOR)

    def color_of(self, cell: int) -> tuple[int, int, int]:
        """The colour cell ``cell``'s box is drawn in."""
        r, g, b = (int(v) for v in self.boxes[cell].colors[0, 0])
        return r, g, b

    def _paint(self, cell: int, color: tuple[int, int, int], thickness: float) -> None:
        box = self.boxes[cell]
        box.colors = uniform(box.points, color)
        box.thickness = thickness

    def highlight(self, previous: int | None, cell: int) -> None:
        """Draw ``cell`` in the selection colour and its neighbours in theirs, and ``previous`` (the cell
        selected before, or None) and its neighbours back in their kinds' colours."""
        if previous is not None:
            for i in (previous, *self.cells[previous].neighbors):
                self._paint(i, self.kind_color(i), CELL_THICKNESS[0])
        for j in self.cells[cell].neighbors:
            self._paint(j, NEIGHBOR_COLOR, CELL_THICKNESS[1])
        self._paint(cell, SELECTED_COLOR, CELL_THICKNESS[2])

    def highlighted(self) -> dict[str, set[int]]:
        """Cell ids whose boxes are drawn in the selection colour and in the neighbour colour."""
        out: dict[str, set[int]] = {"selected": set(), "neighbors": set()}
        for i in self.boxes:
            color = self.color_of(i)
            if color == SELECTED_COLOR:
                out["selected"].add(i)
            elif color == NEIGHBOR_COLOR:
                out["neighbors"].add(i)
        return out

    def place_selection(self, cell: int, visible: bool) -> None:
        """Fit the selection box to ``cell``."""
        c = self.cells[cell]
        centre, size = 0.5 * (c.min + c.max), c.max - c.min
        self.selection.position = (float(centre[0]), float(centre[1]), float(centre[2]))
        self.selection.dimensions = (float(size[0]), float(size[1]), float(size[2]))
        self.selection.visible = visible

    def neighbor_pairs(self, shown: set[int]) -> np.ndarray:
        """(E, 2) int: each neighbour pair (i < j) of the cells in ``shown``, ascending."""
        pairs = [(c.id, j) for c in self.cells if c.id in shown for j in c.neighbors if j > c.id and j in shown]
        return np.array(pairs, dtype=np.int64).reshape(-1, 2)

    def _graph_segments(self, shown: set[int]) -> np.ndarray:
        pairs = self.neighbor_pairs(shown)
        return np.stack([self.centre[pairs[:, 0]], self.centre[pairs[:, 1]]], axis=1).astype(
            np.float32).reshape(-1, 2, 3)

    def show(self, shown: set[int]) -> None:
        """Show the boxes of the cells in ``shown`` only, and the graph's edges between them."""
        for i, b in self.boxes.items():
            if b.visible != (i in shown):
                b.visible = i in shown
        seg = self._graph_segments(shown)
        self.graph.points = seg
        self.graph.colors = uniform(seg, GRAPH_COLOR)
