"""The server's map store: the one owner of what a map directory holds as the server reads it.

:class:`MapStore` knows where a map lives (:class:`tiles.layout.MapLayout`), whether a map and its
navigation job let a part of it be served (the 404 ``map_not_found`` and the 409s ``map_not_ready``,
``cells_not_ready``, ``cells_not_built``, ``cell_tiles_not_built``), and keeps what it loaded in
memory: each artefact keyed by its map and the modification time of the file that marks it complete,
so a rebuilt map is read again on the next request. Each app has one (``AppState.store``): the
dependencies ``MapRow`` and ``TileMapRow`` (server/dependencies.py) take a map's row from it, the
routes its parts (:meth:`MapStore.content`, :meth:`MapStore.tile_content`, :meth:`MapStore.nav`,
:meth:`MapStore.planes`), the tile fast path (server/middleware.py) :meth:`MapStore.admitted_content`
by the same rules, and the desktop inspector a map directory from :func:`resolve_map_dir`.

Versions (docs/updates.md): a map row's ``version`` names the version it serves, and every read of
its files goes through that version's directory (:func:`tiles.layout.version_dir`: version 1 is the
map directory, version n ``versions/{n}``). What is kept in memory is keyed by map *and* version, so
the switch (one UPDATE of ``maps.version``, made once ``versions/{n}`` is complete) is seen on the next
request, and the previous version serves until then.
"""

from __future__ import annotations

import functools
import json
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np
from starlette.concurrency import run_in_threadpool

from schemas.errors import ConflictError, InputError, NotFoundError
from server.db import Database
from server.lru import LRU
from tiles.cells import CellContentIndex, ContentEntry, SetEncoder
from tiles.layout import MapLayout, version_dir
from workers.geo import Georef

if TYPE_CHECKING:
    from workers.localize.match import MapPlanes
    from workers.navmap import NavMap
    from workers.routes import CellGraph
    from workers.stream import EncodedSizes
    from workers.visibility import Visibility

T = TypeVar("T")

#: the states of a navigation job during which its map's cell content is being replaced
BUILDING = ("queued", "running")
#: the maps whose cell content, navigation cells and planes are kept in memory (each)
CONTENT_MAPS = 8
NAV_MAPS = 4
PLANES_MAPS = 8
#: the maps whose route graph and visibility scene are kept in memory (each)
ROUTE_MAPS = 4
#: encoded cell bytes and the missing route's answers kept in memory
BYTES_LIMIT = 128 * 1024 * 1024
ANSWERS_LIMIT = 64 * 1024 * 1024


