"""Cell content: per navigation cell, one GLB of everything it may see; per neighbour pair, a delta GLB.

A cell's *set* is a list of (feature, level) items: every feature potentially visible from the cell,
each at the cell's level of detail for it (``levels`` index :data:`LEVELS`). The cell GLB holds the
set; the delta GLB ``from → to`` holds the items of ``to``'s set that ``from``'s set lacks (features
new to ``to``, or a feature at a level ``from`` does not hold). So ``set(from) ∪ delta(from → to) ⊇
set(to)``: a client holding ``from`` completes ``to`` with one small download.

Two looser deltas for clients that keep what they received (a finer level serves wherever a coarser
one is wanted, since its error is smaller):

- the *upgrade* ``from → to`` (:func:`upgrade_set`) holds the items of ``to``'s set that ``from``'s
  set does not cover: features new to ``to``, or wanted finer than ``from`` holds them. A feature
  ``to`` wants coarser than ``from`` holds is not sent again. So ``set(from) ∪ upgrade(from → to)``
  covers ``set(to)``: every feature of ``to`` at its level or finer;
- the *missing* items of a cell for a client holding any set (:func:`missing_set`): what that client
  needs to cover the cell, encoded on demand (it depends on the client's whole history).

GLBs are :func:`tiles.meshes.assemble_mesh_glb` files, one node per item with ``extras: {"feature",
"lod"}``, items in ascending feature id. Every file of a map stores its positions relative to the same
centre (the root node's translation), so meshes from different files line up without any bookkeeping.

Files are content-addressed: a file's name is a hash of its bytes, so it never changes once written
and identical content (e.g. every empty delta) is one file. Layout written by
:func:`write_cell_content` (into a ``.partial`` directory renamed when complete)::

    index.json                         cell id → file, (from, to) → file (deltas and upgrades), sizes;
                                       in a later version of a map, ``file_roots``: the content
                                       directories of the versions before it (relative paths), which
                                       hold every file of the index that its own content/ does not
    content/<hash>.glb.gz              the GLB in its gzip coding, byte-identical to tiles.compress.gzip_bytes
                                       (the hash is of the GLB; only the gzip coding is stored, which
                                       is what clients ask for: :meth:`CellContentIndex.read` decodes)
    cells/<id>.glb.gz                  symbolic links into content/ (or a file root's), mirroring the URL paths
    cells/<from>/to/<to>.glb.gz        (so a static file server such as nginx, with gzip_static always
    cells/<from>/upgrade/<to>.glb.gz   and gunzip, can serve them directly)

Content written before only the gzip coding was stored also has ``content/<hash>.glb`` (and links
to it); it is read the same way.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from schemas.cells import LOD_LEVELS, LodLevel
from schemas.errors import InputError
from tiles.compress import GZIP_LEVEL, gzip_bytes
from tiles.glb import generator_name, local_to_gltf
from tiles.layout import (
    CONTENT_CELLS,
    CONTENT_FILES,
    CONTENT_INDEX,
    CONTENT_TO,
    CONTENT_UPGRADE,
    cell_link,
    pair_link,
)
from tiles.layout import partial as partial_of
from tiles.meshes import EncodedMesh, assemble_mesh_glb, encode_mesh

LEVELS: tuple[LodLevel, ...] = LOD_LEVELS  # finest first; index = level code
INDEX_VERSION = 1

#: a cell's set: (features (K,) int ascending, level indices (K,) into LEVELS)
CellSet = tuple[np.ndarray, np.ndarray]
MeshStore = Mapping[str, Mapping[int, tuple[np.ndarray, np.ndarray]]]


def item_keys(features: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """One int64 per (feature, level) item (features may be negative: residual pieces)."""
    return np.asarray(features, np.int64) * len(LEVELS) + np.asarray(levels, np.int64)


def delta_set(src: CellSet, dst: CellSet) -> CellSet:
    """The items of ``dst`` missing from ``src`` (ascending features, as in ``dst``)."""
    f, lev = np.asarray(dst[0]), np.asarray(dst[1])
    keep = ~np.isin(item_keys(f, lev), item_keys(src[0], src[1]))
    return f[keep], lev[keep]


def upgrade_set(src: CellSet, dst: CellSet) -> CellSet:
    """The items of ``dst`` that ``src`` does not cover: features ``src`` lacks, or holds only at a
    coarser level (a larger index) than ``dst`` wants (ascending features, as in ``dst``)."""
    f, lev = np.asarray(dst[0]), np.asarray(dst[1])
    sf, sl = np.asarray(src[0], np.int64), np.asarray(src[1], np.int64)
    order = np.argsort(sf, kind="stable")
    sf, sl = sf[order], sl[order]
    at = np.searchsorted(sf, f)
    ok = at < len(sf)
    held = np.zeros(len(f), bool)
    held[ok] = sf[at[ok]] == f[ok]
    covered = held.copy()
    covered[held] = sl[at[held]] <= lev[held]
    return f[~covered], lev[~covered]


def finest_set(sets: Sequence[CellSet]) -> CellSet:
    """The union of ``sets`` with each feature once, at the finest level (smallest index) any of them
    has it, in ascending features: what covers every one of the sets with the fewest items."""
    f = np.concatenate([np.asarray(s[0], np.int64) for s in sets]) if sets else np.zeros(0, np.int64)
    lev = np.concatenate([np.asarray(s[1], np.int64) for s in sets]) if sets else np.zeros(0, np.int64)
    if len(f):
        order = np.lexsort((lev, f))
        f, lev = f[order], lev[order]
        first = np.r_[True, f[1:] != f[:-1]]
        f, lev = f[first], lev[first]
    return f.astype(np.int64), lev.astype(np.uint8)


def route_levels(dst: CellSet, route: Sequence[CellSet]) -> CellSet:
    """``dst``'s features, each at the finest level ``dst`` or any set of ``route`` wants it (the sets of
    the cells a client will pass later): sent so, no item of ``dst`` is needed again finer on the route."""
    f, lev = np.asarray(dst[0], np.int64), np.asarray(dst[1], np.uint8).copy()
    if not route or not len(f):
        return f, lev
    rf, rl = finest_set(list(route))
    at = np.searchsorted(rf, f)
    ok = at < len(rf)
    hit = np.zeros(len(f), bool)
    hit[ok] = rf[at[ok]] == f[ok]
    lev[hit] = np.minimum(lev[hit], rl[at[hit]])
    return f, lev


def missing_set(held: CellSet, dst: CellSet) -> CellSet:
    """The items of ``dst`` a client holding the items ``held`` (any features, possibly several
    levels of one) does not cover: no held item of the feature is at ``dst``'s level or finer."""
    return upgrade_set(finest_set([held]), dst)


