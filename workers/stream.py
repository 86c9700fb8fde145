"""Stream plans: the cells a flight path crosses and the bytes streaming their content costs.

:func:`split_path` cuts a polyline (N, 3) into the cells it crosses by exact segment/box intersection
(slab method): the visits are the path's stretches inside each cell, in order. Stretches in no cell
(through geometry, below the ground, above the ceiling) are skipped and measured (``outside_m``);
so are path points in no cell (``skipped_points``). A path that meets no cell is an error.

:func:`plan_stream` prices the visits: the first cell's GLB before take-off, then at every cell
change what the client downloads, by ``deltas``:

- ``exact``: the delta GLB ``from → to`` (or the whole cell GLB of ``to`` when the two are not
  neighbours, e.g. a path through the edge between two cells, or resuming after a stretch outside
  every cell);
- ``upgrade``: the upgrade GLB ``from → to`` (only what ``from``'s set does not cover: a client that
  holds a finer level keeps it), with the same whole-cell fallback;
- ``cached``: the client keeps everything it received during the flight and downloads, on entering
  any cell, only the items it does not cover yet (``tiles.cells.missing_set``, the GLB the missing
  route encodes for it). With ``lookahead_s`` > 0 each of those downloads (and the first one) also
  covers the cells the path enters within that many seconds, each feature at the finest level any
  of them wants (``tiles.cells.finest_set``; the missing route's ``ahead``): the content arrives
  before the drone needs it, and a feature it will soon want finer is not sent coarse first;
- ``planned``: the same client on a route it knows (a planned mission): each download asks for the
  entered cell's items at the finest level any later cell of the path wants them
  (``tiles.cells.route_levels``; the missing route's ``route``), so no item is sent twice. Its bytes
  are the path's union up to per-file overhead.

With ``refill_s`` (0 ≤ refill_s ≤ lookahead_s) the ``cached`` or ``planned`` client buffers like a
video player: it downloads only when what it holds covers less than ``refill_s`` seconds of the path
ahead (or not the cell it enters), and then fills the buffer to ``lookahead_s`` ahead in one download.
A cell entered with nothing due is a ``held`` transition of 0 bytes (no request). Fewer, larger files
save the per-file overhead: a planned client with a long buffer sends close to the path's union.

Sizes come from a :class:`Sizes` source: :class:`IndexSizes` reads the served files' gzip sizes from
the content index (LOD ``auto``), :class:`EncodedSizes` encodes the GLBs of any sets (a forced LOD,
or the missing items of a held set) with the same encoder and gzip settings and caches the sizes.

:func:`price_strategies` adds what two ways of sending before take-off would cost for the same path:
the whole map, and the path's union (the lower bound), and names the cheapest.

:func:`auto_paths` derives the two reference paths of the streaming report (docs/streaming.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from schemas.errors import ConflictError, UnprocessableError
from tiles.cells import (
    LEVELS,
    CellContentIndex,
    CellSet,
    SetEncoder,
    delta_set,
    finest_set,
    missing_set,
    upgrade_set,
)
from tiles.compress import gzip_bytes
from tiles.tolerance import tol


@dataclass
class Visit:
    """The path's time in one cell: arc length (m) where it enters and where it last leaves."""

    cell: int
    s_in: float
    s_out: float


@dataclass
class PathSplit:
    visits: list[Visit]
    length_m: float
    outside_m: float
    skipped_points: int
    vertex_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _segment_intervals(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cell indices, t_in, t_out) of the boxes ``lo, hi`` (C, 3) the segment p0→p1 passes through
    over a positive length, t in [0, 1] along the segment, sorted by t_in. A segment running in a
    box face plane belongs to the box on the face's upper side (half-open boxes, as locate)."""
    d = p1 - p0
    t_in = np.zeros(len(lo))
    t_out = np.ones(len(lo))
    for a in range(3):
        if d[a] == 0.0:
            inside = (lo[:, a] <= p0[a]) & (p0[a] < hi[:, a])
            t_in = np.where(inside, t_in, np.inf)
            t_out = np.where(inside, t_out, -np.inf)
            continue
        ta = (lo[:, a] - p0[a]) / d[a]
        tb = (hi[:, a] - p0[a]) / d[a]
        t_in = np.maximum(t_in, np.minimum(ta, tb))
        t_out = np.minimum(t_out, np.maximum(ta, tb))
    length = float(np.linalg.norm(d))
    hit = np.flatnonzero((t_out - t_in) * length > tol.length)
    order = np.argsort(t_in[hit], kind="stable")
    hit = hit[order]
    return hit, t_in[hit], t_out[hit]