@dataclass
class MapContent:
    """One map's cell content: the index, the cells' boxes and neighbours, lazily the sizes that stream
    plans and the missing route encode."""

    map_dir: Path
    index: CellContentIndex
    lo: np.ndarray
    hi: np.ndarray
    kinds: list[str]
    neighbors: list[set[int]]
    #: names this version of the content among every map's (its directory and its index's mtime)
    version: str = ""
    _sizes: dict[str, EncodedSizes] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def cell(self, cell_id: int) -> ContentEntry:
        if not 0 <= cell_id < len(self.index.cells):
            raise NotFoundError(f"cell {cell_id} does not exist: the map has cells 0..{len(self.index.cells) - 1}",
                                code="cell_not_found", details={"cell_id": cell_id})
        return self.index.cells[cell_id]

    def delta(self, src: int, dst: int) -> ContentEntry:
        self.cell(src)
        self.cell(dst)
        entry = self.index.deltas.get((src, dst))
        if entry is None:
            raise NotFoundError(f"cells {src} and {dst} are not neighbours, so there is no delta between them; "
                                f"fetch /cells/{dst}.glb, or a delta from one of {sorted(self.neighbors[dst])}",
                                code="delta_not_found", details={"from": src, "to": dst})
        return entry

    def upgrade(self, src: int, dst: int) -> ContentEntry:
        self.delta(src, dst)  # the same 404s as the delta
        if self.index.upgrades is None:
            raise ConflictError("this map's cell content has no upgrade deltas (built before they existed); build its "
                                "navigation stage again, or use the delta route", code="upgrades_not_built")
        return self.index.upgrades[(src, dst)]

    def entry(self, kind: str | None, src: int, dst: int | None = None) -> ContentEntry | None:
        """The entry of a tile path without raising: a cell (``kind`` None), a delta (``"to"``) or an
        upgrade (``"upgrade"``); None when there is none (the routes then say why)."""
        index = self.index
        if kind is None:
            return index.cells[src] if src < len(index.cells) else None
        if dst is None:  # deltas and upgrades are keyed by (src, dst)
            return None
        if kind == "to":
            return index.deltas.get((src, dst))
        return None if index.upgrades is None else index.upgrades.get((src, dst))

    def _encoded(self, key: str, sets) -> EncodedSizes:
        with self._lock:
            hit = self._sizes.get(key)
            if hit is None:
                from workers.celltiles import load_content_meshes
                from workers.pipeline import load_meshes
                from workers.stream import EncodedSizes

                encoder = SetEncoder(load_content_meshes(self.map_dir), center=np.asarray(self.index.center),
                                     quantize=self.index.quantized)
                pieced = MapLayout(self.map_dir).nav_pieces.is_file()
                hit = EncodedSizes(encoder, sets(encoder), [sorted(n) for n in self.neighbors],
                                   whole_meshes=load_meshes(self.map_dir) if pieced else None)
                self._sizes[key] = hit
            return hit

    def forced_sizes(self, lod: str) -> EncodedSizes:
        """Sizes of the GLBs with every feature at ``lod`` (encoded on demand, kept with the content)."""
        from workers.celltiles import force_level, load_cell_sets

        return self._encoded(lod, lambda _encoder: force_level(load_cell_sets(self.map_dir), lod))

    def auto_sizes(self) -> EncodedSizes:
        """The map's own cell sets with the served files' encoder (loaded once, kept with the content)."""
        from workers.celltiles import content_sets, load_cell_sets

        return self._encoded("auto", lambda encoder: content_sets(load_cell_sets(self.map_dir), encoder))


def _load_content(layout: MapLayout, mtime: int) -> MapContent:
    # version names the directory (a version's hard-linked index shares its inode and mtime with the base's)
    from workers.celltiles import load_cell_content
    from workers.navmap import load_cells_json

    index = load_cell_content(layout.content)
    cells = load_cells_json(layout.root)["cells"]
    return MapContent(map_dir=layout.root, index=index,
                      lo=np.array([c["min"] for c in cells], np.float64).reshape(-1, 3),
                      hi=np.array([c["max"] for c in cells], np.float64).reshape(-1, 3),
                      kinds=[c["kind"] for c in cells], neighbors=[set(c["neighbors"]) for c in cells],
                      version=f"{layout.root}@{mtime}")


def _mtime(path: Path) -> int | None:
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return None


def georef_of(row) -> Georef | None:
    """Where a map's local frame lies (its row's ``georef``), None for a map that is not georeferenced."""
    raw = row["georef"]
    return _georef(raw) if raw else None


@functools.lru_cache(maxsize=256)
def _georef(raw: str) -> Georef:
    return Georef.from_json(json.loads(raw))


def row_version(row) -> int:
    """The version a map row serves (1 for a row read before versions existed, or without the column)."""
    try:
        v = row["version"]
    except (IndexError, KeyError):
        return 1
    return 1 if v is None else int(v)


def not_ready(row, what: str) -> ConflictError | None:
    """409 ``map_not_ready`` while the map builds; ``what`` says what exists once it is built."""
    if row["state"] == "ready":
        return None
    return ConflictError(f"map {row['id']!r} is {row['state']}; {what}", code="map_not_ready",
                         details={"state": row["state"]})