def covers(held: CellSet, dst: CellSet) -> bool:
    """Whether the items ``held`` hold every feature of ``dst`` at its level or finer."""
    return len(missing_set(held, dst)[0]) == 0


def content_name(data: bytes) -> str:
    """The content address of a file: 32 hex digits of its SHA-256."""
    return hashlib.sha256(data).hexdigest()[:32]


@dataclass
class _Item:
    feature: int
    lod: str
    vertices: np.ndarray
    faces: np.ndarray


class SetEncoder:
    """Encodes cell sets of one map's mesh store into GLBs (each mesh encoded once, then reused).

    meshes: ``{lod: {feature: (vertices (V,3) map-local metres, faces (F,3))}}``
    (``workers.pipeline.load_meshes``); center: (3,) map-local point every file stores positions
    relative to (default: the centre of the bounding box of all vertices); quantize: meshes as
    KHR_mesh_quantization (:func:`tiles.meshes.encode_mesh`).
    """

    def __init__(self, meshes: MeshStore, *, center: np.ndarray | None = None, double_sided: bool = True,
                 quantize: bool = False):
        self.meshes = meshes
        self.quantize = bool(quantize)
        if center is None:
            verts = [np.asarray(v) for lod in LEVELS for v, _f in meshes.get(lod, {}).values() if len(v)]
            if verts:
                lo = np.min([v.min(axis=0) for v in verts], axis=0).astype(np.float64)
                hi = np.max([v.max(axis=0) for v in verts], axis=0).astype(np.float64)
                center = np.round((lo + hi) * 0.5, 3)
            else:
                center = np.zeros(3)
        self.center = np.asarray(center, np.float64).reshape(3)
        self.center_gltf = local_to_gltf(self.center[None, :])[0]
        self.double_sided = double_sided
        self.generator = generator_name()
        self._encoded: dict[tuple[int, int], EncodedMesh] = {}
        self._canonical: dict[int, tuple[int, ...]] = {}

    def canonical_levels(self, feature: int) -> tuple[int, ...]:
        """Per level index of ``feature``, the finest level whose mesh is identical (same vertices and faces)."""
        key = int(feature)
        hit = self._canonical.get(key)
        if hit is None:
            meshes = [self.meshes.get(lod, {}).get(key) for lod in LEVELS]
            out = []
            for level, mesh in enumerate(meshes):
                same = level
                if mesh is not None:
                    for finer in range(level):
                        other = meshes[finer]
                        if (other is not None and np.array_equal(other[0], mesh[0])
                                and np.array_equal(other[1], mesh[1])):
                            same = finer
                            break
                out.append(same)
            hit = tuple(out)
            self._canonical[key] = hit
        return hit

    def canonical(self, items: CellSet) -> CellSet:
        """The set with each level replaced by the finest level of the feature whose mesh is identical
        (the map's planes mostly have a medium mesh equal to the fine one): the same geometry, labelled
        by its finest level, so a client holding it at one level knows it holds it at the other."""
        features, levels = items
        table = [self.canonical_levels(f) for f in np.asarray(features).tolist()]
        out = np.array([t[int(lv)] for t, lv in zip(table, np.asarray(levels).tolist(), strict=True)], np.uint8)
        return np.asarray(features), out

    def encoded(self, feature: int, level: int) -> EncodedMesh:
        key = (int(feature), int(level))
        hit = self._encoded.get(key)
        if hit is None:
            lod = LEVELS[key[1]]
            try:
                v, f = self.meshes[lod][key[0]]
            except KeyError:
                raise InputError(f"feature {key[0]} has no {lod} mesh in the map's mesh store",
                                 code="invalid_meshes", details={"feature": key[0], "lod": lod}) from None
            hit = encode_mesh(_Item(key[0], lod, v, f), self.center_gltf, quantize=self.quantize)
            self._encoded[key] = hit
        return hit

    def glb(self, items: CellSet) -> bytes:
        """The GLB of a set (ascending features; an empty set gives a valid empty GLB)."""
        features, levels = items
        order = np.argsort(np.asarray(features), kind="stable")
        parts = [self.encoded(features[i], levels[i]) for i in order]
        return assemble_mesh_glb(parts, self.center_gltf, double_sided=self.double_sided, generator=self.generator)