def split_path(lo: np.ndarray, hi: np.ndarray, path: np.ndarray,
               ids: Sequence[int] | np.ndarray | None = None) -> PathSplit:
    """The cells (boxes ``lo``, ``hi`` (C, 3), ids ``ids`` or 0..C-1) the polyline ``path`` (N, 3) crosses.

    Consecutive stretches in the same cell are merged (also across a stretch in no cell). Raises UnprocessableError
    (``path_outside_cells``) when the path meets no cell, ``invalid_path`` when it has no length.
    """
    lo = np.asarray(lo, np.float64).reshape(-1, 3)
    hi = np.asarray(hi, np.float64).reshape(-1, 3)
    p = np.asarray(path, np.float64).reshape(-1, 3)
    ids_arr = np.arange(len(lo)) if ids is None else np.asarray(ids)
    if len(p) < 2 or not np.isfinite(p).all():
        raise UnprocessableError("a path needs at least two finite points", code="invalid_path")
    seg_len = np.linalg.norm(np.diff(p, axis=0), axis=1)
    length = float(seg_len.sum())
    if length <= 0.0:
        raise UnprocessableError("the path has no length: its points coincide", code="invalid_path")
    vertex_s = np.concatenate([[0.0], np.cumsum(seg_len)])
    visits: list[Visit] = []
    covered_s: list[tuple[float, float]] = []  # every stretch inside a cell, in order
    inside = 0.0
    for k in range(len(p) - 1):
        if seg_len[k] == 0.0:
            continue
        a, b = p[k], p[k + 1]
        near = np.flatnonzero((lo <= np.maximum(a, b)).all(axis=1) & (hi >= np.minimum(a, b)).all(axis=1))
        cells, t0, t1 = _segment_intervals(a, b, lo[near], hi[near])
        for c, u, v in zip(near[cells], t0, t1, strict=True):
            s_in, s_out = vertex_s[k] + u * seg_len[k], vertex_s[k] + v * seg_len[k]
            inside += s_out - s_in
            covered_s.append((s_in, s_out))
            cid = int(ids_arr[c])
            if visits and visits[-1].cell == cid:  # also after a stretch outside: the cell is still held
                visits[-1].s_out = max(visits[-1].s_out, s_out)
            else:
                visits.append(Visit(cid, float(s_in), float(s_out)))
    if not visits:
        raise UnprocessableError("the path enters no navigation cell; GET /api/maps/{map_id}/cells lists them",
                                 code="path_outside_cells")
    s_in = np.array([a for a, _ in covered_s])
    s_out = np.array([b for _, b in covered_s])
    j = np.searchsorted(s_in, vertex_s + tol.contain, side="right") - 1
    covered = (j >= 0) & (vertex_s <= s_out[np.clip(j, 0, None)] + tol.contain)
    return PathSplit(visits=visits, length_m=length, outside_m=max(0.0, length - inside),
                     skipped_points=int((~covered).sum()), vertex_s=vertex_s)


DELTA_MODES = ("exact", "upgrade", "cached", "planned")


class Sizes(Protocol):
    """Bytes sent for a cell GLB, a delta GLB and an upgrade GLB (None: no such file)."""

    def cell(self, cell: int) -> int: ...

    def delta(self, src: int, dst: int) -> int | None: ...

    def upgrade(self, src: int, dst: int) -> int | None: ...


