"""``navtiles inspect``: a built map's layers in a viser scene, for analysts who work from Python.

:class:`Inspector` puts one map directory (the layout of workers/pipeline.py and workers/navmap.py)
into a ``viser.ViserServer``: the point cloud, the planar meshes at one LOD, the navigation cells
and their neighbour graph, and for the selected cell its PVS coloured by L(φ,d) = cos φ / d
(:func:`workers.lod.l_max` over the cell) with the per-feature LOD at adjustable thresholds. Every
GUI control calls a method of the class, so scripts and tests drive it without a browser: assign a
handle's ``value`` (``insp.gui_cell.value = 7``) or call the methods (:meth:`Inspector.select`,
:meth:`Inspector.locate`, ...).

The modules: :mod:`.maps` (which directory a target names, and what is read of it), :mod:`.style`
(colours and scales), one per layer (:mod:`.cloud`, :mod:`.cells`, :mod:`.meshes`, :mod:`.pvs`),
:mod:`.controls` (the GUI panel), :mod:`.inspector` (the state and actions) and :mod:`.serve`.
Scene node names::

    /cloud                    the point cloud (at most ``max_points``, seeded subsample)
    /meshes/{lod}/{feature}   one mesh per feature at that LOD (created when the LOD is first shown)
    /cells/{id}               one wireframe box (its 12 edges) per cell, coloured by kind
    /graph                    the neighbour graph: a segment between the centres of each neighbour pair
    /selected/box             the selected cell, a translucent box
    /selected/pvs/{bin}       its PVS triangles, one mesh per bin of log10 L
    /selected/rest            the other fine triangles, dimmed (or hidden)

Coordinates are map-local metres, z up, as in the map directory.
"""

from server.cli.inspector.cloud import MAX_POINTS, subsample
from server.cli.inspector.inspector import Inspector
from server.cli.inspector.maps import InspectedMap, load_map, resolve_map_dir
from server.cli.inspector.serve import serve
from server.cli.inspector.style import (
    DIM_COLOR,
    KIND_COLORS,
    L_BINS,
    LEVEL_COLORS,
    SELECTED_COLOR,
    feature_color,
    l_bins,
)

__all__ = ["DIM_COLOR", "KIND_COLORS", "L_BINS", "LEVEL_COLORS", "MAX_POINTS", "SELECTED_COLOR", "InspectedMap",
           "Inspector", "feature_color", "l_bins", "load_map", "resolve_map_dir", "serve", "subsample"]