class ContentEntry(NamedTuple):
    """A content file: its name (hash), raw and gzip sizes and how many meshes it holds. (A named tuple:
    an index of a district holds a million of them.)"""

    file: str
    bytes: int
    gzip_bytes: int
    features: int


@dataclass
class CellContentIndex:
    """What :func:`write_cell_content` wrote, as read back by :func:`load_cell_content`."""

    root: Path
    cells: list[ContentEntry]
    deltas: dict[tuple[int, int], ContentEntry]
    center: list[float] = field(default_factory=list)
    totals: dict[str, Any] = field(default_factory=dict)
    #: the upgrade deltas (:func:`upgrade_set`); None for content written before they existed
    upgrades: dict[tuple[int, int], ContentEntry] | None = None
    #: the meshes are KHR_mesh_quantization (False for content written before it was an option)
    quantized: bool = False
    #: the content roots of earlier versions of the map holding the files that ``root`` does not (a
    #: later version stores only the files new to it), searched in order after ``root``
    file_roots: list[Path] = field(default_factory=list)

    @property
    def key(self) -> str:
        """The root as a string (a cheap cache key)."""
        return str(self.root)

    def path(self, entry: ContentEntry, encoding: str = "gzip") -> Path:
        """The file of ``entry`` in ``encoding`` (gzip: always there; identity: only in content
        written before only the gzip coding was stored), in ``root`` or else the first of
        ``file_roots`` that holds it."""
        suffix = {"identity": ".glb", "gzip": ".glb.gz"}[encoding]
        own = self.root / CONTENT_FILES / f"{entry.file}{suffix}"
        if self.file_roots and not own.exists():
            k = self.find(entry.file, suffix)
            if k is not None:
                return self.roots[k] / CONTENT_FILES / f"{entry.file}{suffix}"
        return own

    @property
    def roots(self) -> list[Path]:
        """``root``, then ``file_roots``: where the files of the entries are."""
        return [self.root, *self.file_roots]

    def find(self, name: str, suffix: str = ".glb.gz") -> int | None:
        """The index in :attr:`roots` of the first root holding the file ``name``, None when none does."""
        for k, r in enumerate(self.roots):
            if os.path.exists(f"{r}/{CONTENT_FILES}/{name}{suffix}"):
                return k
        return None

    def holder(self, name: str) -> int:
        """The index in :attr:`roots` of the root holding ``name``, a file of this index's entries
        (without a look at the disk when the content has no other roots)."""
        if not self.file_roots:
            return 0
        k = self.find(name)
        return 0 if k is None else k

    def read(self, entry: ContentEntry, encoding: str = "identity") -> bytes:
        """The bytes of ``entry`` in ``encoding`` (identity: the GLB; gzip: as stored)."""
        if encoding == "gzip":
            return self.path(entry, "gzip").read_bytes()
        if encoding != "identity":
            raise ValueError(f"stored codings are identity and gzip, not {encoding!r}")
        raw = self.path(entry, "identity")
        if raw.exists():
            return raw.read_bytes()
        return gzip.decompress(self.path(entry, "gzip").read_bytes())


def _entries(doc: Mapping[str, list]) -> list[ContentEntry]:
    cols = [doc["file"], doc["bytes"], doc["gzip_bytes"], doc["features"]]
    if len({len(c) for c in cols}) != 1:
        raise InputError("the content index's columns differ in length", code="invalid_cell_content")
    return list(map(ContentEntry, *cols))  # the index's numbers are JSON integers already


def load_cell_content(root: Path) -> CellContentIndex:
    """Read ``root/index.json`` (see the module doc). Raises FileNotFoundError when absent."""
    root = Path(root)
    doc = json.loads((root / CONTENT_INDEX).read_text(encoding="utf-8"))
    if doc.get("version") != INDEX_VERSION:
        raise InputError(f"{root}/index.json has version {doc.get('version')}, expected {INDEX_VERSION}",
                         code="invalid_cell_content")
    cells = _entries(doc["cells"])

    def pairs(cols: Mapping[str, list]) -> dict[tuple[int, int], ContentEntry]:
        return dict(zip(zip(cols["from"], cols["to"], strict=True), _entries(cols), strict=True))

    return CellContentIndex(root=root, cells=cells, deltas=pairs(doc["deltas"]), center=doc.get("center", []),
                            totals=doc.get("totals", {}),
                            upgrades=pairs(doc["upgrades"]) if "upgrades" in doc else None,
                            quantized=bool(doc.get("quantized", False)),
                            file_roots=[Path(os.path.normpath(root / r)) for r in doc.get("file_roots", [])])