class IndexSizes:
    """The gzip sizes of the served files (LOD ``auto``), from the content index."""

    def __init__(self, index: CellContentIndex):
        self.index = index

    def cell(self, cell: int) -> int:
        return self.index.cells[cell].gzip_bytes

    def delta(self, src: int, dst: int) -> int | None:
        e = self.index.deltas.get((src, dst))
        return None if e is None else e.gzip_bytes

    def upgrade(self, src: int, dst: int) -> int | None:
        if self.index.upgrades is None:
            raise ConflictError("this map's cell content has no upgrade deltas (built before they existed); "
                                "build its navigation stage again", code="upgrades_not_built")
        e = self.index.upgrades.get((src, dst))
        return None if e is None else e.gzip_bytes


class EncodedSizes:
    """The gzip sizes of the GLBs of arbitrary sets (e.g. every feature forced to one LOD), encoded
    on demand with the served files' encoder and cached. ``neighbors``: per cell, its neighbours.
    ``whole_meshes``: the map's features whole (``workers.pipeline.load_meshes``) when the encoder's store
    holds pieces (tiles/pieces.py): the whole map is priced as one GLB of whole features."""

    def __init__(self, encoder: SetEncoder, sets: Sequence[CellSet], neighbors: Sequence[Sequence[int]],
                 whole_meshes: Any = None):
        self.encoder = encoder
        self.whole_encoder = encoder if whole_meshes is None else SetEncoder(
            whole_meshes, center=encoder.center, double_sided=encoder.double_sided, quantize=encoder.quantize)
        self.sets = sets
        self.neighbors = [set(n) for n in neighbors]
        self._cache: dict[tuple[int, int], int] = {}
        self._whole: dict[tuple[str, int], int] = {}

    def _size(self, items: CellSet) -> int:
        return len(gzip_bytes(self.encoder.glb(items)))

    def items(self, items: CellSet) -> int:
        """The gzip size of the GLB of any set (not cached)."""
        return self._size(items)

    def whole(self, level: int) -> int:
        """The gzip size of one GLB of every feature of the encoder's store at ``level`` (a LEVELS
        index), cached: the whole map sent at once."""
        key = ("whole", int(level))
        if key not in self._whole:
            everything = np.array(sorted(self.whole_encoder.meshes[LEVELS[int(level)]]), np.int64)
            glb = self.whole_encoder.glb((everything, np.full(len(everything), int(level), np.uint8)))
            self._whole[key] = len(gzip_bytes(glb))
        return self._whole[key]

    def cell(self, cell: int) -> int:
        key = (cell, cell)
        if key not in self._cache:
            self._cache[key] = self._size(self.sets[cell])
        return self._cache[key]

    def delta(self, src: int, dst: int) -> int | None:
        if dst not in self.neighbors[src]:
            return None
        key = (src, dst)
        if key not in self._cache:
            self._cache[key] = self._size(delta_set(self.sets[src], self.sets[dst]))
        return self._cache[key]

    def upgrade(self, src: int, dst: int) -> int | None:
        if dst not in self.neighbors[src]:
            return None
        key = (-1 - src, dst)
        if key not in self._cache:
            self._cache[key] = self._size(upgrade_set(self.sets[src], self.sets[dst]))
        return self._cache[key]


# --------------------------------------------------------------------------- across map versions


def stale_features(held: Any, current: Any) -> set[int]:
    """The features whose geometry a client holding an earlier version's meshes (``held``, a mesh store
    ``{lod: {feature: (vertices, faces)}}``) must drop for ``current``'s: a mesh of the feature at some
    level that ``current`` lacks (the feature was removed) or has with other vertices or faces (it moved
    or changed shape). Features whose meshes are the same at every level stay valid."""
    out: set[int] = set()
    for lod in LEVELS:
        now = current.get(lod, {})
        for feature, (v, f) in held.get(lod, {}).items():
            other = now.get(feature)
            if other is None or not (np.array_equal(v, other[0]) and np.array_equal(f, other[1])):
                out.add(int(feature))
    return out


