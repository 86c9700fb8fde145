"""``navtiles inspect``: a built map's layers in a viser scene, for analysts who work from Python.

:class:`Inspector` puts one map directory (the layout of workers/pipeline.py and workers/navmap.py)
into a ``viser.ViserServer``: the point cloud, the planar meshes at one LOD, the navigation cells
and their neighbour graph, and for the selected cell its PVS coloured by L(φ,d) = cos φ / d
(:func:`workers.lod.l_max` over the cell) with the per-feature LOD at adjustable thresholds. Every
GUI control calls a method of the class, so scripts and tests drive it without a browser: assign a
handle's ``value`` (``insp.gui_cell.value = 7``) or call the methods (:meth:`Inspector.select`,
:meth:`Inspector.locate`, ...). Scene node names::

    /cloud                    the point cloud (at most ``max_points``, seeded subsample)
    /meshes/{lod}/{feature}   one mesh per feature at that LOD (created when the LOD is first shown)
    /cells/{id}               one wireframe box (its 12 edges) per cell, coloured by kind
    /graph                    the neighbour graph: a segment between the centres of each neighbour pair
    /selected/box             the selected cell, a translucent box
    /selected/pvs/{bin}       its PVS triangles, one mesh per bin of log10 L
    /selected/rest            the other fine triangles, dimmed (or hidden)

Coordinates are map-local metres, z up, as in the map directory.
"""

from __future__ import annotations

import colorsys
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from schemas.errors import ConflictError, InputError, NotFoundError
from workers.lod import LEVELS, LodParams, l_max, quantize
from workers.navcells import KINDS, locate
from workers.navmap import has_nav, load_nav
from workers.pipeline import load_cloud, load_meshes

#: the point cloud layer holds at most this many points (a seeded uniform subsample)
MAX_POINTS = 500_000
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


def resolve_map_dir(target: str | Path, maps_dir: Path) -> Path:
    """The map directory ``target`` names, checked to hold a built map with navigation cells.

    target: a directory (what ``navtiles build INPUT --out DIR`` wrote, or a server's map directory),
    else a map id looked up as ``maps_dir / target``. Raises NotFoundError ``map_not_found`` when it is
    neither, InputError ``not_a_map`` when the directory holds no built map, ConflictError
    ``cells_not_built`` when the map has no navigation cells.
    """
    path = Path(target)
    if path.is_dir():
        map_dir = path
    elif "/" not in str(target) and str(target) not in ("", ".", "..") and (maps_dir / str(target)).is_dir():
        map_dir = maps_dir / str(target)
    else:
        raise NotFoundError(
            f"{target} is neither a map directory nor a map id under {maps_dir}: give the --out directory "
            f"of `navtiles build`, or a map id with --data-dir pointing at the server's data directory",
            code="map_not_found", details={"target": str(target), "maps_dir": str(maps_dir)})
    missing = [rel for rel in ("cloud/meta.json", "meshes/meshes.npz") if not (map_dir / rel).is_file()]
    if missing:
        raise InputError(
            f"{map_dir} is not a built map (no {' or '.join(missing)}): build one with "
            f"`navtiles build INPUT --out {map_dir}`", code="not_a_map", details={"missing": missing})
    if not has_nav(map_dir):
        raise ConflictError(
            f"the map in {map_dir} has no navigation cells: build them with `navtiles build INPUT --out DIR` "
            f"without --no-cells (a server builds them unless NAVTILES_NAV=false)", code="cells_not_built")
    return map_dir


def subsample(n: int, limit: int, seed: int = 0) -> np.ndarray:
    """Ascending indices of at most ``limit`` of ``n`` items: all of them, or a seeded uniform sample."""
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=limit, replace=False))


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