def _encode(encoder: SetEncoder, items: CellSet) -> tuple[str, int, bytes, int, int]:
    data = encoder.glb(items)
    gz = gzip_bytes(data)
    return content_name(data), len(data), gz, len(gz), len(items[0])


def set_key(items: CellSet) -> bytes:
    """The identity of a set: its (feature, level) items in ascending features, as bytes."""
    f, lev = np.asarray(items[0], np.int64), np.asarray(items[1], np.int64)
    order = np.argsort(f, kind="stable")
    return item_keys(f[order], lev[order]).tobytes()


#: what a content file is known as without encoding it: set key -> its entry (:func:`known_files`)
KnownFiles = Mapping[bytes, ContentEntry]


def known_files(index: CellContentIndex, sets: Sequence[CellSet], neighbors: Sequence[Sequence[int]],
                exclude: Sequence[int] = (), cells: Sequence[int] | None = None) -> dict[bytes, ContentEntry]:
    """Every file of ``index`` (an earlier version's content; ``sets`` and ``neighbors`` its cells') by
    the key (:func:`set_key`) of the set it encodes: cells, deltas and upgrades, except those holding a
    feature of ``exclude`` (features whose meshes changed since). A set of a later version with the same
    key and the same meshes encodes to the same bytes, so the entry can be reused as it is. ``cells``:
    only the files of these cells and of their deltas and upgrades (where a later version's cells to
    encode were; None: every cell). (The sets are small: plain Python sets here are several times
    faster than numpy's per-call costs.)"""
    bad = {int(f) for f in exclude}
    nl = len(LEVELS)
    which = range(len(sets)) if cells is None else sorted({int(c) for c in cells})
    needed = set(which)
    for c in which:
        needed.update(neighbors[c])
    level_of = {c: dict(zip(np.asarray(sets[c][0]).tolist(), np.asarray(sets[c][1]).tolist(), strict=True))
                for c in sorted(needed)}

    def key(items: list[int]) -> bytes:
        return np.array(sorted(items), np.int64).tobytes()

    out: dict[bytes, ContentEntry] = {}
    for c in which:
        own = level_of[c]
        if bad.isdisjoint(own):
            out.setdefault(key([f * nl + lv for f, lv in own.items()]), index.cells[c])
        for j in neighbors[c]:
            dst = level_of[j]
            d = index.deltas.get((c, j))
            if d is not None:  # items of dst missing from own: a feature own lacks or holds at another level
                items = [f for f, lv in dst.items() if own.get(f) != lv]
                if bad.isdisjoint(items):
                    out.setdefault(key([f * nl + dst[f] for f in items]), d)
            u = None if index.upgrades is None else index.upgrades.get((c, j))
            if u is not None:  # items of dst own does not cover: lacks it, or holds it coarser (larger index)
                items = [f for f, lv in dst.items() if f not in own or own[f] > lv]
                if bad.isdisjoint(items):
                    out.setdefault(key([f * nl + dst[f] for f in items]), u)
    return out


def encode_chunk(job: tuple) -> list[list[tuple[str, int, bytes | None, int, int]]]:
    """Encode a chunk of cells: ``job = (meshes, center, double_sided, quantize, [(set, [neighbour sets])][,
    known])``. Per cell: (name, raw bytes, gzip or None, gzip bytes, meshes) of the cell GLB, then of the
    delta to each neighbour, then of the upgrade to each neighbour; a set ``known`` holds (a
    :data:`KnownFiles`) is not encoded: its entry is returned with no bytes. A module-level function of
    plain data, so an executor can run it in another process."""
    meshes, center, double_sided, quantize, work, *rest = job
    known = rest[0] if rest else None
    return _encode_work(SetEncoder(meshes, center=center, double_sided=double_sided, quantize=quantize), work, known)


def mesh_token(meshes: MeshStore, center: np.ndarray, double_sided: bool, quantize: bool) -> str:
    """A content hash of an encoder's inputs (names the encoder a worker keeps between chunks)."""
    h = hashlib.sha1(repr((np.asarray(center, np.float64).tolist(), bool(double_sided), bool(quantize))).encode())
    for lod in sorted(meshes):
        for feature in sorted(meshes[lod]):
            v, f = meshes[lod][feature]
            h.update(f"{lod}/{feature}/{np.shape(v)}/{np.shape(f)}".encode())
            h.update(np.ascontiguousarray(v).tobytes())
            h.update(np.ascontiguousarray(f).tobytes())
    return h.hexdigest()


_ENCODERS: dict[str, SetEncoder] = {}