def since_items(held: CellSet, dst: CellSet, stale: set[int]) -> tuple[CellSet, list[int]]:
    """What a client holding ``held`` (a cell's set in an earlier version) lacks for ``dst`` (the cell's set
    now) when the features ``stale`` changed geometry in between (:func:`stale_features`): (the items to
    send, ascending features; the held features to drop, ascending). Dropped are the held features that
    are stale (removed, or replaced by the new geometry sent); sent are the items of ``dst`` that the rest
    of ``held`` does not cover (``tiles.cells.missing_set``: new features, a finer level, and every stale
    feature ``dst`` has)."""
    f, lev = np.asarray(held[0], np.int64), np.asarray(held[1], np.uint8)
    bad = np.isin(f, np.fromiter(stale, np.int64, len(stale))) if stale else np.zeros(len(f), bool)
    removed = sorted({int(x) for x in f[bad]})
    need = missing_set((f[~bad], lev[~bad]), dst)
    return need, removed


def since_glb(encoder: SetEncoder, need: CellSet, removed: Sequence[int], since: int, version: int) -> bytes:
    """The ``?since=`` GLB: the items ``need`` as any cell GLB encodes them, and in the glTF's root
    ``extras`` ``{"removed": [feature ids to drop], "since": held version, "version": current}``."""
    from tiles.glb import assemble_glb, read_glb

    doc, binary = read_glb(encoder.glb(need))
    doc["extras"] = {"removed": [int(f) for f in removed], "since": int(since), "version": int(version)}
    return assemble_glb(doc, binary)


class SinceSizes:
    """Bytes of moving a client's cells from an earlier version's content to the current one (the
    ``?since=`` cell GLBs, gzip), encoded on demand with the current content's encoder and cached.

    held: per cell id, its set in the earlier version (cells that version lacks: nothing held);
    current: the current version's :class:`EncodedSizes`; stale: :func:`stale_features`."""

    def __init__(self, held: Sequence[CellSet], current: EncodedSizes, stale: set[int], since: int, version: int):
        self.held = held
        self.current = current
        self.stale = stale
        self.since = since
        self.version = version
        self._cache: dict[int, int] = {}

    def items(self, cell: int) -> tuple[CellSet, list[int]]:
        empty: CellSet = (np.zeros(0, np.int64), np.zeros(0, np.uint8))
        held = self.held[cell] if cell < len(self.held) else empty
        return since_items(held, self.current.sets[cell], self.stale)

    def cell(self, cell: int) -> int:
        if cell not in self._cache:
            need, removed = self.items(cell)
            data = since_glb(self.current.encoder, need, removed, self.since, self.version)
            self._cache[cell] = len(gzip_bytes(data))
        return self._cache[cell]


def _planned_sets(sets: Sequence[CellSet], visits: Sequence[Any]) -> list[CellSet]:
    """Per visit, its cell's set with each feature at the finest level that visit or any later one wants
    (``tiles.cells.route_levels`` of the rest of the path), by one backward pass."""
    finest: dict[int, int] = {}
    out: list[CellSet] = []
    for v in reversed(visits):
        f, lev = sets[v.cell]
        fl = np.asarray(f, np.int64).tolist()
        levels = []
        for x, lv in zip(fl, np.asarray(lev).tolist(), strict=True):
            best = min(lv, finest.get(x, lv))
            finest[x] = best
            levels.append(best)
        out.append((np.asarray(f, np.int64), np.asarray(levels, np.uint8)))
    return out[::-1]


def _union(a: CellSet, b: CellSet) -> CellSet:
    return np.concatenate([a[0], b[0]]).astype(np.int64), np.concatenate([a[1], b[1]]).astype(np.uint8)