class MapStore:
    """The maps below ``maps_dir`` whose rows are in ``db`` (see the module doc). Thread-safe."""

    def __init__(self, maps_dir: Path, db: Database):
        self.maps_dir = Path(maps_dir)
        self.db = db
        # keyed by (map, version, marker mtime...): a switch of version is a new key
        self._contents: LRU[tuple[str, int, int], MapContent] = LRU(max_entries=CONTENT_MAPS)
        self._navs: LRU[tuple[str, int, int], NavMap] = LRU(max_entries=NAV_MAPS)
        self._planes: LRU[tuple[str, int, int], MapPlanes] = LRU(max_entries=PLANES_MAPS)
        self._graphs: LRU[tuple[str, int, int, int], CellGraph] = LRU(max_entries=ROUTE_MAPS)
        self._visibility: LRU[tuple[str, int, int], Visibility] = LRU(max_entries=ROUTE_MAPS)
        #: per (map, held version, current version): what the since= tiles need (server/routers/tiles.py)
        self.since: LRU[tuple[str, int, int], object] = LRU(max_entries=CONTENT_MAPS)
        #: the cell, delta and upgrade GLBs' bytes by (content, file, coding): shared by the routes and
        #: the fast path
        self.bytes: LRU[tuple[str, str, str], bytes] = LRU(max_bytes=BYTES_LIMIT)
        #: the missing route's answers by (content version, coding, item set)
        self.answers: LRU[tuple[str, str, bytes], bytes] = LRU(max_bytes=ANSWERS_LIMIT)
        self._reader: sqlite3.Connection | None = None

    # ----------------------------------------------------------------------------- where and which

    def layout(self, row, version: int | None = None) -> MapLayout:
        """The layout of the map's current version (``row``: its row), or of ``version``."""
        return MapLayout(self.version_dir(row, version))

    def version_dir(self, row, version: int | None = None) -> Path:
        """The directory of the map's current version (its row's ``version``), or of ``version``; ``row``
        may be a map id (its row is read)."""
        row = self._versioned(row)
        return version_dir(self.maps_dir / row["id"], row_version(row) if version is None else version)

    def _versioned(self, row):
        """``row``, or for a map id the map's row (its id and version; version 1 for a map not in the database)."""
        if isinstance(row, str):
            found = self.reader().execute("SELECT id, version FROM maps WHERE id = ?", (row,)).fetchone()
            return found if found is not None else {"id": row, "version": 1}
        return row

    def map_dir(self, map_id: str) -> Path:
        """The map's directory (version 1, and the ``versions/`` of the others)."""
        return self.maps_dir / map_id

    def reader(self) -> sqlite3.Connection:
        """A long-lived autocommit connection for reads on the event loop (in WAL mode each statement
        sees the latest commit)."""
        if self._reader is None:
            self._reader = self.db.open()
        return self._reader

    @staticmethod
    def row(conn: sqlite3.Connection, map_id: str) -> sqlite3.Row:
        """The map's row; NotFoundError (404) ``map_not_found``."""
        row = conn.execute("SELECT * FROM maps WHERE id = ?", (map_id,)).fetchone()
        if row is None:
            raise NotFoundError(f"there is no map {map_id!r}; GET /api/maps lists the maps", code="map_not_found")
        return row

    @staticmethod
    def nav_job_state(conn: sqlite3.Connection, map_id: str) -> str | None:
        """The state of the map's latest navigation job (the later id among jobs created at once), or None."""
        job = conn.execute("SELECT state FROM jobs WHERE map_id = ? AND kind = 'build_nav' "
                           "ORDER BY created_at DESC, id DESC LIMIT 1", (map_id,)).fetchone()
        return None if job is None else job["state"]

    def _job_state(self, map_id: str) -> str | None:
        with self.db.connect() as conn:
            return self.nav_job_state(conn, map_id)

    def _by_mtime(self, cache: LRU[tuple[str, int, int], T], row, marker: Path, load) -> T:
        """What ``load()`` makes of the map's current version, kept while ``marker`` keeps its modification time."""
        return cache.get_or_load((row["id"], row_version(row), marker.stat().st_mtime_ns), load)

    # ----------------------------------------------------------------------------- cell content

    @staticmethod
    def content_refusal(row, job_state: str | None) -> ConflictError | None:
        """The 409 that keeps the map's cell content from being served now, or None."""
        refused = not_ready(row, "its cell tiles exist once its jobs have succeeded")
        if refused is None and job_state in BUILDING:
            refused = ConflictError(f"map {row['id']!r} is still building its navigation cells and their tiles: "
                                    "follow its job", code="cells_not_ready", details={"job_state": job_state})
        return refused

    def cached_content(self, row) -> MapContent | None:
        """The map's content if it is loaded for its current version and that version's index, else None."""
        row = self._versioned(row)
        mtime = _mtime(self.layout(row).content_index)
        return None if mtime is None else self._contents.get((row["id"], row_version(row), mtime))

    def content(self, row) -> MapContent:
        """The map's cell content (loaded on a miss); ConflictError (409) while it cannot be served."""
        map_id = row["id"]
        job_state = self._job_state(map_id) if row["state"] == "ready" else None
        refused = self.content_refusal(row, job_state)
        if refused is not None:
            raise refused
        layout = self.layout(row)
        mtime = _mtime(layout.content_index)
        if mtime is None:
            if layout.nav_lod.is_file():
                raise ConflictError(f"map {map_id!r} has navigation cells but no cell tiles (built before they "
                                    "existed); build its navigation stage again", code="cell_tiles_not_built",
                                    details={"job_state": job_state})
            raise ConflictError(f"map {map_id!r} has no navigation cells (built without them, or their job failed)",
                                code="cells_not_built", details={"job_state": job_state})
        return self._contents.get_or_load((map_id, row_version(row), mtime), lambda: _load_content(layout, mtime))

    def version_content(self, row, version: int) -> MapContent:
        """The cell content of an earlier (immutable) version of the map; ConflictError (409)
        ``cell_tiles_not_built`` when that version has none."""
        layout = self.layout(row, version)
        mtime = _mtime(layout.content_index)
        if mtime is None:
            raise ConflictError(f"version {version} of map {row['id']!r} has no cell tiles",
                                code="cell_tiles_not_built", details={"version": version})
        return self._contents.get_or_load((row["id"], int(version), mtime), lambda: _load_content(layout, mtime))

    async def tile_content(self, row) -> MapContent:
        """:meth:`content` for the async tile routes: the cached case on the event loop, a load in a thread."""
        if row["state"] == "ready":
            hit = self.cached_content(row)
            if hit is not None and self.nav_job_state(self.reader(), row["id"]) not in BUILDING:
                return hit
        return await run_in_threadpool(self.content, row)

    def admitted_content(self, conn: sqlite3.Connection, map_id: str) -> MapContent | None:
        """The map's loaded content when :meth:`content` would serve it without loading, else None (the
        fast path then hands the request to the routes, which load it or say why not)."""
        row = conn.execute("SELECT id, state, version FROM maps WHERE id = ?", (map_id,)).fetchone()
        if row is None or self.content_refusal(row, self.nav_job_state(conn, map_id)) is not None:
            return None
        return self.cached_content(row)

    def content_bytes(self, index: CellContentIndex, entry: ContentEntry, coding: str) -> bytes:
        """The bytes of ``entry`` in ``coding`` (read or encoded on a miss, then kept in :attr:`bytes`)."""
        key = (index.key, entry.file, coding)
        data = self.bytes.get(key)
        if data is not None:
            return data
        if coding in ("identity", "gzip"):
            data = index.read(entry, coding)
        else:
            from tiles.compress import ENCODERS

            data = ENCODERS[coding](self.content_bytes(index, entry, "identity"))
        return self.bytes.put(key, data)

    def cached_bytes(self, index: CellContentIndex, entry: ContentEntry, coding: str) -> bytes | None:
        return self.bytes.get((index.key, entry.file, coding))

    # ----------------------------------------------------------------------------- cells and planes

    def nav(self, row) -> NavMap:
        """The map's navigation cells, PVS and LOD; ConflictError (409) while it has none."""
        refused = not_ready(row, "its cells exist once its job has succeeded")
        if refused is not None:
            raise refused
        layout = self.layout(row)
        if not layout.nav_lod.is_file():
            job_state = self._job_state(row["id"])
            if job_state in BUILDING:
                raise ConflictError(f"map {row['id']!r} is still building its navigation cells: follow its job",
                                    code="cells_not_ready", details={"job_state": job_state})
            raise ConflictError(f"map {row['id']!r} has no navigation cells (built without them, or their job failed)",
                                code="cells_not_built", details={"job_state": job_state})
        from workers.navmap import load_nav

        return self._by_mtime(self._navs, row, layout.nav_lod, lambda: load_nav(layout.root))

    def route_graph(self, row) -> tuple[CellGraph, NavMap, MapContent]:
        """The map's cell graph with every objective's cell figures and the served content's sizes (kept
        while its navigation cells and its cell content keep their versions), its cells and its content;
        the 409s of :meth:`nav` and :meth:`content`."""
        nav = self.nav(row)
        content = self.content(row)
        layout = self.layout(row)
        key = (row["id"], row_version(row), layout.nav_lod.stat().st_mtime_ns, layout.content_index.stat().st_mtime_ns)

        def load() -> CellGraph:
            from workers.routes import nav_graph
            from workers.stream import IndexSizes

            clearance = (nav.params.get("cells") or {}).get("clearance_m")
            return nav_graph(nav, IndexSizes(content.index), float(clearance) if clearance is not None else None)

        return self._graphs.get_or_load(key, load), nav, content

    def visibility(self, row) -> Visibility:
        """The map's inverse PVS and ray-casting scene (kept with its navigation cells); the 409s of :meth:`nav`."""
        nav = self.nav(row)

        def load() -> Visibility:
            from workers.visibility import Visibility

            return Visibility.of_nav(nav)

        return self._by_mtime(self._visibility, row, self.layout(row).nav_lod, load)

    def planes_file(self, row) -> Path:
        """The map's planes.json; ConflictError (409) while the map builds."""
        refused = not_ready(row, "its planes exist once its job has succeeded")
        if refused is not None:
            raise refused
        return self.layout(row).planes_file

    def planes(self, row) -> MapPlanes:
        """The map's planes as the localiser matches them; ConflictError (409) while the map builds."""
        refused = not_ready(row, "it can localise once its job has succeeded")
        if refused is not None:
            raise refused
        layout = self.layout(row)

        def load() -> MapPlanes:
            from workers.localize.match import MapPlanes
            from workers.pipeline import load_planes

            return MapPlanes.from_planes(load_planes(layout.root).planes)

        return self._by_mtime(self._planes, row, layout.planes_file, load)

    def resolve_map_dir(self, target: str | Path) -> Path:
        """:func:`resolve_map_dir` below this store's maps."""
        return resolve_map_dir(target, self.maps_dir)


def resolve_map_dir(target: str | Path, maps_dir: Path, *, cells: bool = True) -> Path:
    """The map directory ``target`` names, checked to hold a built map with navigation cells (unless
    ``cells`` is False).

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
    layout = MapLayout(map_dir)
    missing = [str(p.relative_to(map_dir)) for p in (layout.cloud_meta, layout.meshes_file) if not p.is_file()]
    if missing:
        raise InputError(
            f"{map_dir} is not a built map (no {' or '.join(missing)}): build one with "
            f"`navtiles build INPUT --out {map_dir}`", code="not_a_map", details={"missing": missing})
    if cells and not layout.nav_lod.is_file():
        raise ConflictError(
            f"the map in {map_dir} has no navigation cells: build them with `navtiles build INPUT --out DIR` "
            f"without --no-cells (a server builds them unless NAVTILES_NAV=false)", code="cells_not_built")
    return map_dir

