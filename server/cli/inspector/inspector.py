"""The :class:`Inspector`: one map directory's layers on a viser server, and the state and actions
its GUI controls (and scripts) drive."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import viser

from schemas.errors import InputError
from server.cli.inspector.cells import CellLayer
from server.cli.inspector.cloud import MAX_POINTS, CloudLayer
from server.cli.inspector.controls import Controls
from server.cli.inspector.maps import load_map, scene_bounds
from server.cli.inspector.meshes import MeshLayer
from server.cli.inspector.pvs import PvsLayer
from server.cli.inspector.style import COLOR_MODES, L_FLOOR, OUTSIDE_MODES
from workers.lod import LEVELS, quantize
from workers.navcells import KINDS, locate
from workers.navmap import NavMap
from workers.pipeline import load_cloud


class _Of:
    """A read-only attribute of one of the inspector's parts, under the name scripts know it by:
    ``cell_boxes = _Of("cells", "boxes")`` reads ``insp.cells.boxes``."""

    def __init__(self, part: str, name: str):
        self.part, self.name = part, name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        return self if obj is None else getattr(getattr(obj, self.part), self.name)


def _check(value: str, choices: tuple[str, ...], what: str, code: str) -> None:
    """InputError ``code`` naming the choices unless ``value`` is one of them."""
    if value not in choices:
        raise InputError(f"unknown {what} {value!r}: use one of {', '.join(choices)}", code=code)


T = TypeVar("T")


def _assign(handle: viser.GuiInputHandle[T], value: T) -> None:
    """Set a GUI control's value; its handlers run as when a browser moves it."""
    handle.value = value  # type: ignore[misc]  # viser's value setter is not adjacent to its getter: mypy sees it read-only


def _sync(handle: Any, value: Any) -> None:
    """Move a GUI control to ``value`` unless it is there already (moving it calls its handler)."""
    if handle.value != value:
        handle.value = value


