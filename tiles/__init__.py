"""OGC 3D Tiles 1.1 point-cloud tilesets: GLB writer, octree tiler and validators.

This package knows the format only: no HTTP, no server or worker code.
"""

from tiles.glb import decode_points, glb_points_local, gltf_to_local, local_to_gltf, points_glb, read_glb
from tiles.tileset import TilesetInfo, write_point_tileset
from tiles.validate import validate_glb, validate_tileset

__all__ = [
    "TilesetInfo",
    "decode_points",
    "glb_points_local",
    "gltf_to_local",
    "local_to_gltf",
    "points_glb",
    "read_glb",
    "validate_glb",
    "validate_tileset",
    "write_point_tileset",
]