def encode_cells(shared: tuple, work: list) -> list[list[tuple[str, int, bytes | None, int, int]]]:
    """:func:`encode_chunk` with the encoder's inputs apart: ``shared = (token, meshes, center, double_sided,
    quantize[, known])`` (sent once per worker, ``token`` from :func:`mesh_token`), ``work`` the chunk's
    ``[(set, [neighbour sets])]``. The encoder (and every mesh it encoded) is kept for the next chunk."""
    token, meshes, center, double_sided, quantize, *rest = shared
    encoder = _ENCODERS.get(token)
    if encoder is None:
        encoder = SetEncoder(meshes, center=center, double_sided=double_sided, quantize=quantize)
        _ENCODERS.clear()
        _ENCODERS[token] = encoder
    return _encode_work(encoder, work, rest[0] if rest else None)


def _encode_work(encoder: SetEncoder, work: list, known: KnownFiles | None = None
                 ) -> list[list[tuple[str, int, bytes | None, int, int]]]:
    def one(items: CellSet) -> tuple[str, int, bytes | None, int, int]:
        if known:
            e = known.get(set_key(items))
            if e is not None:
                return e.file, e.bytes, None, e.gzip_bytes, e.features
        return _encode(encoder, items)

    out = []
    for own, others in work:
        deltas = [delta_set(own, other) for other in others]
        upgrades = [upgrade_set(own, other) for other in others]
        coded = [one(d) for d in deltas]
        # an upgrade is a subset of its delta: as many items means the same file
        coded_up = [c if len(u[0]) == len(d[0]) else one(u)
                    for c, d, u in zip(coded, deltas, upgrades, strict=True)]
        out.append([one(own), *coded, *coded_up])
    return out


Mapper = Callable[[Callable[[Any], Any], list], list]
#: ``map_shared(fn, items, shared, progress, each)``: ``[fn(shared, item) for item in items]`` in order,
#: with ``shared`` sent once per worker, ``progress(fraction)`` as items finish and ``each(index,
#: result)`` called in the caller's thread as each result arrives (e.g. ``workers.executor.map_items``
#: on an executor)
SharedMapper = Callable[[Callable[[Any, Any], Any], list, Any, Callable[[float], None],
                         Callable[[int, Any], None]], list]


