"""The meshes layer, ``/meshes/{lod}/{feature}``: one mesh per feature at one LOD, created when that
LOD is first shown, coloured by feature or by the LOD the selected cell gives each feature."""

from __future__ import annotations

import numpy as np
import viser

from server.cli.inspector.style import DIM_COLOR, DIM_OPACITY, LEVEL_COLORS, feature_color


class MeshLayer:
    """``nodes``: LOD → feature → mesh node, for the LODs shown so far; ``meshes``: LOD → feature →
    (vertices, faces) as the map stores them."""

    def __init__(self, scene: viser.SceneApi, meshes: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]):
        self.scene = scene
        self.meshes = meshes
        self.nodes: dict[str, dict[int, viser.MeshHandle]] = {}

    def ensure(self, lod: str) -> None:
        """Create the (hidden) nodes of ``lod`` unless they exist."""
        if lod in self.nodes:
            return
        nodes: dict[int, viser.MeshHandle] = {}
        for fid, (v, f) in self.meshes[lod].items():
            nodes[fid] = self.scene.add_mesh_simple(
                f"/meshes/{lod}/{fid}", np.asarray(v, np.float32), np.asarray(f, np.uint32),
                color=feature_color(fid), side="double", flat_shading=True, visible=False)
        self.nodes[lod] = nodes

    def paint(self, lod: str, on: bool, level_of: dict[int, str] | None, outside: str) -> None:
        """Show the meshes of ``lod`` (when ``on``) and hide the others. ``level_of`` None colours each
        feature by its id; else by its LOD in ``level_of``, and the features not in it dimmed or hidden
        (``outside``)."""
        for mesh_lod, nodes in self.nodes.items():
            shown = on and mesh_lod == lod
            for fid, h in nodes.items():
                if level_of is None:
                    color, opacity, visible = feature_color(fid), None, shown
                elif fid in level_of:
                    color, opacity, visible = LEVEL_COLORS[level_of[fid]], None, shown
                else:
                    color, opacity, visible = DIM_COLOR, DIM_OPACITY, shown and outside == "dimmed"
                if tuple(int(v) for v in h.color) != color:
                    h.color = color
                if h.opacity != opacity:
                    h.opacity = opacity
                if h.visible != visible:
                    h.visible = visible