def plan_stream(split: PathSplit, sizes: Sizes, speed_mps: float, *, lod: str = "auto",
                full_cells: bool = False, deltas: str = "exact", lookahead_s: float = 0.0,
                refill_s: float | None = None, since: SinceSizes | None = None) -> dict:
    """The stream plan of a split path (the wire form of ``schemas.stream.StreamPlan``).

    full_cells: every transition downloads the whole cell GLB of ``to`` (no deltas), the baseline.
    deltas: ``exact``, ``upgrade`` or ``cached`` (module doc); ``cached`` needs an
    :class:`EncodedSizes` (it encodes the missing items of the set held so far).
    lookahead_s: with ``cached``, each download also covers the cells entered within that many
    seconds after it. The transition's ``ahead`` (for the first download ``initial_ahead``) lists
    those that no earlier download covered: the rest are held already, so the missing route with
    that ``ahead`` answers exactly what the whole window lacks, and the lists add up to one entry per
    visit.
    refill_s: with ``lookahead_s``, download only when the content held covers less than this many
    seconds ahead (module doc); the transitions with nothing due are ``held``, 0 bytes. None: a
    download on every cell entered (possibly empty), as without it.
    since: a client that holds an earlier version's content of every cell of the path (it flew or
    cached them before the current version was published): each cell, on its first entry (the first
    one before take-off), costs its ``?since=`` GLB (:class:`SinceSizes`: what that content lacks for
    the current version), a cell entered again nothing (kind ``since`` either way). ``deltas`` and
    ``lookahead_s`` do not apply then.
    """
    if not (np.isfinite(speed_mps) and speed_mps > 0):
        raise UnprocessableError("speed_mps must be a positive number", code="invalid_speed")
    if deltas not in DELTA_MODES:
        raise UnprocessableError(f"deltas must be one of {DELTA_MODES}", code="invalid_deltas")
    if not (np.isfinite(lookahead_s) and lookahead_s >= 0):
        raise UnprocessableError("lookahead_s must be a number of seconds, 0 or more", code="invalid_lookahead")
    if lookahead_s > 0 and (deltas not in ("cached", "planned") or full_cells):
        raise UnprocessableError("lookahead_s needs deltas: cached or planned (a client that keeps what it "
                                 "received)", code="invalid_lookahead", details={"deltas": deltas})
    if refill_s is not None and not (np.isfinite(refill_s) and 0 <= refill_s <= lookahead_s and lookahead_s > 0):
        raise UnprocessableError("refill_s needs lookahead_s > 0 and lies in [0, lookahead_s]: the buffer is "
                                 "refilled when it covers less than refill_s seconds ahead", code="invalid_refill",
                                 details={"refill_s": refill_s, "lookahead_s": lookahead_s})
    visits = split.visits
    t_in = [v.s_in / speed_mps for v in visits]

    covered = 0  # the last visit a download covered (the lookahead's window end so far)

    def ahead(k: int) -> list[int]:
        """The cells of the visits after ``k`` entered within ``lookahead_s`` of visit ``k`` that no
        earlier download covered, in order (the window's new end); moves ``covered`` past them."""
        nonlocal covered
        start = max(covered, k) + 1
        end = start
        while end < len(visits) and t_in[end] <= t_in[k] + lookahead_s:
            end += 1
        covered = max(covered, k, end - 1)
        return [visits[j].cell for j in range(start, end)]

    def due(k: int) -> bool:
        """With ``refill_s``: whether visit ``k`` must download (its cell, or a visit entered within
        ``refill_s`` of it, is not covered yet)."""
        if refill_s is None or covered < k:
            return True
        return covered + 1 < len(visits) and t_in[covered + 1] <= t_in[k] + refill_s

    transitions: list[dict[str, Any]] = []
    if since is not None:
        upgraded = {visits[0].cell}
        initial = since.cell(visits[0].cell)
        for k, (a, b) in enumerate(zip(visits, visits[1:], strict=False), start=1):
            first = b.cell not in upgraded
            upgraded.add(b.cell)
            transitions.append({"t_s": round(t_in[k], 6), "from": a.cell, "to": b.cell,
                                "bytes": int(since.cell(b.cell)) if first else 0, "kind": "since", "ahead": []})
        total = initial + sum(t["bytes"] for t in transitions)
        duration = round(split.length_m / speed_mps, 6)
        return {"cells": [v.cell for v in visits], "initial_bytes": int(initial), "transitions": transitions,
                "total_bytes": int(total), "duration_s": duration,
                "mean_bandwidth_bps": round(total / duration, 3), "lod": lod, "deltas": deltas,
                "speed_mps": float(speed_mps), "length_m": round(split.length_m, 6),
                "outside_m": round(split.outside_m, 6), "skipped_points": split.skipped_points, "encoding": "gzip",
                "lookahead_s": 0.0, "refill_s": None, "initial_ahead": [], "since_version": since.since}
    held: CellSet | None = None
    initial_ahead: list[int] = []
    want: Sequence[CellSet] = []
    if deltas in ("cached", "planned") and not full_cells:
        if not isinstance(sizes, EncodedSizes):
            raise TypeError(f"deltas={deltas!r} prices encoded sets: pass an EncodedSizes")
        # per visit, what is asked for when it is entered: its cell's set, planned: at the finest level
        # of each feature over the rest of the path (the missing route's route)
        want = [sizes.sets[v.cell] for v in visits] if deltas == "cached" else _planned_sets(sizes.sets, visits)
        if lookahead_s > 0:
            initial_ahead = ahead(0)
            held = finest_set([want[j] for j in range(covered + 1)])
            initial = sizes.items(held)
        elif deltas == "planned":
            held = want[0]
            initial = sizes.items(held)
        else:
            held = sizes.sets[visits[0].cell]
            initial = sizes.cell(visits[0].cell)
    else:
        initial = sizes.cell(visits[0].cell)
    for k, (a, b) in enumerate(zip(visits, visits[1:], strict=False), start=1):
        if held is not None:
            assert isinstance(sizes, EncodedSizes)
            if not due(k):
                transitions.append({"t_s": round(t_in[k], 6), "from": a.cell, "to": b.cell,
                                    "bytes": 0, "kind": "held", "ahead": []})
                continue
            # the cells still in the window are covered already (held covers every earlier window),
            # so the cell entered and the window's new cells give exactly what the whole window lacks
            start = max(covered, k) + 1
            later = ahead(k) if lookahead_s > 0 else []
            need = missing_set(held, finest_set([want[k], *(want[j] for j in range(start, start + len(later)))]))
            held = _union(held, need)
            transitions.append({"t_s": round(t_in[k], 6), "from": a.cell, "to": b.cell,
                                "bytes": int(sizes.items(need)), "kind": "missing", "ahead": later})
            continue
        if full_cells:
            size = None
        elif deltas == "upgrade":
            size = sizes.upgrade(a.cell, b.cell)
        else:
            size = sizes.delta(a.cell, b.cell)
        kind = "upgrade" if deltas == "upgrade" else "delta"
        if size is None:
            size, kind = sizes.cell(b.cell), "cell"
        transitions.append({"t_s": round(t_in[k], 6), "from": a.cell, "to": b.cell,
                            "bytes": int(size), "kind": kind, "ahead": []})
    total = initial + sum(t["bytes"] for t in transitions)
    duration = round(split.length_m / speed_mps, 6)
    plan = {"cells": [v.cell for v in visits], "initial_bytes": int(initial), "transitions": transitions,
            "total_bytes": int(total), "duration_s": duration,
            "mean_bandwidth_bps": round(total / duration, 3), "lod": lod,
            "deltas": deltas, "speed_mps": float(speed_mps),
            "length_m": round(split.length_m, 6), "outside_m": round(split.outside_m, 6),
            "skipped_points": split.skipped_points, "encoding": "gzip",
            "lookahead_s": float(lookahead_s), "initial_ahead": initial_ahead,
            "refill_s": None if refill_s is None else float(refill_s)}
    return plan