def box_edges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(12, 2, 3) float32: the edges of the axis-aligned box [lo, hi], as segments."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    corner = np.array([[(hi if (k >> a) & 1 else lo)[a] for a in range(3)] for k in range(8)])
    pairs = [(k, k | (1 << a)) for k in range(8) for a in range(3) if not (k >> a) & 1]
    return np.array([[corner[i], corner[j]] for i, j in pairs], dtype=np.float32)


def _uniform(segments: np.ndarray, color: tuple[int, int, int]) -> np.ndarray:
    """(N, 2, 3) uint8: one colour for every end of ``segments`` (N, 2, 3)."""
    return np.broadcast_to(np.array(color, dtype=np.uint8), np.shape(segments)).copy()


def _soup(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (3T, 3) float32 and faces (T, 3) uint32 of triangles (T, 3, 3)."""
    tri = np.asarray(tri, dtype=np.float32).reshape(-1, 3, 3)
    return tri.reshape(-1, 3), np.arange(3 * len(tri), dtype=np.uint32).reshape(-1, 3)


class Inspector:
    """The scene and GUI of one map directory on a viser server (no I/O after ``__init__``).

    map_dir: a directory :func:`resolve_map_dir` accepts. server: a running ``viser.ViserServer``
    (the inspector adds to its scene and GUI; stopping it is the caller's business).
    max_points: the point cloud layer's budget.

    State a script may read: ``selected`` (cell id or None), ``lod`` (meshes layer LOD),
    ``thresholds`` ((fine_l, medium_l) in 1/m), ``cell_boxes``, ``mesh_nodes``, ``pvs_nodes``,
    ``rest_node``, ``pvs_l`` (L_max over the selected cell of each of its PVS triangles, 1/m),
    ``graph_node``, ``info`` (the text panel), and the GUI handles ``gui_*``.
    """

    def __init__(self, map_dir: Path, server: viser.ViserServer, *, max_points: int = MAX_POINTS):
        self.map_dir = Path(map_dir)
        self.server = server
        self._lock = threading.RLock()
        self.nav = load_nav(self.map_dir)
        self.meshes = load_meshes(self.map_dir)
        lod_doc = {k: v for k, v in (self.nav.params.get("lod") or {}).items()
                   if k in LodParams.__dataclass_fields__}
        self.lod_params = LodParams(**lod_doc)
        self.l_top = 1.0 / self.lod_params.d_min_m if self.lod_params.d_min_m > 0 else 10.0
        cells = self.nav.cells
        self.kinds = [str(c.kind) for c in cells]
        self.lo = np.array([c.min for c in cells], dtype=np.float64).reshape(-1, 3)
        self.hi = np.array([c.max for c in cells], dtype=np.float64).reshape(-1, 3)
        self.selected: int | None = None
        self.lod = "fine"
        self.thresholds = self.lod_params.thresholds
        self.color_mode = COLOR_MODES[0]
        self.outside = OUTSIDE_MODES[0]
        self.kind_on = {k: True for k in KINDS}
        self.layer_on = {"cloud": True, "meshes": False, "cells": True, "graph": False, "selected": True,
                         "pvs": True}
        self.status = ""
        self.cell_boxes: dict[int, viser.LineSegmentsHandle] = {}
        self.mesh_nodes: dict[str, dict[int, viser.MeshHandle]] = {}
        self.pvs_nodes: list[viser.MeshHandle] = []
        self.rest_node: viser.MeshHandle | None = None
        self.pvs_l: np.ndarray = np.zeros(0)
        self._updating = False

        xyz, rgb, _meta = load_cloud(self.map_dir)
        self.bounds = self._bounds(xyz)
        server.scene.set_up_direction("+z")
        self._add_cloud(xyz, rgb, max_points)
        self._add_cells()
        self.graph_node = self._add_graph()
        self.box_node = server.scene.add_box("/selected/box", color=SELECTED_COLOR, dimensions=(1.0, 1.0, 1.0),
                                             opacity=0.3, visible=False, cast_shadow=False, receive_shadow=False)
        self._add_gui()
        self._show_meshes()
        self._set_initial_camera()
        if cells:
            self._show_cell(0)
        else:
            self._refresh_info()

    # -- loading ---------------------------------------------------------------------------------

    def _bounds(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        parts_lo = [self.lo.min(0)] if len(self.lo) else []
        parts_hi = [self.hi.max(0)] if len(self.hi) else []
        if len(xyz):
            parts_lo.append(np.asarray(xyz.min(0), np.float64))
            parts_hi.append(np.asarray(xyz.max(0), np.float64))
        if not parts_lo:
            return np.zeros(3), np.ones(3)
        return np.min(parts_lo, axis=0), np.max(parts_hi, axis=0)

    def _add_cloud(self, xyz: np.ndarray, rgb: np.ndarray | None, max_points: int) -> None:
        idx = subsample(len(xyz), max_points)
        pts = np.asarray(xyz[idx], dtype=np.float32).reshape(-1, 3)
        if rgb is not None:
            colors = np.asarray(rgb[idx], dtype=np.uint8).reshape(-1, 3)
        else:
            z = pts[:, 2] if len(pts) else np.zeros(0)
            span = float(z.max() - z.min()) if len(z) else 1.0
            colors = ramp((z - (z.min() if len(z) else 0.0)) / max(span, 1e-9))
        extent = self.bounds[1] - self.bounds[0]
        size = 0.5 * float(np.sqrt(max(extent[0] * extent[1], 1.0) / max(len(pts), 1)))
        self.cloud_points = len(pts)
        self.cloud_node = self.server.scene.add_point_cloud(
            "/cloud", pts, colors, point_size=float(np.clip(size, 0.02, 0.5)), precision="float32")

    def _add_cells(self) -> None:
        scene = self.server.scene
        for c in self.nav.cells:
            edges = box_edges(c.min, c.max)
            self.cell_boxes[c.id] = scene.add_line_segments(
                f"/cells/{c.id}", edges, _uniform(edges, self._kind_color(c.id)), thickness=CELL_THICKNESS[0],
                thickness_units="screen")

    def _kind_color(self, cell: int) -> tuple[int, int, int]:
        return KIND_COLORS.get(self.kinds[cell], DIM_COLOR)

    def _paint_box(self, cell: int, color: tuple[int, int, int], thickness: float) -> None:
        box = self.cell_boxes[cell]
        box.colors = _uniform(box.points, color)
        box.thickness = thickness

    def box_color(self, cell: int) -> tuple[int, int, int]:
        """The colour cell ``cell``'s box is drawn in."""
        return tuple(int(v) for v in self.cell_boxes[cell].colors[0, 0])  # type: ignore[return-value]

    def neighbor_pairs(self) -> np.ndarray:
        """(E, 2) int: each neighbour pair (i < j) of cells whose boxes are shown, ascending."""
        shown = self.visible_cells()
        pairs = [(c.id, j) for c in self.nav.cells if c.id in shown for j in c.neighbors
                 if j > c.id and j in shown]
        return np.array(pairs, dtype=np.int64).reshape(-1, 2)

    def _graph_segments(self) -> np.ndarray:
        pairs = self.neighbor_pairs()
        centre = 0.5 * (self.lo + self.hi)
        return np.stack([centre[pairs[:, 0]], centre[pairs[:, 1]]], axis=1).astype(np.float32).reshape(-1, 2, 3)

    def _add_graph(self) -> viser.LineSegmentsHandle:
        seg = self._graph_segments()
        return self.server.scene.add_line_segments(
            "/graph", seg, _uniform(seg, GRAPH_COLOR),
            thickness=2.0, thickness_units="screen", visible=self.layer_on["graph"])

    # -- GUI -------------------------------------------------------------------------------------

    def _add_gui(self) -> None:
        gui = self.server.gui
        n = len(self.nav.cells)
        with gui.add_folder("Cell"):
            self.gui_cell = gui.add_slider("cell", min=0, max=max(n - 1, 0), step=1, initial_value=0,
                                           disabled=n == 0, hint="id of the selected cell")
            self.gui_prev = gui.add_button("prev", disabled=n == 0, hint="previous cell of a shown kind")
            self.gui_next = gui.add_button("next", disabled=n == 0, hint="next cell of a shown kind")
            centre = np.round(0.5 * (self.bounds[0] + self.bounds[1]), 1)
            self.gui_point = gui.add_vector3("point x,y,z", tuple(float(v) for v in centre), step=0.1,
                                             hint="map-local metres")
            self.gui_locate = gui.add_button("locate point", disabled=n == 0,
                                             hint="select the cell holding the point (or the nearest)")
        with gui.add_folder("Kinds"):
            self.gui_kinds = {k: gui.add_checkbox(f"{k} cells", True) for k in KINDS}
        with gui.add_folder("Meshes"):
            self.gui_lod = gui.add_dropdown("LOD", LEVELS, initial_value=self.lod)
            self.gui_color = gui.add_dropdown("colour", COLOR_MODES, initial_value=self.color_mode,
                                              hint="LOD in cell: each feature the selected cell sees by its "
                                                   "LOD at the thresholds below")
            top = float(max(0.5, 2.0 * self.thresholds[0]))
            self.gui_fine_l = gui.add_slider("fine_l (1/m)", min=0.001, max=top, step=0.001,
                                             initial_value=float(self.thresholds[0]))
            self.gui_medium_l = gui.add_slider("medium_l (1/m)", min=0.001, max=top, step=0.001,
                                               initial_value=float(self.thresholds[1]))
        with gui.add_folder("Layers"):
            labels = {"cloud": "point cloud", "meshes": "meshes", "cells": "cells", "graph": "neighbour graph",
                      "selected": "selected cell", "pvs": "PVS of the selected cell"}
            self.gui_layers = {k: gui.add_checkbox(v, self.layer_on[k]) for k, v in labels.items()}
            self.gui_outside = gui.add_dropdown("outside the PVS", OUTSIDE_MODES, initial_value=self.outside)
        self.info = gui.add_markdown("")

        self.gui_cell.on_update(lambda _e: self._show_cell(int(self.gui_cell.value)))
        self.gui_prev.on_click(lambda _e: self.step(-1))
        self.gui_next.on_click(lambda _e: self.step(+1))
        self.gui_locate.on_click(lambda _e: self.locate(self.gui_point.value))
        for k, h in self.gui_kinds.items():
            h.on_update(lambda _e, k=k, h=h: self.set_kind(k, bool(h.value)))
        self.gui_lod.on_update(lambda _e: self.set_lod(str(self.gui_lod.value)))
        self.gui_color.on_update(lambda _e: self.set_color_mode(str(self.gui_color.value)))
        self.gui_fine_l.on_update(lambda _e: self._on_threshold("fine"))
        self.gui_medium_l.on_update(lambda _e: self._on_threshold("medium"))
        for k, h in self.gui_layers.items():
            h.on_update(lambda _e, k=k, h=h: self.set_layer(k, bool(h.value)))
        self.gui_outside.on_update(lambda _e: self.set_outside(str(self.gui_outside.value)))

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
        if int(self.gui_cell.value) == int(cell):
            self._show_cell(int(cell))
        else:
            self.gui_cell.value = int(cell)  # calls _show_cell

    def step(self, delta: int) -> int | None:
        """Select the next (``delta`` > 0) or previous cell of a shown kind, cyclically; returns its id."""
        with self._lock:
            n = len(self.nav.cells)
            if not n:
                return None
            start = self.selected if self.selected is not None else (-1 if delta > 0 else 0)
            for k in range(1, n + 1):
                i = (start + k * (1 if delta > 0 else -1)) % n
                if self.kind_on.get(self.kinds[i], True):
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
                gap = np.linalg.norm(np.maximum(np.maximum(self.lo - p, p - self.hi), 0.0), axis=1)
                hit = int(np.argmin(gap))
                self.status = f"{label} is in no cell; the nearest, cell {hit}, is {gap[hit]:.2f} m away"
            else:
                self.status = f"{label} is in cell {hit}"
            self.select(hit)
            return hit

    def _show_cell(self, cell: int) -> None:
        with self._lock:
            if not 0 <= cell < len(self.nav.cells):
                return
            previous = self.selected
            self.selected = cell
            c = self.nav.cells[cell]
            for i in self._highlighted(previous):
                self._paint_box(i, self._kind_color(i), CELL_THICKNESS[0])
            for j in c.neighbors:
                self._paint_box(j, NEIGHBOR_COLOR, CELL_THICKNESS[1])
            self._paint_box(cell, SELECTED_COLOR, CELL_THICKNESS[2])
            self.box_node.position = tuple(float(v) for v in 0.5 * (c.min + c.max))
            self.box_node.dimensions = tuple(float(v) for v in (c.max - c.min))
            self.box_node.visible = self.layer_on["selected"]
            self._show_pvs()
            self._recolor_meshes()
            self._refresh_info()

    def _highlighted(self, cell: int | None) -> list[int]:
        return [] if cell is None else [cell, *self.nav.cells[cell].neighbors]

    def highlighted(self) -> dict[str, set[int]]:
        """Cell ids whose boxes are drawn in the selection colour and in the neighbour colour."""
        out: dict[str, set[int]] = {"selected": set(), "neighbors": set()}
        for i in self.cell_boxes:
            color = self.box_color(i)
            if color == SELECTED_COLOR:
                out["selected"].add(i)
            elif color == NEIGHBOR_COLOR:
                out["neighbors"].add(i)
        return out

    def _show_pvs(self) -> None:
        for h in self.pvs_nodes:
            h.remove()
        self.pvs_nodes = []
        if self.rest_node is not None:
            self.rest_node.remove()
            self.rest_node = None
        cell = self.selected
        if cell is None:
            return
        c = self.nav.cells[cell]
        pvs = np.asarray(self.nav.pvs(cell), dtype=np.int64)
        tri = self.nav.tri[pvs]
        self.pvs_l = l_max(tri, c.min, c.max, self.lod_params) if len(pvs) else np.zeros(0)
        bins = l_bins(self.pvs_l, self.l_top)
        colors = bin_colors()
        scene = self.server.scene
        for b in np.unique(bins):
            v, f = _soup(tri[bins == b])
            self.pvs_nodes.append(scene.add_mesh_simple(
                f"/selected/pvs/{int(b):02d}", v, f, color=tuple(int(x) for x in colors[b]), side="double",
                flat_shading=True, visible=self.layer_on["pvs"], cast_shadow=False, receive_shadow=False))
        rest = np.ones(len(self.nav.tri), dtype=bool)
        rest[pvs] = False
        v, f = _soup(self.nav.tri[rest])
        self.rest_node = scene.add_mesh_simple(
            "/selected/rest", v, f, color=DIM_COLOR, opacity=DIM_OPACITY, side="double", flat_shading=True,
            visible=self.layer_on["pvs"] and self.outside == "dimmed", cast_shadow=False, receive_shadow=False)

    def pvs_shown(self) -> np.ndarray:
        """(P, 3, 3) float32 triangles of the PVS meshes now in the scene, bin by bin."""
        parts = [np.asarray(h.vertices, np.float32)[np.asarray(h.faces, np.int64)] for h in self.pvs_nodes]
        return np.concatenate(parts) if parts else np.zeros((0, 3, 3), np.float32)

    # -- meshes and LOD --------------------------------------------------------------------------

    def set_lod(self, lod: str) -> None:
        """Show the meshes layer at ``lod`` (one of workers.lod.LEVELS)."""
        if lod not in LEVELS:
            raise InputError(f"unknown LOD {lod!r}: use one of {', '.join(LEVELS)}", code="invalid_lod")
        with self._lock:
            self.lod = lod
            if self.gui_lod.value != lod:
                self.gui_lod.value = lod
            self._show_meshes()

    def _show_meshes(self) -> None:
        if self.lod not in self.mesh_nodes:
            nodes: dict[int, viser.MeshHandle] = {}
            for fid, (v, f) in self.meshes[self.lod].items():
                nodes[fid] = self.server.scene.add_mesh_simple(
                    f"/meshes/{self.lod}/{fid}", np.asarray(v, np.float32), np.asarray(f, np.uint32),
                    color=feature_color(fid), side="double", flat_shading=True, visible=False)
            self.mesh_nodes[self.lod] = nodes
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
        by_lod = self.color_mode == "LOD in cell" and self.selected is not None
        if by_lod:
            feats, _l, levels = self.cell_feature_lods()
            level_of = {int(f): LEVELS[int(x)] for f, x in zip(feats, levels, strict=True)}
        for lod, nodes in self.mesh_nodes.items():
            shown = self.layer_on["meshes"] and lod == self.lod
            for fid, h in nodes.items():
                if not by_lod:
                    color, opacity, visible = feature_color(fid), None, shown
                elif fid in level_of:
                    color, opacity, visible = LEVEL_COLORS[level_of[fid]], None, shown
                else:
                    color, opacity, visible = DIM_COLOR, DIM_OPACITY, shown and self.outside == "dimmed"
                if tuple(int(v) for v in h.color) != color:
                    h.color = color
                if h.opacity != opacity:
                    h.opacity = opacity
                if h.visible != visible:
                    h.visible = visible

    def set_color_mode(self, mode: str) -> None:
        """Colour the meshes layer by ``feature`` or by ``LOD in cell``."""
        if mode not in COLOR_MODES:
            raise InputError(f"unknown colour mode {mode!r}: use one of {', '.join(COLOR_MODES)}",
                             code="invalid_color_mode")
        with self._lock:
            self.color_mode = mode
            if self.gui_color.value != mode:
                self.gui_color.value = mode
            self._recolor_meshes()

    def set_thresholds(self, fine_l: float, medium_l: float) -> None:
        """LOD thresholds in 1/m (0 < medium_l <= fine_l): recolours the selected cell's features."""
        quantize(np.zeros(0), (float(fine_l), float(medium_l)))  # validates
        with self._lock:
            self._updating = True
            try:
                self.gui_fine_l.value = float(fine_l)
                self.gui_medium_l.value = float(medium_l)
            finally:
                self._updating = False
            self._apply_thresholds()

    def _on_threshold(self, moved: str) -> None:
        if self._updating:
            return
        with self._lock:
            fine, medium = float(self.gui_fine_l.value), float(self.gui_medium_l.value)
            if medium > fine:  # keep 0 < medium <= fine: the other slider follows the one moved
                self._updating = True
                try:
                    if moved == "fine":
                        self.gui_medium_l.value = fine
                    else:
                        self.gui_fine_l.value = medium
                finally:
                    self._updating = False
            if self.color_mode != "LOD in cell":
                self.color_mode = "LOD in cell"
                self.gui_color.value = "LOD in cell"
            self._apply_thresholds()

    def _apply_thresholds(self) -> None:
        self.thresholds = (float(self.gui_fine_l.value), float(self.gui_medium_l.value))
        self._recolor_meshes()
        self._refresh_info()

    # -- filters and layers ----------------------------------------------------------------------

    def visible_cells(self) -> set[int]:
        """Ids of the cells whose boxes are shown (cells layer on and kind not filtered out)."""
        if not self.layer_on["cells"]:
            return set()
        return {i for i, k in enumerate(self.kinds) if self.kind_on.get(k, True)}

    def set_kind(self, kind: str, on: bool) -> None:
        """Show or hide the cells of ``kind`` (and their edges in the neighbour graph)."""
        if kind not in self.kind_on:
            raise InputError(f"unknown cell kind {kind!r}: use one of {', '.join(KINDS)}", code="invalid_kind")
        with self._lock:
            self.kind_on[kind] = bool(on)
            if self.gui_kinds[kind].value != bool(on):
                self.gui_kinds[kind].value = bool(on)
            self._apply_cell_visibility()

    def _apply_cell_visibility(self) -> None:
        shown = self.visible_cells()
        for i, b in self.cell_boxes.items():
            if b.visible != (i in shown):
                b.visible = i in shown
        seg = self._graph_segments()
        self.graph_node.points = seg
        self.graph_node.colors = _uniform(seg, GRAPH_COLOR)

    def set_layer(self, layer: str, on: bool) -> None:
        """Toggle a layer: cloud, meshes, cells, graph, selected (the cell's box), pvs."""
        if layer not in self.layer_on:
            raise InputError(f"unknown layer {layer!r}: use one of {', '.join(self.layer_on)}", code="invalid_layer")
        with self._lock:
            self.layer_on[layer] = bool(on)
            if self.gui_layers[layer].value != bool(on):
                self.gui_layers[layer].value = bool(on)
            if layer == "cloud":
                self.cloud_node.visible = bool(on)
            elif layer == "meshes":
                self._show_meshes()
            elif layer == "cells":
                self._apply_cell_visibility()
            elif layer == "graph":
                self.graph_node.visible = bool(on)
            elif layer == "selected":
                self.box_node.visible = bool(on) and self.selected is not None
            else:
                self._apply_pvs_visibility()

    def set_outside(self, mode: str) -> None:
        """Dim or hide what the selected cell cannot see (fine triangles; features in LOD colour mode)."""
        if mode not in OUTSIDE_MODES:
            raise InputError(f"unknown mode {mode!r}: use one of {', '.join(OUTSIDE_MODES)}", code="invalid_mode")
        with self._lock:
            self.outside = mode
            if self.gui_outside.value != mode:
                self.gui_outside.value = mode
            self._apply_pvs_visibility()
            self._recolor_meshes()

    def _apply_pvs_visibility(self) -> None:
        for h in self.pvs_nodes:
            h.visible = self.layer_on["pvs"]
        if self.rest_node is not None:
            self.rest_node.visible = self.layer_on["pvs"] and self.outside == "dimmed"

    # -- text panel ------------------------------------------------------------------------------

    def info_text(self) -> str:
        """The text panel's Markdown: the selected cell's id, kind, box, neighbours, PVS and LOD counts."""
        lines = [f"**{self.map_dir.name}**: {len(self.nav.cells)} cells, {len(self.nav.tri)} fine triangles, "
                 f"{self.cloud_points} points shown"]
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
                f"PVS colour: log L from {L_FLOOR:g} to {self.l_top:g} /m (dark blue → yellow)",
            ]
        if self.status:
            lines.append(f"_{self.status}_")
        return "\n\n".join(lines)

    def _refresh_info(self) -> None:
        self.info.content = self.info_text()


def _interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def serve(map_dir: Path, host: str = "127.0.0.1", port: int = 8080,
          announce: Callable[[str], None] = print) -> int:
    """Serve the inspector of ``map_dir`` until interrupted (Ctrl-C, or SIGTERM when called from the
    main thread); ``announce`` gets the URL line. Returns 0."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started in the background
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        insp = Inspector(map_dir, server)
        announce(f"navtiles inspect: {map_dir} ({len(insp.nav.cells)} cells) at "
                 f"http://{host}:{server.get_port()}/ (Ctrl-C stops)")
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        server.stop()
