"""The selected cell's PVS layer: ``/selected/pvs/{bin}``, its PVS triangles, one mesh per bin of
log10 L (L = :func:`workers.lod.l_max` over the cell), and ``/selected/rest``, the other fine
triangles, dimmed (or hidden)."""

from __future__ import annotations

import numpy as np
import viser

from server.cli.inspector.style import DIM_COLOR, DIM_OPACITY, bin_colors, l_bins
from workers.lod import LodParams, l_max
from workers.navcells import Cell


def soup(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (3T, 3) float32 and faces (T, 3) uint32 of triangles (T, 3, 3)."""
    tri = np.asarray(tri, dtype=np.float32).reshape(-1, 3, 3)
    return tri.reshape(-1, 3), np.arange(3 * len(tri), dtype=np.uint32).reshape(-1, 3)


class PvsLayer:
    """``nodes`` (the PVS meshes, bin by bin), ``rest`` (the other triangles' node, or None) and ``l``
    (L_max over the cell of each of its PVS triangles, 1/m) of the cell last shown.

    tri: (T, 3, 3) the map's fine triangles; lod_params: the parameters of L; l_top: the top of the
    colour scale, 1/m.
    """

    def __init__(self, scene: viser.SceneApi, tri: np.ndarray, lod_params: LodParams, l_top: float):
        self.scene = scene
        self.tri = tri
        self.lod_params = lod_params
        self.l_top = l_top
        self.nodes: list[viser.MeshHandle] = []
        self.rest: viser.MeshHandle | None = None
        self.l: np.ndarray = np.zeros(0)

    def clear(self) -> None:
        for h in self.nodes:
            h.remove()
        self.nodes = []
        if self.rest is not None:
            self.rest.remove()
            self.rest = None

    def show(self, cell: Cell, pvs: np.ndarray, on: bool, outside: str) -> None:
        """Replace the layer with the PVS ``pvs`` (triangle indices) of ``cell``."""
        self.clear()
        pvs = np.asarray(pvs, dtype=np.int64)
        tri = self.tri[pvs]
        self.l = l_max(tri, cell.min, cell.max, self.lod_params) if len(pvs) else np.zeros(0)
        bins = l_bins(self.l, self.l_top)
        colors = bin_colors()
        for b in np.unique(bins):
            v, f = soup(tri[bins == b])
            self.nodes.append(self.scene.add_mesh_simple(
                f"/selected/pvs/{int(b):02d}", v, f, color=(int(colors[b][0]), int(colors[b][1]), int(colors[b][2])), side="double",
                flat_shading=True, visible=on, cast_shadow=False, receive_shadow=False))
        rest = np.ones(len(self.tri), dtype=bool)
        rest[pvs] = False
        v, f = soup(self.tri[rest])
        self.rest = self.scene.add_mesh_simple(
            "/selected/rest", v, f, color=DIM_COLOR, opacity=DIM_OPACITY, side="double", flat_shading=True,
            visible=on and outside == "dimmed", cast_shadow=False, receive_shadow=False)

    def set_visible(self, on: bool, outside: str) -> None:
        for h in self.nodes:
            h.visible = on
        if self.rest is not None:
            self.rest.visible = on and outside == "dimmed"

    def triangles(self) -> np.ndarray:
        """(P, 3, 3) float32 triangles of the PVS meshes now in the scene, bin by bin."""
        parts = [np.asarray(h.vertices, np.float32)[np.asarray(h.faces, np.int64)] for h in self.nodes]
        return np.concatenate(parts) if parts else np.zeros((0, 3, 3), np.float32)