# --------------------------------------------------------------------------- strategies

#: the strategies a plan prices besides itself, in the order ties are broken (``stream`` first)
STRATEGIES = ("stream", "path_union", "whole_map")


def path_union(split: PathSplit, sets: Sequence[CellSet]) -> CellSet:
    """The union of the sets of the cells the path visits, each feature once at the finest level any
    of them wants (``tiles.cells.finest_set``): what any client flying the path must hold by its end."""
    return finest_set([sets[c] for c in dict.fromkeys(v.cell for v in split.visits)])


def price_strategies(plan: dict, split: PathSplit, sizes: EncodedSizes, whole_level: int) -> dict:
    """Add to ``plan`` (from :func:`plan_stream`) ``strategies``, the bytes of three ways of serving its
    path, and ``cheapest``, the one of fewest bytes (ties to the earlier in :data:`STRATEGIES`):

    - ``stream``: the plan itself (``total_bytes``);
    - ``path_union``: one GLB of :func:`path_union` (the sets of ``sizes``: the plan's LOD), fetched
      before take-off. Every strategy must deliver each of its features at that level or finer, so
      it is the lower bound of the path's bytes up to per-file overhead (one file here);
    - ``whole_map``: one GLB of every feature of the map at ``whole_level`` (fine for LOD auto, else the
      forced level), fetched before take-off.
    """
    prices = {"stream": int(plan["total_bytes"]), "path_union": int(sizes.items(path_union(split, sizes.sets))),
              "whole_map": int(sizes.whole(whole_level))}
    plan["strategies"] = prices
    plan["cheapest"] = min(STRATEGIES, key=lambda k: (prices[k], STRATEGIES.index(k)))
    return plan


