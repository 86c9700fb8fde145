"""The tiled (out-of-core) build: maps larger than memory built tile by tile with bounded memory.

The cloud is read in chunks (:func:`workers.ingest.load_las_chunked`), spilled into XY tiles with an
overlap margin (workers/tiled/grid.py), planes are found per tile and merged across borders
(workers/tiled/planes.py), and meshes and point tiles are made per tile (workers/tiled/build.py).
:func:`workers.pipeline.build_map` takes this path above ``BuildParams.tiled_points`` points.
"""

from workers.tiled.build import build_map_tiled
from workers.tiled.grid import Grid, TileParams, make_grid
from workers.tiled.planes import merge_parts, same_plane, tile_planes

__all__ = ["Grid", "TileParams", "build_map_tiled", "make_grid", "merge_parts", "same_plane", "tile_planes"]
