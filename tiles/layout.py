"""The layout of a map directory: the one definition of the names of its files and folders.

The map pipeline (workers/) writes a map directory and the server (server/) reads it; both take the
names from here. deploy/nginx.conf serves the cell GLBs straight from :data:`CONTENT_DIR` and is
checked against these names by a test (it cannot import them).

::

    {map_dir}/
    ├── cloud/meta.json, cloud/*.npy     the converted point cloud (stage ``ingest``)
    ├── planes/planes.json               the extracted planes
    ├── meshes/meshes.npz                the feature meshes at every LOD
    ├── tiles/tileset.json, tiles/...    the OGC 3D Tiles 1.1 tileset (points/: the cloud's, external)
    ├── nav/cells.json, triangles.npz,   the navigation cells, their PVS and per-cell LOD (and,
    │   pvs.npz, lod.npz[, pieces.npz]   for a map cut into pieces, the content's meshes)
    ├── navtiles/index.json              the cell content: content/{hash}.glb.gz and the links
    │   ├── content/{hash}.glb.gz        cells/{id}.glb.gz, cells/{from}/to/{to}.glb.gz,
    │   └── cells/...                    cells/{from}/upgrade/{to}.glb.gz onto them
    └── versions/{n}/                    version n >= 2 of the map (workers/mapupdate/build.py): a
        └── update.json                  whole map directory of this layout, files identical to its
                                         base version's hard-linked, and its change report

Version 1 of a map is the map directory itself (:func:`version_dir`). A version is written as
``versions/{n}.partial`` and renamed when complete; it is never changed afterwards.

A stage writes ``{name}.partial`` (:func:`partial`) and renames it into place when it is whole.
Pure path names: nothing here reads or writes a file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

CLOUD_DIR = "cloud"
CLOUD_META = "meta.json"
PLANES_DIR = "planes"
PLANES_FILE = "planes.json"
MESHES_DIR = "meshes"
MESHES_FILE = "meshes.npz"
TILES_DIR = "tiles"
TILESET_FILE = "tileset.json"
#: inside TILES_DIR: the point cloud's tileset, external to the map's
POINTS_DIR = "points"
NAV_DIR = "nav"
NAV_CELLS = "cells.json"
NAV_TRIANGLES = "triangles.npz"
NAV_PVS = "pvs.npz"
NAV_LOD = "lod.npz"
#: with pieces (tiles/pieces.py): the content mesh store the cell content is encoded from
NAV_PIECES = "pieces.npz"
#: the voxel marks the cells were cut from (workers.navcells.Marks), for a later version's cells
NAV_MARKS = "marks.npz"
#: the cell content (tiles/cells.py writes it)
CONTENT_DIR = "navtiles"
CONTENT_INDEX = "index.json"
#: inside CONTENT_DIR: the GLBs by content hash, and the links of the tile URLs onto them
CONTENT_FILES = "content"
CONTENT_CELLS = "cells"
CONTENT_TO = "to"
CONTENT_UPGRADE = "upgrade"
PARTIAL_SUFFIX = ".partial"
#: the map's later versions (n >= 2), each a map directory of this layout
VERSIONS_DIR = "versions"
#: inside a version n >= 2: its change report against the version it was built from
UPDATE_FILE = "update.json"


def partial(final: Path) -> Path:
    """The directory a stage writes before it renames it to ``final``."""
    return final.with_name(final.name + PARTIAL_SUFFIX)


def version_dir(map_dir: Path, version: int) -> Path:
    """The directory of version ``version`` of the map at ``map_dir``: the map directory itself for
    version 1, ``versions/{n}`` for n >= 2."""
    if isinstance(version, bool) or int(version) != version or version < 1:
        raise ValueError(f"map versions are integers from 1, not {version!r}")
    map_dir = Path(map_dir)
    return map_dir if version == 1 else map_dir / VERSIONS_DIR / str(int(version))


def cell_link(root: Path, cell: int) -> Path:
    """The link of cell ``cell``'s GLB below a content directory (``cells/{id}.glb``)."""
    return root / CONTENT_CELLS / f"{cell}.glb"


def pair_link(root: Path, kind: str, src: int, dst: int) -> Path:
    """The link of a delta (``kind`` :data:`CONTENT_TO`) or an upgrade (:data:`CONTENT_UPGRADE`) GLB."""
    return root / CONTENT_CELLS / str(src) / kind / f"{dst}.glb"


@dataclass(frozen=True)
class MapLayout:
    """The paths of one map directory."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def cloud(self) -> Path:
        return self.root / CLOUD_DIR

    @property
    def cloud_meta(self) -> Path:
        return self.cloud / CLOUD_META

    @property
    def planes(self) -> Path:
        return self.root / PLANES_DIR

    @property
    def planes_file(self) -> Path:
        return self.planes / PLANES_FILE

    @property
    def meshes(self) -> Path:
        return self.root / MESHES_DIR

    @property
    def meshes_file(self) -> Path:
        return self.meshes / MESHES_FILE

    @property
    def tiles(self) -> Path:
        return self.root / TILES_DIR

    @property
    def tileset(self) -> Path:
        return self.tiles / TILESET_FILE

    @property
    def nav(self) -> Path:
        return self.root / NAV_DIR

    @property
    def nav_cells(self) -> Path:
        return self.nav / NAV_CELLS

    @property
    def nav_triangles(self) -> Path:
        return self.nav / NAV_TRIANGLES

    @property
    def nav_pvs(self) -> Path:
        return self.nav / NAV_PVS

    @property
    def nav_lod(self) -> Path:
        return self.nav / NAV_LOD

    @property
    def nav_pieces(self) -> Path:
        return self.nav / NAV_PIECES

    @property
    def content(self) -> Path:
        return self.root / CONTENT_DIR

    @property
    def content_index(self) -> Path:
        return self.content / CONTENT_INDEX

    @property
    def update_report(self) -> Path:
        """The change report of a version n >= 2 (absent in version 1)."""
        return self.root / UPDATE_FILE