# --------------------------------------------------------------------------- reference paths


def _best_monotone_path(ok: np.ndarray, width: np.ndarray) -> tuple[int, np.ndarray]:
    """(first column, rows (K,)) of the best path through the True pixels of ``ok`` (nx, ny): one pixel
    per consecutive column, moving at most one row between columns. Best: the longest, then the one
    with the largest sum of ``width`` (nx, ny) (the middle of the widest street)."""
    nx, ny = ok.shape
    bonus = width / ((float(width.max()) + 1.0) * (nx + 1))  # all bonuses together stay below one pixel
    score = np.zeros((nx, ny))
    step = np.zeros((nx, ny), np.int8)  # row change from the previous column: -1, 0, +1
    score[0] = np.where(ok[0], 1.0 + bonus[0], 0.0)
    for i in range(1, nx):
        prev = score[i - 1]
        best = prev.copy()
        move = np.zeros(ny, np.int8)
        for shift, from_prev in ((1, np.r_[0.0, prev[:-1]]), (-1, np.r_[prev[1:], 0.0])):
            better = from_prev > best
            best[better], move[better] = from_prev[better], shift
        score[i] = np.where(ok[i], best + 1.0 + bonus[i], 0.0)
        step[i] = move
    i, j = (int(v) for v in np.unravel_index(int(np.argmax(score)), score.shape))
    rows = []
    while i >= 0 and score[i, j] > 0:
        rows.append(j)
        j -= int(step[i, j])
        i -= 1
    return int(i + 1), np.array(rows[::-1], np.int64)


def ground_path(lo: np.ndarray, hi: np.ndarray, kinds: Sequence[str], *, pixel_m: float = 0.5,
                height_m: float = 1.0, low_m: float = 1.5, window_m: float = 20.0,
                margin: float = 0.1) -> np.ndarray:
    """The main street, flown ``height_m`` above the bottom of the lowest free cell (N, 3).

    The cells' footprints are rasterised at ``pixel_m`` (pixel centres off the cell lattice), keeping
    per pixel the lowest cell above it. A pixel is street where that cell starts at most ``low_m``
    above the lowest cell bottom within ``window_m`` (so roofs and, mostly, vehicles are not): a ground
    cell, or the aerial cell just above where the ground band is empty. The path runs along the x or
    the y axis through street pixels, moving at most one pixel sideways per pixel forward (it dodges
    parked vehicles), keeping ``margin`` of the map's width from its sides; it is the longest such
    path, and of those the one furthest from the street's edges (the middle of the widest street).
    Its height is capped at the middle of the cell under each point.
    """
    from scipy import ndimage

    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if not len(lo):
        raise UnprocessableError("the map has no cells", code="no_ground_path")
    origin = lo[:, :2].min(axis=0)
    shape = np.ceil((hi[:, :2].max(axis=0) - origin) / pixel_m).astype(int)
    zlow = np.full(shape, np.inf)
    ztop = np.full(shape, np.inf)
    for c in np.argsort(-lo[:, 2], kind="stable"):  # lowest cells last: they win
        i0, j0 = np.floor((lo[c, :2] - origin) / pixel_m + tol.snap).astype(int)
        i1, j1 = np.ceil((hi[c, :2] - origin) / pixel_m - tol.snap).astype(int)
        zlow[i0:i1, j0:j1] = lo[c, 2]
        ztop[i0:i1, j0:j1] = hi[c, 2]
    free = np.isfinite(zlow)
    window = max(1, int(round(window_m / pixel_m)))
    ground = ndimage.minimum_filter(np.where(free, zlow, np.inf), size=window, mode="nearest")
    street = free & (zlow <= ground + low_m)
    width = ndimage.distance_transform_edt(np.pad(street, 1))[1:-1, 1:-1]  # outside the map is no street
    best: tuple[int, int, np.ndarray] = (0, 0, np.zeros(0, np.int64))  # axis, start, rows
    best_score = (-1, -1.0)
    for axis in (0, 1):  # 0: along x (columns are x), 1: along y
        ok = street if axis == 0 else street.T
        w = width if axis == 0 else width.T
        ok = ok.copy()
        m = int(margin * ok.shape[1])
        ok[:, :m] = False
        ok[:, ok.shape[1] - m:] = False
        start, rows = _best_monotone_path(ok, w)
        along = np.arange(start, start + len(rows))
        score = (len(rows), float(w[along, rows].sum()) if len(rows) else 0.0)
        if score > best_score:
            best_score, best = score, (axis, start, rows)
    axis, start, rows = best
    if len(rows) < 2:
        raise UnprocessableError("the map's cells hold no street path", code="no_ground_path")
    along = np.arange(start, start + len(rows))
    ij = np.column_stack([along, rows]) if axis == 0 else np.column_stack([rows, along])
    xy = origin + (ij + 0.5) * pixel_m
    zl, zt = zlow[ij[:, 0], ij[:, 1]], ztop[ij[:, 0], ij[:, 1]]
    pts = np.column_stack([xy, np.minimum(zl + height_m, (zl + zt) * 0.5)])
    d = np.diff(pts, axis=0)
    turn = np.r_[True, np.any(d[1:] != d[:-1], axis=1), True]  # keep the points where the direction changes
    return pts[turn]