def write_cell_content(
    out_dir: Path,
    encoder: SetEncoder,
    sets: Sequence[CellSet],
    neighbors: Sequence[Sequence[int]],
    *,
    progress: Callable[[float], None] | None = None,
    mapper: Mapper | None = None,
    map_shared: SharedMapper | None = None,
    chunk_cells: int = 64,
    chunk_sizes: Callable[[int], Sequence[int]] | None = None,
    base: CellContentIndex | None = None,
    reuse: Sequence[int | None] | None = None,
    known: KnownFiles | None = None,
) -> dict[str, Any]:
    """Write every cell GLB and every delta GLB between neighbours (both directions) into ``out_dir``.

    sets: per cell id (list index), its set; neighbors: per cell id, the ids of its neighbours.
    mapper: an order-preserving ``map(fn, items)`` to encode chunks of ``chunk_cells`` cells with
    (e.g. ``workers.executor.LocalExecutor(2).map``: processes); default: two threads here.
    map_shared: instead of ``mapper``, a :data:`SharedMapper` (the mesh store then travels once per
    worker, not with every chunk, and each worker keeps its encoded meshes between chunks).
    chunk_sizes: ``chunk_sizes(n)``, the sizes of the consecutive chunks the ``n`` cells to encode are cut
    into (summing to ``n``; e.g. ``workers.executor.guided_sizes``, shrinking at the end so the workers
    finish together); default: chunks of ``chunk_cells``. The files do not depend on the chunks.
    The directory is written as ``out_dir.partial`` and renamed over ``out_dir`` when complete.
    Writes the upgrade deltas (:func:`upgrade_set`) beside the deltas, for the same pairs.
    Returns the totals stored in the index (counts, unique files, bytes).

    base, reuse: the content of an earlier version of the map (same encoder centre and coding) and,
    per cell, the id of the cell of ``base`` whose set and meshes it has unchanged (None: changed).
    A cell whose own entry and whose neighbours' entries are all reusable (and whose pairs exist in
    ``base``) takes its cell, delta and upgrade entries from ``base`` without encoding. A file ``base``
    already holds (in its root or one of its ``file_roots``) stays there: the new index names those
    roots (``file_roots``) and the links point into them, so only new files are written. A kept
    cell with its base id, whose neighbours all kept theirs (and are as many), links its directory of
    delta and upgrade links to the base's (a relative link to its real directory) instead of linking
    each of them again.
    known: with ``base``, its files by the set they encode (:func:`known_files`): any cell, delta or
    upgrade whose set is there is that file, where it is, not encoded again.
    """
    out_dir = Path(out_dir)
    if len(sets) != len(neighbors):
        raise InputError("sets and neighbors need one entry per cell", code="invalid_parameter",
                         details={"sets": len(sets), "neighbors": len(neighbors)})
    n = len(sets)
    for c, nb in enumerate(neighbors):
        bad = [j for j in nb if not 0 <= j < n or j == c]
        if bad:
            raise InputError(f"cell {c} has neighbours {bad} that are not other cells", code="invalid_parameter")
    if mapper is None and map_shared is None:
        pool = ThreadPoolExecutor(max_workers=2)
        mapper = lambda fn, items: list(pool.map(fn, items))  # noqa: E731
    else:
        pool = None
    partial = partial_of(out_dir)
    shutil.rmtree(partial, ignore_errors=True)
    (partial / CONTENT_FILES).mkdir(parents=True)
    cell_link(partial, 0).parent.mkdir()
    files_dir = str(partial / CONTENT_FILES)
    written: dict[str, tuple[int, int]] = {}
    encoded: dict[str, int] = {}  # name -> gzip bytes, of the files this call encoded
    # the files of earlier versions stay where they are: roots[k] (k >= 0) holds a file where[name] == k,
    # the new content's own files (-1) are in files_dir; links name them relative to their directory
    roots = [] if base is None else base.roots
    where: dict[str, int] = {}
    real_out = os.path.join(os.path.realpath(out_dir.parent), out_dir.name)
    real_part = os.path.realpath(partial)
    real_cells = os.path.join(real_part, CONTENT_CELLS)
    real_pairs = os.path.join(real_cells, "0", CONTENT_TO)
    root_files = [os.path.join(os.path.realpath(r), CONTENT_FILES) for r in roots]
    own_files = os.path.join(real_part, CONTENT_FILES)
    to_files = {d: [os.path.relpath(f, d) for f in root_files] + [os.path.relpath(own_files, d)]
                for d in (real_cells, real_pairs)}  # the last (index -1): the own files

    def report(value: float) -> None:
        if progress is not None:
            progress(min(1.0, max(0.0, value)))

    if known is not None and base is None:
        raise InputError("known files need the base content they are in", code="invalid_parameter")

    def job(ids: Sequence[int]) -> tuple:
        return (encoder.meshes, encoder.center, encoder.double_sided, encoder.quantize,
                [(sets[c], [sets[j] for j in neighbors[c]]) for c in ids], known)

    def reusable(c: int) -> bool:
        if base is None or reuse is None or reuse[c] is None:
            return False
        b = reuse[c]
        for j in neighbors[c]:
            bj = reuse[j]
            if bj is None or (b, bj) not in base.deltas or base.upgrades is None or (b, bj) not in base.upgrades:
                return False
        return True

    if base is not None and (reuse is None or len(reuse) != n):
        raise InputError("reuse needs one entry per cell", code="invalid_parameter")
    kept = [c for c in range(n) if reusable(c)]
    held = set(kept)
    # a kept cell with its base id whose neighbours all kept theirs, as many as in the base: its links
    # of deltas and upgrades are the base's, so its link directory is the base's (one link to it)
    base_links: set[int] = set()
    if base is not None and reuse is not None and base.upgrades is not None:
        base_pairs: dict[int, int] = {}
        for a, _b in base.deltas:
            base_pairs[a] = base_pairs.get(a, 0) + 1
        base_links = {c for c in kept if reuse[c] == c and len(neighbors[c]) == base_pairs.get(c, 0)
                      and all(reuse[j] == j for j in neighbors[c]) and (base.root / CONTENT_CELLS / str(c)).is_dir()}
    to_encode = [c for c in range(n) if c not in held]
    sizes = ([chunk_cells] * math.ceil(len(to_encode) / chunk_cells) if chunk_sizes is None
             else [max(1, int(k)) for k in chunk_sizes(len(to_encode))])
    if sum(sizes) < len(to_encode):  # the rest in one more chunk
        sizes.append(len(to_encode) - sum(sizes))
    ends = np.cumsum([0, *sizes]).tolist()
    chunks = [to_encode[a:b] for a, b in zip(ends[:-1], ends[1:], strict=True) if a < len(to_encode)]
    before = np.cumsum([0, *[len(ids) for ids in chunks]]).tolist()  # cells in the chunks before each
    per_round = 4
    per_cell_entries: dict[int, list[ContentEntry]] = {}

    def place(c: int, entries: list[ContentEntry]) -> None:
        per_cell_entries[c] = entries
        k = len(neighbors[c])
        own = cell_link(partial, c)
        name = entries[0].file
        os.symlink(f"{to_files[real_cells][where[name]]}/{name}.glb.gz", f"{own}.gz")
        if c in base_links:  # the base's directory of c's pair links (resolved: no chains of versions)
            target = os.path.realpath(base.root / CONTENT_CELLS / str(c))  # type: ignore[union-attr]
            at = pair_link(partial, CONTENT_TO, c, 0).parent.parent
            os.symlink(os.path.relpath(target, os.path.realpath(at.parent)), at)
            return
        if not k:
            return
        for kind, part in ((CONTENT_TO, entries[1:1 + k]), (CONTENT_UPGRADE, entries[1 + k:])):
            # plain strings for the pair links (a district's version places some 10^5 of them)
            at = pair_link(partial, kind, c, 0).parent
            at.mkdir(parents=True, exist_ok=True)
            rel = to_files[real_pairs]  # every pair directory is as deep as cells/0/to
            for j, e in zip(neighbors[c], part, strict=True):
                os.symlink(f"{rel[where[e.file]]}/{e.file}.glb.gz", f"{at}/{j}.glb.gz")

    def store(name: str, raw_bytes: int, gz: bytes | None, gz_bytes: int, held_by: int | None = None) -> None:
        """Note the file ``name``; write it when no root holds it (``held_by``: the root that does, known)."""
        if name in written:
            return
        written[name] = (raw_bytes, gz_bytes)
        if held_by is None and base is not None:
            held_by = base.find(name)
        if held_by is not None:
            where[name] = held_by
            return
        if gz is None:
            raise InputError(f"content file {name} is in neither version", code="invalid_cell_content")
        with open(f"{files_dir}/{name}.glb.gz", "wb") as f:
            f.write(gz)
        where[name] = -1
        encoded[name] = len(gz)

    shared = None
    if map_shared is not None:
        per_round = 64  # rounds only bound the results held at once: no barrier every few chunks
        shared = (mesh_token(encoder.meshes, encoder.center, encoder.double_sided, encoder.quantize),
                  encoder.meshes, encoder.center, encoder.double_sided, encoder.quantize, known)

    def take(ids: Sequence[int], results: list) -> None:
        """Store and link one encoded chunk's files (in any order: the files are named by content)."""
        for c, per_cell in zip(ids, results, strict=True):
            entries = []
            for name, raw_bytes, gz, gz_bytes, count in per_cell:
                store(name, raw_bytes, gz, gz_bytes)
                entries.append(ContentEntry(name, raw_bytes, gz_bytes, count))
            place(c, entries)

    def encode_batch(batch: Sequence[Sequence[int]], r: int) -> None:
        if map_shared is None:
            assert mapper is not None  # set above when map_shared is not
            for ids, results in zip(batch, mapper(encode_chunk, [job(ids) for ids in batch]), strict=True):
                take(ids, results)
            return
        done = before[r]

        def step(f: float) -> None:
            report(0.98 * min(n, done + f * sum(len(ids) for ids in batch)) / max(n, 1))

        # each chunk is written as it arrives, while the executor encodes the others
        map_shared(encode_cells, [job(ids)[4] for ids in batch], shared, step,
                   lambda i, results: take(batch[i], results))
    cells: list[ContentEntry] = []
    deltas: list[tuple[int, int, ContentEntry]] = []
    upgrades: list[tuple[int, int, ContentEntry]] = []
    try:
        report(0.0)
        for c in kept:
            b = reuse[c]  # type: ignore[index]
            entries = [base.cells[b]]  # type: ignore[union-attr,index]
            entries += [base.deltas[(b, reuse[j])] for j in neighbors[c]]  # type: ignore[union-attr,index]
            entries += [base.upgrades[(b, reuse[j])] for j in neighbors[c]]  # type: ignore[union-attr,index]
            for e in entries:
                if e.file not in written:
                    store(e.file, e.bytes, None, e.gzip_bytes, base.holder(e.file))  # type: ignore[union-attr]
            place(c, entries)
        for r in range(0, len(chunks), per_round):
            encode_batch(chunks[r:r + per_round], r)
            report(0.98 * before[min(r + per_round, len(chunks))] / max(len(to_encode), 1))
        for c in range(n):
            entries = per_cell_entries[c]
            k = len(neighbors[c])
            cells.append(entries[0])
            deltas += [(c, j, e) for j, e in zip(neighbors[c], entries[1:1 + k], strict=True)]
            upgrades += [(c, j, e) for j, e in zip(neighbors[c], entries[1 + k:], strict=True)]
        totals = {
            "cells": n, "deltas": len(deltas), "files": len(written), "files_encoded": len(encoded),
            "gzip_bytes_encoded": int(sum(encoded.values())),
            "bytes": int(sum(b for b, _ in written.values())), "gzip_bytes": int(sum(g for _, g in written.values())),
            "cell_gzip_bytes_mean": round(float(np.mean([e.gzip_bytes for e in cells])), 1) if cells else 0.0,
            "cell_gzip_bytes_max": max((e.gzip_bytes for e in cells), default=0),
            "delta_gzip_bytes_mean": round(float(np.mean([e.gzip_bytes for _, _, e in deltas])), 1) if deltas else 0.0,
            "delta_gzip_bytes_max": max((e.gzip_bytes for _, _, e in deltas), default=0),
            "empty_deltas": sum(e.features == 0 for _, _, e in deltas),
            "upgrades": len(upgrades),
            "upgrade_gzip_bytes_mean": (round(float(np.mean([e.gzip_bytes for _, _, e in upgrades])), 1)
                                        if upgrades else 0.0),
            "empty_upgrades": sum(e.features == 0 for _, _, e in upgrades),
        }

        def columns(entries: Sequence[ContentEntry]) -> dict[str, list]:
            return {"file": [e.file for e in entries], "bytes": [e.bytes for e in entries],
                    "gzip_bytes": [e.gzip_bytes for e in entries], "features": [e.features for e in entries]}

        doc = {
            "version": INDEX_VERSION, "generator": encoder.generator, "levels": list(LEVELS),
            "center": [float(v) for v in encoder.center], "gzip_level": GZIP_LEVEL, "totals": totals,
            "quantized": encoder.quantize,
            **({"file_roots": [os.path.relpath(os.path.realpath(r), real_out) for r in roots]} if roots else {}),
            "cells": columns(cells),
            "deltas": {"from": [a for a, _, _ in deltas], "to": [b for _, b, _ in deltas],
                       **columns([e for _, _, e in deltas])},
            "upgrades": {"from": [a for a, _, _ in upgrades], "to": [b for _, b, _ in upgrades],
                         **columns([e for _, _, e in upgrades])},
        }
        (partial / CONTENT_INDEX).write_text(json.dumps(doc, separators=(",", ":")), encoding="utf-8")
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    finally:
        if pool is not None:
            pool.shutdown(wait=True)
    shutil.rmtree(out_dir, ignore_errors=True)
    partial.rename(out_dir)
    report(1.0)
    return totals


