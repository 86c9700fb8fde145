"""The inspector's GUI panel: the Cell, Kinds, Meshes and Layers folders and the text panel, each
control wired to the :class:`~server.cli.inspector.inspector.Inspector` method it stands for."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import viser

from server.cli.inspector.style import COLOR_MODES, OUTSIDE_MODES
from workers.lod import LEVELS
from workers.navcells import KINDS

if TYPE_CHECKING:
    from server.cli.inspector.inspector import Inspector

#: the Layers folder's checkboxes: layer → label
LAYER_LABELS = {"cloud": "point cloud", "meshes": "meshes", "cells": "cells", "graph": "neighbour graph",
                "selected": "selected cell", "pvs": "PVS of the selected cell"}


class Controls:
    """The GUI handles, made in ``gui`` with the inspector's initial state: ``cell``, ``prev``, ``next``,
    ``point``, ``locate``, ``kinds`` (kind → checkbox), ``lod``, ``color``, ``fine_l``, ``medium_l``,
    ``layers`` (layer → checkbox), ``outside`` and ``info`` (the text panel)."""

    def __init__(self, gui: viser.GuiApi, insp: Inspector):
        n = len(insp.nav.cells)
        with gui.add_folder("Cell"):
            self.cell = gui.add_slider("cell", min=0, max=max(n - 1, 0), step=1, initial_value=0,
                                       disabled=n == 0, hint="id of the selected cell")
            self.prev = gui.add_button("prev", disabled=n == 0, hint="previous cell of a shown kind")
            self.next = gui.add_button("next", disabled=n == 0, hint="next cell of a shown kind")
            centre = np.round(0.5 * (insp.bounds[0] + insp.bounds[1]), 1)
            self.point = gui.add_vector3("point x,y,z", (float(centre[0]), float(centre[1]), float(centre[2])), step=0.1,
                                         hint="map-local metres")
            self.locate = gui.add_button("locate point", disabled=n == 0,
                                         hint="select the cell holding the point (or the nearest)")
        with gui.add_folder("Kinds"):
            self.kinds = {k: gui.add_checkbox(f"{k} cells", True) for k in KINDS}
        with gui.add_folder("Meshes"):
            self.lod = gui.add_dropdown("LOD", LEVELS, initial_value=insp.lod)
            self.color = gui.add_dropdown("colour", COLOR_MODES, initial_value=insp.color_mode,
                                          hint="LOD in cell: each feature the selected cell sees by its "
                                               "LOD at the thresholds below")
            top = float(max(0.5, 2.0 * insp.thresholds[0]))
            self.fine_l = gui.add_slider("fine_l (1/m)", min=0.001, max=top, step=0.001,
                                         initial_value=float(insp.thresholds[0]))
            self.medium_l = gui.add_slider("medium_l (1/m)", min=0.001, max=top, step=0.001,
                                           initial_value=float(insp.thresholds[1]))
        with gui.add_folder("Layers"):
            self.layers = {k: gui.add_checkbox(v, insp.layer_on[k]) for k, v in LAYER_LABELS.items()}
            self.outside = gui.add_dropdown("outside the PVS", OUTSIDE_MODES, initial_value=insp.outside)
        self.info = gui.add_markdown("")

    def bind(self, insp: Inspector) -> None:
        """Make every control call its inspector method when a browser (or a script) changes it."""
        def step_back(_e: object) -> None:
            insp.step(-1)

        def step_on(_e: object) -> None:
            insp.step(+1)

        def locate_point(_e: object) -> None:
            insp.locate(self.point.value)

        def kind_toggle(k: str, h: viser.GuiCheckboxHandle) -> Callable[[object], None]:
            return lambda _e: insp.set_kind(k, bool(h.value))

        def layer_toggle(k: str, h: viser.GuiCheckboxHandle) -> Callable[[object], None]:
            return lambda _e: insp.set_layer(k, bool(h.value))

        self.cell.on_update(lambda _e: insp.show_cell(int(self.cell.value)))
        self.prev.on_click(step_back)
        self.next.on_click(step_on)
        self.locate.on_click(locate_point)
        for k, h in self.kinds.items():
            h.on_update(kind_toggle(k, h))
        self.lod.on_update(lambda _e: insp.set_lod(str(self.lod.value)))
        self.color.on_update(lambda _e: insp.set_color_mode(str(self.color.value)))
        self.fine_l.on_update(lambda _e: insp.on_threshold("fine"))
        self.medium_l.on_update(lambda _e: insp.on_threshold("medium"))
        for k, h in self.layers.items():
            h.on_update(layer_toggle(k, h))
        self.outside.on_update(lambda _e: insp.set_outside(str(self.outside.value)))