def roof_path(lo: np.ndarray, hi: np.ndarray, kinds: Sequence[str], *, step_m: float = 0.5,
              margin: float = 0.05) -> np.ndarray:
    """A straight line along the diagonal of the cells' footprint (``margin`` of it cut at each end)
    at the lowest altitude where it lies in aerial cells all the way: just above the tallest roof
    under it. Altitudes are tried every ``step_m`` upwards from the lowest aerial cell."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    kinds_arr = np.asarray(kinds)
    a = np.flatnonzero(kinds_arr == "aerial")
    if not len(a):
        raise UnprocessableError("the map has no aerial cells", code="no_aerial_cells")
    xy0, xy1 = lo[a, :2].min(axis=0), hi[a, :2].max(axis=0)
    start = xy0 + margin * (xy1 - xy0)
    end = xy1 - margin * (xy1 - xy0)
    best: tuple[float, float] | None = None  # (outside fraction, z)
    for z in np.arange(lo[a, 2].min() + step_m / 2, hi[a, 2].max(), step_m):
        path = np.array([[*start, z], [*end, z]])
        try:
            split = split_path(lo[a], hi[a], path, ids=a)
        except UnprocessableError:
            continue
        frac = split.outside_m / split.length_m
        if best is None or frac < best[0] - tol.zero:
            best = (frac, float(z))
        if frac <= tol.rel:
            break
    if best is None:
        raise UnprocessableError("no straight path across the map lies in aerial cells", code="no_roof_path")
    z = best[1]
    return np.array([[*start, z], [*end, z]])


def auto_paths(lo: np.ndarray, hi: np.ndarray, kinds: Sequence[str]) -> dict[str, np.ndarray]:
    """The two reference paths of the streaming report: ``roof`` (:func:`roof_path`) and
    ``ground`` (:func:`ground_path`)."""
    return {"roof": roof_path(lo, hi, kinds), "ground": ground_path(lo, hi, kinds)}


__all__ = ["DELTA_MODES", "LEVELS", "STRATEGIES", "EncodedSizes", "IndexSizes", "PathSplit", "SinceSizes", "Sizes", "Visit",
           "auto_paths", "ground_path", "path_union", "plan_stream", "price_strategies", "roof_path", "since_glb",
           "since_items", "split_path", "stale_features"]