# --------------------------------------------------------------------------- tileset metadata

METADATA_SCHEMA: dict[str, Any] = {
    "id": "navtiles_cells",
    "name": "navtiles navigation cells",
    "description": "The map's navigation cells and where their content is served (docs/streaming.md).",
    "enums": {"cellKind": {"valueType": "UINT8", "values": [{"name": "ground", "value": 0},
                                                            {"name": "aerial", "value": 1}]}},
    "classes": {
        "map": {
            "description": "The tileset's navigation content.",
            "properties": {
                "cells": {"type": "SCALAR", "componentType": "UINT32", "required": True,
                          "description": "navigation cells; group i describes cell i"},
                "cellUri": {"type": "STRING", "required": True,
                            "description": "URI template of a cell GLB, relative to this tileset: {cell} is its id"},
                "deltaUri": {"type": "STRING", "required": True,
                             "description": "URI template of the delta GLB from cell {from} to its neighbour {to}"},
            },
        },
        "cell": {
            "description": "A navigation cell: an axis-aligned box of free space in the map-local frame (metres).",
            "properties": {
                "id": {"type": "SCALAR", "componentType": "UINT32", "required": True},
                "kind": {"type": "ENUM", "enumType": "cellKind", "required": True},
                "min": {"type": "VEC3", "componentType": "FLOAT64", "required": True},
                "max": {"type": "VEC3", "componentType": "FLOAT64", "required": True},
                "neighbors": {"type": "SCALAR", "componentType": "UINT32", "array": True,
                              "description": "cells sharing a face with this one (a delta GLB exists to each)"},
                "features": {"type": "SCALAR", "componentType": "UINT32", "required": True,
                             "description": "meshes in the cell GLB: every potentially visible feature"},
                "gzipBytes": {"type": "SCALAR", "componentType": "UINT32", "required": True,
                              "description": "size of the cell GLB as served with Content-Encoding: gzip"},
            },
        },
    },
}
CELL_URI = "cells/{cell}.glb"
DELTA_URI = "cells/{from}/to/{to}.glb"