class Inspector:
    """The scene and GUI of one map directory on a viser server (no I/O after ``__init__``).

    map_dir: a directory :func:`~server.cli.inspector.maps.resolve_map_dir` accepts. server: a running
    ``viser.ViserServer`` (the inspector adds to its scene and GUI; stopping it is the caller's
    business). max_points: the point cloud layer's budget.

    State a script may read: ``selected`` (cell id or None), ``lod`` (meshes layer LOD),
    ``thresholds`` ((fine_l, medium_l) in 1/m), ``cell_boxes``, ``mesh_nodes``, ``pvs_nodes``,
    ``rest_node``, ``pvs_l`` (L_max over the selected cell of each of its PVS triangles, 1/m),
    ``graph_node``, ``info`` (the text panel), and the GUI handles ``gui_*``.
    The parts: ``cloud``, ``cells``, ``mesh_layer``, ``pvs`` (the scene's layers) and ``gui`` (the controls).
    """

    cloud_node = _Of("cloud", "node")
    cloud_points = _Of("cloud", "points")
    cell_boxes = _Of("cells", "boxes")
    graph_node = _Of("cells", "graph")
    box_node = _Of("cells", "selection")
    mesh_nodes = _Of("mesh_layer", "nodes")
    pvs_nodes = _Of("pvs", "nodes")
    rest_node = _Of("pvs", "rest")
    pvs_l = _Of("pvs", "l")
    info = _Of("gui", "info")
    gui_cell = _Of("gui", "cell")
    gui_prev = _Of("gui", "prev")
    gui_next = _Of("gui", "next")
    gui_point = _Of("gui", "point")
    gui_locate = _Of("gui", "locate")
    gui_kinds = _Of("gui", "kinds")
    gui_lod = _Of("gui", "lod")
    gui_color = _Of("gui", "color")
    gui_fine_l = _Of("gui", "fine_l")
    gui_medium_l = _Of("gui", "medium_l")
    gui_layers = _Of("gui", "layers")
    gui_outside = _Of("gui", "outside")

    def __init__(self, map_dir: Path, server: viser.ViserServer, *, max_points: int = MAX_POINTS):
        self.map_dir = Path(map_dir)
        self.server = server
        self._lock = threading.RLock()
        self.map = load_map(self.map_dir)
        self.selected: int | None = None
        self.lod = "fine"
        self.thresholds = self.map.lod_params.thresholds
        self.color_mode = COLOR_MODES[0]
        self.outside = OUTSIDE_MODES[0]
        self.kind_on = {k: True for k in KINDS}
        self.layer_on = {"cloud": True, "meshes": False, "cells": True, "graph": False, "selected": True,
                         "pvs": True}
        self.status = ""
        self._updating = False

        xyz, rgb, _meta = load_cloud(self.map_dir)
        self.bounds = scene_bounds(self.map.lo, self.map.hi, xyz)
        scene = server.scene
        scene.set_up_direction("+z")
        self.cloud = CloudLayer(scene, xyz, rgb, self.bounds, max_points)
        self.cells = CellLayer(scene, self.nav.cells, self.map.kinds, self.map.lo, self.map.hi,
                               shown=self.visible_cells(), graph_visible=self.layer_on["graph"])
        self.mesh_layer = MeshLayer(scene, self.map.meshes)
        self.pvs = PvsLayer(scene, self.nav.tri, self.map.lod_params, self.map.l_top)
        self.gui = Controls(server.gui, self)
        self.gui.bind(self)
        self._show_meshes()
        self._set_initial_camera()
        if self.nav.cells:
            self.show_cell(0)
        else:
            self._refresh_info()

    @property
    def nav(self) -> NavMap:
        """The map's cells, PVS and per-cell LOD."""
        return self.map.nav

    def _set_initial_camera(self) -> None:
        """New clients (and "Reset View") look at the map's centre from the south-west, above."""
        lo, hi = self.bounds
        centre = 0.5 * (lo + hi)
        ext = float(np.linalg.norm(hi - lo))
        self.server.initial_camera.look_at = centre
        self.server.initial_camera.position = centre + ext * np.array([-0.45, -0.55, 0.5])

    # -- selection -------------------------------------------------------------------------------

    def select(self, cell: int) -> None:
        """Select cell ``cell`` (as moving the cell slider does)."""
        if not 0 <= int(cell) < len(self.nav.cells):
            raise InputError(f"no cell {cell}: the map has cells 0 to {len(self.nav.cells) - 1}",
                             code="cell_not_found")
        if int(self.gui.cell.value) == int(cell):
            self.show_cell(int(cell))
        else:
            _assign(self.gui.cell, int(cell))  # calls show_cell

    def step(self, delta: int) -> int | None:
        """Select the next (``delta`` > 0) or previous cell of a shown kind, cyclically; returns its id."""
        with self._lock:
            n = len(self.nav.cells)
            if not n:
                return None
            start = self.selected if self.selected is not None else (-1 if delta > 0 else 0)
            for k in range(1, n + 1):
                i = (start + k * (1 if delta > 0 else -1)) % n
                if self.kind_on.get(self.map.kinds[i], True):
                    self.select(i)
                    return i
            return self.selected

    def locate(self, xyz) -> int | None:
        """Select the cell holding point ``xyz`` (3,), else the nearest cell; returns its id."""
        with self._lock:
            p = np.asarray(xyz, dtype=np.float64).reshape(3)
            if not len(self.nav.cells) or not np.isfinite(p).all():
                self.status = "locate: give a finite point x, y, z"
                self._refresh_info()
                return None
            hit = locate(self.nav.cells, p)
            label = f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"
            if hit is None:
                gap = np.linalg.norm(np.maximum(np.maximum(self.map.lo - p, p - self.map.hi), 0.0), axis=1)
                hit = int(np.argmin(gap))
                self.status = f"{label} is in no cell; the nearest, cell {hit}, is {gap[hit]:.2f} m away"
            else:
                self.status = f"{label} is in cell {hit}"
            self.select(hit)
            return hit

    def show_cell(self, cell: int) -> None:
        """Show ``cell`` as the selected one: its box, neighbours, PVS and LOD (what the cell slider does;
        scripts call :meth:`select`, which also moves the slider)."""
        with self._lock:
            if not 0 <= cell < len(self.nav.cells):
                return
            previous = self.selected
            self.selected = cell
            self.cells.highlight(previous, cell)
            self.cells.place_selection(cell, self.layer_on["selected"])
            self.pvs.show(self.nav.cells[cell], self.nav.pvs(cell), self.layer_on["pvs"], self.outside)
            self._recolor_meshes()
            self._refresh_info()

    def box_color(self, cell: int) -> tuple[int, int, int]:
        """The colour cell ``cell``'s box is drawn in."""
        return self.cells.color_of(cell)

    def highlighted(self) -> dict[str, set[int]]:
        """Cell ids whose boxes are drawn in the selection colour and in the neighbour colour."""
        return self.cells.highlighted()

    def neighbor_pairs(self) -> np.ndarray:
        """(E, 2) int: each neighbour pair (i < j) of cells whose boxes are shown, ascending."""
        return self.cells.neighbor_pairs(self.visible_cells())

    def pvs_shown(self) -> np.ndarray:
        """(P, 3, 3) float32 triangles of the PVS meshes now in the scene, bin by bin."""
        return self.pvs.triangles()

    # -- meshes and LOD --------------------------------------------------------------------------

    def set_lod(self, lod: str) -> None:
        """Show the meshes layer at ``lod`` (one of workers.lod.LEVELS)."""
        _check(lod, LEVELS, "LOD", "invalid_lod")
        with self._lock:
            self.lod = lod
            _sync(self.gui.lod, lod)
            self._show_meshes()

    def _show_meshes(self) -> None:
        self.mesh_layer.ensure(self.lod)
        self._recolor_meshes()

    def cell_feature_lods(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(feature ids, L_max 1/m, level index) of the features the selected cell sees, at the GUI's thresholds."""
        if self.selected is None:
            return np.zeros(0, np.int32), np.zeros(0, np.float32), np.zeros(0, np.uint8)
        feats, lmax, _stored = self.nav.lod(self.selected)
        return feats, lmax, quantize(lmax, self.thresholds)

    def level_counts(self) -> dict[str, int]:
        """Features the selected cell sees per LOD at the GUI's thresholds."""
        _f, _l, levels = self.cell_feature_lods()
        return {name: int((levels == i).sum()) for i, name in enumerate(LEVELS)}

    def _recolor_meshes(self) -> None:
        level_of: dict[int, str] | None = None
        if self.color_mode == "LOD in cell" and self.selected is not None:
            feats, _l, levels = self.cell_feature_lods()
            level_of = {int(f): LEVELS[int(x)] for f, x in zip(feats, levels, strict=True)}
        self.mesh_layer.paint(self.lod, self.layer_on["meshes"], level_of, self.outside)

    def set_color_mode(self, mode: str) -> None:
        """Colour the meshes layer by ``feature`` or by ``LOD in cell``."""
        _check(mode, COLOR_MODES, "colour mode", "invalid_color_mode")
        with self._lock:
            self.color_mode = mode
            _sync(self.gui.color, mode)
            self._recolor_meshes()

    def set_thresholds(self, fine_l: float, medium_l: float) -> None:
        """LOD thresholds in 1/m (0 < medium_l <= fine_l): recolours the selected cell's features."""
        quantize(np.zeros(0), (float(fine_l), float(medium_l)))  # validates
        with self._lock:
            self._updating = True
            try:
                _assign(self.gui.fine_l, float(fine_l))
                _assign(self.gui.medium_l, float(medium_l))
            finally:
                self._updating = False
            self._apply_thresholds()

    def on_threshold(self, moved: str) -> None:
        """The ``fine`` or ``medium`` threshold slider moved: keep 0 < medium <= fine (the other slider
        follows the one moved) and colour the meshes by LOD."""
        if self._updating:
            return
        with self._lock:
            fine, medium = float(self.gui.fine_l.value), float(self.gui.medium_l.value)
            if medium > fine:
                self._updating = True
                try:
                    if moved == "fine":
                        _assign(self.gui.medium_l, fine)
                    else:
                        _assign(self.gui.fine_l, medium)
                finally:
                    self._updating = False
            if self.color_mode != "LOD in cell":
                self.color_mode = "LOD in cell"
                _assign(self.gui.color, "LOD in cell")
            self._apply_thresholds()

    def _apply_thresholds(self) -> None:
        self.thresholds = (float(self.gui.fine_l.value), float(self.gui.medium_l.value))
        self._recolor_meshes()
        self._refresh_info()

    # -- filters and layers ----------------------------------------------------------------------

    def visible_cells(self) -> set[int]:
        """Ids of the cells whose boxes are shown (cells layer on and kind not filtered out)."""
        if not self.layer_on["cells"]:
            return set()
        return {i for i, k in enumerate(self.map.kinds) if self.kind_on.get(k, True)}

    def set_kind(self, kind: str, on: bool) -> None:
        """Show or hide the cells of ``kind`` (and their edges in the neighbour graph)."""
        _check(kind, KINDS, "cell kind", "invalid_kind")
        with self._lock:
            self.kind_on[kind] = bool(on)
            _sync(self.gui.kinds[kind], bool(on))
            self.cells.show(self.visible_cells())

    def set_layer(self, layer: str, on: bool) -> None:
        """Toggle a layer: cloud, meshes, cells, graph, selected (the cell's box), pvs."""
        _check(layer, tuple(self.layer_on), "layer", "invalid_layer")
        with self._lock:
            self.layer_on[layer] = bool(on)
            _sync(self.gui.layers[layer], bool(on))
            if layer == "cloud":
                self.cloud.node.visible = bool(on)
            elif layer == "meshes":
                self._show_meshes()
            elif layer == "cells":
                self.cells.show(self.visible_cells())
            elif layer == "graph":
                self.cells.graph.visible = bool(on)
            elif layer == "selected":
                self.cells.selection.visible = bool(on) and self.selected is not None
            else:
                self.pvs.set_visible(self.layer_on["pvs"], self.outside)

    def set_outside(self, mode: str) -> None:
        """Dim or hide what the selected cell cannot see (fine triangles; features in LOD colour mode)."""
        _check(mode, OUTSIDE_MODES, "mode", "invalid_mode")
        with self._lock:
            self.outside = mode
            _sync(self.gui.outside, mode)
            self.pvs.set_visible(self.layer_on["pvs"], self.outside)
            self._recolor_meshes()

    # -- text panel ------------------------------------------------------------------------------

    def info_text(self) -> str:
        """The text panel's Markdown: the selected cell's id, kind, box, neighbours, PVS and LOD counts."""
        lines = [f"**{self.map_dir.name}**: {len(self.nav.cells)} cells, {len(self.nav.tri)} fine triangles, "
                 f"{self.cloud.points} points shown"]
        if self.selected is None:
            lines.append("no cell selected (the map has no cells)")
        else:
            c = self.nav.cells[self.selected]
            lo = ", ".join(f"{v:.2f}" for v in c.min)
            hi = ", ".join(f"{v:.2f}" for v in c.max)
            size = " × ".join(f"{v:.2f}" for v in (c.max - c.min))
            nb = ", ".join(str(j) for j in c.neighbors) or "none"
            counts = self.level_counts()
            feats = len(self.cell_feature_lods()[0])
            lines += [
                f"**cell {c.id}** · kind {c.kind}",
                f"box min ({lo}) max ({hi}) m, size {size} m",
                f"neighbours ({len(c.neighbors)}): {nb}",
                f"PVS: {int(len(self.nav.pvs(c.id)))} triangles of {feats} features",
                f"LOD at fine_l {self.thresholds[0]:g}, medium_l {self.thresholds[1]:g} /m: "
                + " · ".join(f"{k} {v}" for k, v in counts.items()),
                f"PVS colour: log L from {L_FLOOR:g} to {self.map.l_top:g} /m (dark blue → yellow)",
            ]
        if self.status:
            lines.append(f"_{self.status}_")
        return "\n\n".join(lines)

    def _refresh_info(self) -> None:
        self.gui.info.content = self.info_text()