def add_cell_metadata(tileset_path: Path, cells: Sequence[Mapping[str, Any]], entries: Sequence[ContentEntry]) -> None:
    """Describe the navigation cells in a 3D Tiles 1.1 tileset with metadata (no extension): the schema
    :data:`METADATA_SCHEMA`, a tileset ``metadata`` entity of class ``map`` and one ``groups`` entity of
    class ``cell`` per cell (group i is cell i). Rewrites ``tileset_path`` atomically (.part + rename);
    any previous navtiles metadata is replaced.

    cells: per cell id, ``{"id", "kind", "min", "max", "neighbors"}``; entries: their cell GLBs.
    """
    tileset_path = Path(tileset_path)
    doc = json.loads(tileset_path.read_text(encoding="utf-8"))
    doc["schema"] = METADATA_SCHEMA
    doc["metadata"] = {"class": "map", "properties": {"cells": len(cells), "cellUri": CELL_URI,
                                                      "deltaUri": DELTA_URI}}
    groups = []
    for c, e in zip(cells, entries, strict=True):
        props: dict[str, Any] = {"id": int(c["id"]), "kind": str(c["kind"]),
                                 "min": [float(v) for v in c["min"]], "max": [float(v) for v in c["max"]],
                                 "features": e.features, "gzipBytes": e.gzip_bytes}
        if c["neighbors"]:
            props["neighbors"] = [int(j) for j in c["neighbors"]]
        groups.append({"class": "cell", "properties": props})
    if groups:
        doc["groups"] = groups
    else:
        doc.pop("groups", None)
    tmp = tileset_path.with_name(tileset_path.name + ".part")
    tmp.write_bytes(json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8"))
    os.replace(tmp, tileset_path)
