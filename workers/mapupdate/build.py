"""A new immutable version of a map, built from its base version and a :class:`PlaneDiff`.

:func:`build_version` writes ``versions/{n}.partial`` (tiles/layout.py) and renames it to
``versions/{n}`` when complete; on any failure the partial directory is removed and nothing else
changed. Each stage does only what the change needs (docs/updates.md, "Versions and incremental
builds"):

- ``cloud``/``planes``: the diff's cloud and planes, written as the pipeline writes them.
- ``meshes``: plane meshes only for moved, reshaped and new features (a reshaped feature still on its
  base plane keeps, per LOD, the base triangles outside its changed part and triangulates only the
  rest: workers/mapupdate/localmesh.py); kept features' arrays copied from the base's ``meshes.npz``; residual pieces of the base outside the updated region (the diff's
  ``region_xy`` dilated by ``margin_m``) kept with their ids, pieces inside rebuilt from the new
  cloud's points on no plane with ids below every residual id any earlier version used. A rebuilt
  piece that is a base piece of the region again (its convex hull's extents along the 26-DOP
  directions all within ``residual_match_m`` of that piece's: the same car or tree, re-surveyed)
  keeps the base piece, its id and meshes.
- ``tiles``: the tileset rewritten whole (it is cheap next to the navigation stages; the report
  times it). Kept features' geometric errors come from ``meshes/errors.json`` of the base (written
  with the meshes by every build), or are measured again for a map built before it was.
- ``cells``: the free space decomposed again and matched to the base's cells box by box (the voxel
  marks are the base's, ``nav/marks.npz``, but in the columns where the navigation triangles or the
  points changed, which are marked again: the same cells as marking every column): a cell with the same kind and corners keeps its base id; new boxes take the ids freed
  by vanished ones (ascending), then ids after the base's last; if fewer boxes than before remain,
  the cells with the highest ids move into the freed ids below the new count (ids stay ``0..C-1``).
- ``pvs``/``lod``: a base triangle is *changed* (a hole) when its feature is removed, or its feature
  is moved/reshaped and the new meshes hold no identical triangle (same three vertices) of that
  feature; a new triangle with no identical base twin is a *target*. New cells are sampled whole,
  seeded with their index in the new decomposition's own order (so they sample exactly as a full
  rebuild of the same meshes), as are kept cells more than ``resample_share`` of whose base PVS changed
  (all cells when more than that share of the triangles is new). Kept cells (``pvs_update="rays"``) start from their base PVS without
  the holes (ids remapped) and gain what :func:`workers.pvs.update_pvs` finds: rays at the targets,
  at what lies behind the holes the cell saw, and through the holes; their LOD rows are the base's
  but for the features whose PVS triangles changed. With ``pvs_update="cells"`` a kept cell whose base
  PVS holds a changed triangle or one inside the *changed zone* (the XY boxes of changed and new
  triangles, dilated by ``margin_m``) is sampled afresh instead, and every other cell keeps its base
  PVS and LOD rows bit for bit.
- ``content``: every base file is known by the set it encodes (:func:`tiles.cells.known_files`, sets
  holding a feature whose meshes changed excepted); a cell, delta or upgrade whose set is known is
  that file, left where it is (the new index's ``file_roots`` name the versions holding such files), and
  only the others are encoded and stored (the encoder keeps the base's centre, so unchanged content is
  byte-identical).
- finally every other file identical to the base's file of the same path is replaced by a hard link,
  and ``update.json`` (the change report) is written.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from schemas.cells import LOD_LEVELS
from schemas.errors import ConflictError, InputError
from tiles.cells import SetEncoder, add_cell_metadata, known_files, load_cell_content, write_cell_content
from tiles.layout import (
    CONTENT_DIR,
    POINTS_DIR,
    UPDATE_FILE,
    VERSIONS_DIR,
    MapLayout,
    version_dir,
)
from tiles.layout import partial as partial_of
from tiles.mesh_tileset import write_map_tileset
from tiles.pieces import is_piece, plane_of
from tiles.tileset import write_point_tileset
from workers.base import Progress, no_progress
from workers.celltiles import (
    CHUNK_CELLS,
    _map_shared,
    cell_sets,
    content_sets,
    content_store,
    load_content_meshes,
    nav_triangles,
)
from workers.executor import default_executor, guided_sizes, parallelism
from workers.geo import Georef
from workers.ingest import LocalCloud
from workers.lod import l_max_cells
from workers.mapupdate.localmesh import local_remesh
from workers.meshes import MeshParams, feature_meshes, plane_meshes, residual_meshes
from workers.meshes.metrics import nested_hausdorff
from workers.meshes.residual import same_pieces
from workers.navcells import Cell, decompose_grid
from workers.navmap import NavMap, NavParams, _ragged, cell_lod, load_marks, load_nav, save_nav
from workers.pipeline import (
    MESH_ERRORS,
    load_cloud,
    load_meshes,
    root_transform,
    save_cloud,
    save_meshes,
    save_planes,
)
from workers.pvs import compute_pvs_result, in_range, update_pvs

STAGES = ("cloud", "meshes", "tiles", "cells", "pvs", "content")


@dataclass(frozen=True)
class BuildParams:
    """margin_m: the updated region and the changed zone are dilated by this (m) before deciding
    what to keep; nav_params: the navigation parameters (None: the base version's, from its
    ``nav/cells.json``); mesh_params: of the rebuilt meshes; processes: PVS/content workers;
    local_remesh: a reshaped feature on its base plane keeps the base triangles outside its changed
    part (workers/mapupdate/localmesh.py), else it is re-triangulated whole; pvs_update: how a kept
    cell's PVS follows the change: ``rays`` (its base PVS plus what rays at the new and through the
    removed triangles find: :func:`workers.pvs.update_pvs`) or ``cells`` (sampled afresh, exactly as a
    full rebuild samples it, when its base PVS holds a changed triangle or one in the changed zone);
    resample_share: in the ``rays`` update, a kept cell more than this share of whose base PVS changed is
    sampled afresh instead, and every cell is when more than this share of the map's triangles is new;
    residual_match_m: a residual piece rebuilt in the region whose extents are all within this of a
    base piece's there is that piece, kept (0: every piece in the region is rebuilt); reuse_marks: the
    decomposition starts from the base's voxel marks (``nav/marks.npz``) and marks again only the columns
    where triangles or points changed (the same cells as marking all), else it marks every column."""

    def __post_init__(self) -> None:
        if self.pvs_update not in ("rays", "cells"):
            raise InputError(f"pvs_update is rays or cells, not {self.pvs_update!r}", code="invalid_parameter")
        if not 0.0 <= self.resample_share <= 1.0:
            raise InputError(f"resample_share {self.resample_share} must lie in [0, 1]", code="invalid_parameter")

    margin_m: float = 2.0
    local_remesh: bool = True
    pvs_update: str = "rays"
    resample_share: float = 0.5
    residual_match_m: float = 1.0
    reuse_marks: bool = True
    nav_params: Any = None
    mesh_params: MeshParams = field(default_factory=MeshParams)
    processes: int = 2


def versions(map_dir: Path) -> list[int]:
    """The complete versions of a map (1, then every ``versions/{n}`` renamed into place), ascending."""
    root = Path(map_dir) / VERSIONS_DIR
    found = [1]
    if root.is_dir():
        found += sorted(int(p.name) for p in root.iterdir() if p.is_dir() and p.name.isdigit() and int(p.name) >= 2)
    return found


# --------------------------------------------------------------------------- helpers

class _Mesh:
    """A feature's stored arrays at one LOD, with its errors, as the tileset reads a FeatureMesh."""

    __slots__ = ("feature", "lod", "vertices", "faces", "hausdorff_m", "outline_error_m", "tolerance_m")

    def __init__(self, feature: int, lod: str, vertices: np.ndarray, faces: np.ndarray, errors: list[float]):
        self.feature, self.lod = int(feature), lod
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int32)
        self.hausdorff_m, self.outline_error_m, self.tolerance_m = (float(e) for e in errors)


def _errors_of(mesh: Any) -> list[float]:
    return [float(mesh.hausdorff_m), float(mesh.outline_error_m), float(getattr(mesh, "tolerance_m", 0.0))]


def _load_errors(map_dir: Path) -> dict[int, dict[str, list[float]]] | None:
    path = MapLayout(map_dir).meshes / MESH_ERRORS
    if not path.is_file():
        return None
    doc = json.loads(path.read_text())
    return {int(k): v for k, v in doc["features"].items()}


def _residual_errors(store: dict, fid: int) -> dict[str, list[float]]:
    fine = store["fine"][fid]
    out: dict[str, list[float]] = {}
    for lod in LOD_LEVELS:
        v, f = store[lod][fid]
        same = np.array_equal(v, fine[0]) and np.array_equal(f, fine[1])
        h = 0.0 if same else float(nested_hausdorff((np.asarray(v, np.float64), f),
                                                     (np.asarray(fine[0], np.float64), fine[1])))
        out[lod] = [h, h, h]
    return out


def _xy_boxes(tri: np.ndarray) -> np.ndarray:
    """(T, 4) xmin, ymin, xmax, ymax of each triangle."""
    return np.concatenate([tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)], axis=1)


def _within(tri: np.ndarray, zone: np.ndarray) -> np.ndarray:
    """(T,) whether every vertex of each triangle lies in some box of ``zone`` (Z, 4) in XY: the
    triangles *in* the changed zone (a large ground triangle merely crossing it is not)."""
    inside = np.zeros(tri.shape[:2], bool)
    for s in range(0, len(zone), 256):
        z = zone[s:s + 256]
        x, y = tri[:, :, 0, None], tri[:, :, 1, None]
        inside |= ((x >= z[:, 0]) & (x <= z[:, 2]) & (y >= z[:, 1]) & (y <= z[:, 3])).any(axis=2)
    result: np.ndarray = np.asarray(inside.all(axis=1), dtype=bool)
    return result


def _triangle_keys(tri: np.ndarray, feature: np.ndarray) -> list[bytes]:
    """A key per triangle: its feature and its three vertices (as stored, in sorted order)."""
    t = np.ascontiguousarray(np.asarray(tri, np.float32))
    order = np.lexsort((t[:, :, 2], t[:, :, 1], t[:, :, 0]), axis=1)
    s = np.take_along_axis(t, order[:, :, None], axis=1)
    rows = np.ascontiguousarray(s.reshape(len(t), 9)).view(np.uint8).reshape(len(t), 36)
    f = np.asarray(feature, np.int32).view(np.uint8).reshape(len(t), 4)
    both = np.ascontiguousarray(np.concatenate([f, rows], axis=1))
    return [r.tobytes() for r in both]


def _twins(base_tri: np.ndarray, base_feature: np.ndarray, tri: np.ndarray, feature: np.ndarray) -> np.ndarray:
    """(T_base,) index of the identical triangle (same feature, same vertices) in the new list, -1 if none."""
    new_at: dict[bytes, int] = {}
    for i, k in enumerate(_triangle_keys(tri, feature)):
        new_at.setdefault(k, i)
    return np.array([new_at.get(k, -1) for k in _triangle_keys(base_tri, base_feature)], np.int64)


def _updated_lod(tri: np.ndarray, feature: np.ndarray, base_nav: NavMap, cells: list[Cell], base_of: np.ndarray,
                 updated: list[int], pvs: list[np.ndarray], known: dict[int, np.ndarray], changed_tri: np.ndarray,
                 lod_params: Any) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The LOD rows of cells whose PVS was updated: a feature's row is the base's unless the cell's PVS
    lost one of its triangles (changed) or gained one; those features' maxima are computed again over
    their PVS triangles (L of an unchanged triangle from an unchanged box is unchanged)."""
    sel: list[np.ndarray] = []
    refresh: list[np.ndarray] = []
    for c, p in zip(updated, pvs, strict=True):
        b = int(base_of[c])
        bp = base_nav.pvs(b)
        added = np.setdiff1d(p, known[c])
        r = np.union1d(np.unique(base_nav.key[bp[changed_tri[bp]]]), np.unique(feature[added])).astype(feature.dtype)
        refresh.append(r)
        sel.append(p[np.isin(feature[p], r)])
    if not updated:
        return {}
    lo = np.array([cells[c].min for c in updated]).reshape(-1, 3)
    hi = np.array([cells[c].max for c in updated]).reshape(-1, 3)
    lts = l_max_cells(tri, sel, lo, hi, lod_params)
    out = {}
    for i, c in enumerate(updated):
        f, lm, lev = base_nav.lod(int(base_of[c]))
        keep = ~np.isin(f, refresh[i])
        nf, nlm, nlev = cell_lod(tri, feature, sel[i], cells[c].min, cells[c].max, lod_params, lts[i])
        allf = np.concatenate([f[keep], nf])
        order = np.argsort(allf, kind="stable")
        out[c] = (allf[order].astype(feature.dtype), np.concatenate([lm[keep], nlm])[order].astype(np.float32),
                  np.concatenate([lev[keep], nlev])[order].astype(np.uint8))
    return out


def keep_unchanged_pieces(base_store: Any, store: Any) -> int:
    """Give every piece whose fine mesh is the base's (its plane's geometry in its square did not change)
    the base's coarser levels too, in ``store`` (a content store, changed in place); returns how many.

    A reshaped plane is simplified again as a whole, so its medium and coarse outlines move a little
    everywhere, not only where it changed; a piece whose fine part is unchanged keeps the coarser parts
    that already approximate it (within their geometric error), and its content stays the same bytes.
    Where kept and new coarse pieces meet, their outlines may differ by up to that error."""
    base_fine, fine = base_store.get(LOD_LEVELS[0], {}), store.get(LOD_LEVELS[0], {})
    n = 0
    for i, (v, f) in fine.items():
        b = base_fine.get(i)
        if not is_piece(i) or b is None or not (np.array_equal(b[0], v) and np.array_equal(b[1], f)):
            continue
        for lod in LOD_LEVELS[1:]:
            if i in base_store.get(lod, {}):
                store[lod][i] = base_store[lod][i]
        n += 1
    return n


def changed_fine_boxes(base_store: Any, store: Any) -> np.ndarray:
    """(B, 4) XY boxes ``xmin, ymin, xmax, ymax`` of the fine triangles of every content id whose fine
    mesh differs between the two content stores (both versions' triangles), or that only one has: where
    the navigation triangles of the two versions differ."""
    a, b = base_store.get(LOD_LEVELS[0], {}), store.get(LOD_LEVELS[0], {})
    out = [np.zeros((0, 4))]
    for i in set(a) | set(b):
        x, y = a.get(i), b.get(i)
        if x is not None and y is not None and np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]):
            continue
        for m in (x, y):
            if m is not None and len(m[1]):
                t = np.asarray(m[0], np.float64)[np.asarray(m[1], np.int64)]
                out.append(_xy_boxes(t))
    return np.concatenate(out)


def changed_items(base_store: Any, store: Any, features: set[int]) -> set[int]:
    """The content ids of ``features`` (changed features: planes, residual pieces) whose meshes differ
    between the two content stores at some level, or that only one of them has. A piece of a changed
    plane whose meshes are identical at every level encodes to the same bytes: it is not changed."""
    out: set[int] = set()
    for lod in LOD_LEVELS:
        a, b = base_store.get(lod, {}), store.get(lod, {})
        for i in set(a) | set(b):
            if int(plane_of(i)) not in features:
                continue
            x, y = a.get(i), b.get(i)
            if x is None or y is None or not (np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])):
                out.add(int(i))
    return out


def _box_key(c: Cell) -> tuple:
    return (c.kind, *np.round(np.asarray(c.min, np.float64), 6).tolist(), *np.round(np.asarray(c.max, np.float64), 6).tolist())


def stable_ids(base_cells: list[Cell], cells: list[Cell]) -> tuple[np.ndarray, np.ndarray]:
    """(ids, matched): per cell of a new decomposition (its own order), its id in the new version, and
    the id of the identical base cell (same kind and corners) or -1. See the module docstring."""
    by_box = {_box_key(c): c.id for c in base_cells}
    matched = np.array([by_box.get(_box_key(c), -1) for c in cells], np.int64)
    n, n_base = len(cells), len(base_cells)
    ids = np.where(matched >= 0, matched, -1)
    free = sorted(set(range(n_base)) - set(matched[matched >= 0].tolist()))
    fresh = np.flatnonzero(matched < 0)
    pool = free + list(range(n_base, n_base + len(fresh)))
    ids[fresh] = pool[:len(fresh)]
    # ids must be 0..n-1: cells above n move into the ids below n nobody holds
    holes = sorted(set(range(n)) - set(ids.tolist()))
    high = np.flatnonzero(ids >= n)
    high = high[np.argsort(-ids[high], kind="stable")]
    for r, h in zip(high, holes, strict=True):
        ids[r] = h
    assert sorted(ids.tolist()) == list(range(n))
    return ids, matched


def _free_space(base_cells: list[Cell], cells: list[Cell], matched: np.ndarray) -> dict[str, float]:
    """Volume (m³) of the new cells' union outside the base cells' union (gained) and the reverse (lost)."""
    kept_base = set(matched[matched >= 0].tolist())
    new = [c for c, m in zip(cells, matched, strict=True) if m < 0]
    gone = [c for c in base_cells if c.id not in kept_base]

    def boxes(cs: list[Cell]) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([c.min for c in cs], np.float64).reshape(-1, 3),
                np.array([c.max for c in cs], np.float64).reshape(-1, 3))

    nl, nh = boxes(new)
    gl, gh = boxes(gone)
    both = 0.0
    for s in range(0, len(nl), 256):
        ext = np.clip(np.minimum(nh[s:s + 256, None], gh[None]) - np.maximum(nl[s:s + 256, None], gl[None]), 0, None)
        both += float(ext.prod(axis=2).sum())
    vn = float(np.prod(nh - nl, axis=1).sum()) if len(nl) else 0.0
    vg = float(np.prod(gh - gl, axis=1).sum()) if len(gl) else 0.0
    return {"gained_m3": round(max(vn - both, 0.0), 3), "lost_m3": round(max(vg - both, 0.0), 3)}


def _walk(root: Path, skip: set[str]) -> list[Path]:
    """Every path below ``root``, but for its top-level entries named in ``skip`` (not entered)."""
    out: list[Path] = []
    for top in sorted(root.iterdir()):
        if top.name in skip:
            continue
        out.append(top)
        if top.is_dir() and not top.is_symlink():
            out += list(top.rglob("*"))
    return out


def _link_identical(root: Path, base: Path) -> int:
    """Replace every regular file under ``root`` whose file of the same path under ``base`` has the same
    bytes by a hard link to it; returns how many bytes that shares. The cell content is left alone: the
    files it shares with the base are the base's already (:func:`write_cell_content`)."""
    shared = 0
    for path in _walk(root, skip={VERSIONS_DIR, CONTENT_DIR}):
        if path.is_symlink() or not path.is_file():
            continue
        rel = path.relative_to(root)
        other = base / rel
        if other.is_symlink() or not other.is_file():
            continue
        st, so = path.stat(), other.stat()
        if st.st_ino == so.st_ino or st.st_size != so.st_size:
            continue
        if path.read_bytes() == other.read_bytes():
            tmp = path.with_name(path.name + ".link")
            os.link(other, tmp)
            os.replace(tmp, path)
            shared += st.st_size
    return shared


# --------------------------------------------------------------------------- the build

def build_version(map_dir: Path, base: int, version: int, diff: Any, params: BuildParams = BuildParams(),
                  progress: Progress = no_progress, *, timings: dict[str, float] | None = None) -> dict:
    """Write ``version_dir(map_dir, version)`` from ``version_dir(map_dir, base)`` and ``diff`` (a
    ``workers.mapupdate.diff.PlaneDiff``); returns the change report (also written as its
    ``update.json``). Raises ConflictError ``version_exists`` when that version is already there,
    InputError ``base_not_built`` when the base has no navigation content. ``timings``: seconds of
    earlier steps (e.g. the diff) to put first in the report's ``timings_s``."""
    map_dir = Path(map_dir)
    src = version_dir(map_dir, base)
    if version <= base:
        raise InputError(f"version {version} must come after its base {base}", code="invalid_version")
    dst = version_dir(map_dir, version)
    if dst.exists():
        raise ConflictError(f"version {version} of the map exists already; versions are immutable",
                            code="version_exists", details={"version": version})
    src_layout = MapLayout(src)
    if not src_layout.content_index.is_file() or not src_layout.nav_lod.is_file():
        raise InputError(f"version {base} has no navigation content to update: build it first",
                         code="base_not_built", details={"version": base})
    part = partial_of(dst)
    shutil.rmtree(part, ignore_errors=True)
    part.parent.mkdir(parents=True, exist_ok=True)
    part.mkdir()
    try:
        report = _build(map_dir, src, part, base, version, diff, params, progress)
        report["timings_s"] = {**{k: round(v, 3) for k, v in (timings or {}).items()}, **report["timings_s"]}
        (part / UPDATE_FILE).write_text(json.dumps(report, indent=1))
    except BaseException:
        shutil.rmtree(part, ignore_errors=True)
        raise
    part.rename(dst)
    return report


def _build(map_dir: Path, src: Path, part: Path, base: int, version: int, diff: Any, params: BuildParams,
           progress: Progress) -> dict:
    timings: dict[str, float] = {}
    if len(diff.planes.labels) != len(diff.xyz):
        raise InputError(f"the diff's plane labels ({len(diff.planes.labels)}) and cloud ({len(diff.xyz)}) differ "
                         "in length", code="invalid_diff")
    changes = {int(c.id): c for c in diff.changes}
    changed_planes = {i for i, c in changes.items() if c.change in ("moved", "reshaped", "new")}
    removed_planes = {i for i, c in changes.items() if c.change == "removed"}
    region = Polygon(np.asarray(diff.region_xy, np.float64)).buffer(params.margin_m)

    # ---- cloud and planes
    t0 = time.perf_counter()
    progress("cloud", 0.0)
    _bxyz, _brgb, meta = load_cloud(src)
    xyz = np.ascontiguousarray(np.asarray(diff.xyz, np.float32))
    rgb = None if diff.rgb is None else np.ascontiguousarray(np.asarray(diff.rgb, np.uint8))
    cloud = LocalCloud(xyz=xyz, rgb=rgb, origin=meta.origin, unit_scale=meta.unit_scale, units=meta.units,
                       bounds_min=tuple(float(v) for v in xyz.min(axis=0)),  # type: ignore[arg-type]
                       bounds_max=tuple(float(v) for v in xyz.max(axis=0)),  # type: ignore[arg-type]
                       dropped=0, source_format=meta.source_format,
                       georef=None if meta.georef is None else Georef.from_json(meta.georef))
    new_meta = save_cloud(cloud, part)
    save_planes(diff.planes, part)
    progress("cloud", 1.0)
    timings["cloud"] = time.perf_counter() - t0

    # ---- meshes
    t0 = time.perf_counter()
    progress("meshes", 0.0)
    base_store = load_meshes(src)
    base_errors = _load_errors(src)
    planes_by_id = {int(p.id): p for p in diff.planes.planes}
    rebuilt = plane_meshes([planes_by_id[i] for i in sorted(changed_planes) if i in planes_by_id], params.mesh_params)
    local_kept: dict[int, dict[str, int]] = {}
    if params.local_remesh:
        for fid in sorted(rebuilt):
            if changes[fid].change == "reshaped" and fid in base_store["fine"]:
                base_lods: dict[str, Any] = {lod: base_store[lod][fid] for lod in LOD_LEVELS if fid in base_store[lod]}
                rebuilt[fid], local_kept[fid] = local_remesh(planes_by_id[fid], base_lods, rebuilt[fid], params.margin_m,
                                                             region)
    meshes: dict[int, dict[str, Any]] = {}
    errors: dict[int, dict[str, list[float]]] = {}
    remeasured = []
    for fid in sorted(planes_by_id):
        if fid in changed_planes:
            if fid in rebuilt:
                meshes[fid] = rebuilt[fid]
                errors[fid] = {lod: _errors_of(m) for lod, m in rebuilt[fid].items()}
            continue
        if fid not in base_store["fine"]:
            continue  # a kept plane the base could not mesh (no area)
        if base_errors is not None and fid in base_errors:
            errors[fid] = base_errors[fid]
        else:
            remeasured.append(fid)
        meshes[fid] = {lod: base_store[lod][fid] for lod in LOD_LEVELS if fid in base_store[lod]}
    if remeasured:  # a base built by the pipeline stores no errors: measure the kept planes' again
        for fid in remeasured:
            errors[fid] = {lod: _errors_of(m) for lod, m in feature_meshes(planes_by_id[fid], params.mesh_params).items()}
    for fid, lods in list(meshes.items()):
        if fid not in rebuilt:
            meshes[fid] = {lod: _Mesh(fid, lod, v, f, errors[fid][lod]) for lod, (v, f) in lods.items()}
    # residual pieces: kept outside the updated region, rebuilt inside it
    base_rids = sorted((f for f in base_store["fine"] if f < 0), reverse=True)
    floor = min([-1 + 1, *base_rids])
    prev = src / UPDATE_FILE
    if prev.is_file():
        floor = min(floor, int(json.loads(prev.read_text()).get("ids", {}).get("residual_min", 0)))
    kept_pieces, kept_rids, dropped_rids = [], [], []

    def keep_piece(rid: int) -> None:
        errs = base_errors[rid] if base_errors is not None and rid in base_errors else _residual_errors(base_store, rid)
        errors[rid] = errs
        kept_pieces.append({lod: _Mesh(rid, lod, *base_store[lod][rid], errs[lod]) for lod in LOD_LEVELS})
        kept_rids.append(rid)

    zone_geoms = [region]
    for rid in base_rids:
        v = np.asarray(base_store["fine"][rid][0], np.float64)
        box = shapely.box(*v[:, :2].min(axis=0), *v[:, :2].max(axis=0))
        if region.intersects(box):
            dropped_rids.append(rid)
            zone_geoms.append(box)
        else:
            keep_piece(rid)
    rebuild_zone = shapely.unary_union(zone_geoms)
    labels = np.asarray(diff.planes.labels)
    loose = xyz[labels < 0].astype(np.float64)
    inside = shapely.contains_xy(rebuild_zone, loose[:, 0], loose[:, 1]) if len(loose) else np.zeros(0, bool)
    fresh = residual_meshes(loose[inside], params.mesh_params).pieces
    # a rebuilt piece that is a base piece again keeps it (its id and meshes)
    again = same_pieces([np.asarray(base_store["fine"][rid][0]) for rid in dropped_rids],
                        [np.asarray(piece["fine"].vertices) for piece in fresh], params.residual_match_m)
    found = set(again.values())
    for i in sorted(found):
        keep_piece(dropped_rids[i])
    dropped_rids = [rid for i, rid in enumerate(dropped_rids) if i not in found]
    fresh = [piece for j, piece in enumerate(fresh) if j not in again]
    fresh_rids = [floor - 1 - i for i in range(len(fresh))]
    for rid, piece in zip(fresh_rids, fresh, strict=True):
        errors[rid] = {lod: _errors_of(m) for lod, m in piece.items()}
    pieces = kept_pieces + fresh
    rids = kept_rids + fresh_rids
    order = sorted(range(len(rids)), key=lambda i: -rids[i])  # -1, -2, ... as the pipeline stores them
    pieces, rids = [pieces[i] for i in order], [rids[i] for i in order]
    save_meshes(meshes, pieces, part, residual_ids=rids)  # and their errors (meshes/errors.json)
    store = load_meshes(part)
    progress("meshes", 1.0)
    timings["meshes"] = time.perf_counter() - t0
    dirty = changed_planes | removed_planes | set(dropped_rids) | set(fresh_rids)

    # ---- tiles (rewritten whole)
    t0 = time.perf_counter()
    progress("tiles", 0.0)
    tiles = MapLayout(part).tiles
    tpart = partial_of(tiles)
    write_point_tileset(xyz, rgb, tpart / POINTS_DIR)
    write_map_tileset(tpart, meshes, point_tileset_dir=tpart / POINTS_DIR, residual=pieces,  # type: ignore[arg-type]
                      georef_transform=root_transform(new_meta))
    tpart.rename(tiles)
    progress("tiles", 1.0)
    timings["tiles"] = time.perf_counter() - t0

    # ---- cells
    t0 = time.perf_counter()
    progress("cells", 0.0)
    base_nav = load_nav(src)
    nav_params = params.nav_params or NavParams.from_json(base_nav.params)
    piece_m = nav_params.content.piece_m
    sources: dict | None = {} if piece_m > 0 else None
    cstore = content_store(store, piece_m, sources)
    base_cstore = load_content_meshes(src)
    if piece_m > 0 and MapLayout(src).nav_pieces.is_file():
        keep_unchanged_pieces(base_cstore, cstore)
    tri, feature, item, face = nav_triangles(cstore, sources)
    key = feature if item is None else item  # what the LOD rows and the content name
    # the base's voxel marks stand where neither its triangles nor its points changed
    base_marks = load_marks(src) if params.reuse_marks else None
    marks_reuse = None
    if base_marks is not None:
        marks_reuse = (base_marks, np.concatenate([changed_fine_boxes(base_cstore, cstore),
                                                   np.array([region.bounds], np.float64)]))
    dec_grid = decompose_grid(tri, xyz, nav_params.cells, reuse=marks_reuse)
    dec = dec_grid.cells
    marks = None if dec_grid.marks is None else dec_grid.marks.to_bytes()
    columns = (int(dec_grid.grid.shape[0] * dec_grid.grid.shape[1]),
               dec_grid.columns_marked)  # (all, marked again; None: all)
    del dec_grid
    ids, matched = stable_ids(base_nav.cells, dec)
    n = len(dec)
    cells = [Cell(id=0, kind="ground", min=np.zeros(3), max=np.zeros(3)) for _ in range(n)]
    rank_of = np.zeros(n, np.int64)
    for r, box in enumerate(dec):
        cells[ids[r]] = Cell(id=int(ids[r]), kind=box.kind, min=box.min, max=box.max,
                             neighbors=sorted(int(ids[j]) for j in box.neighbors))
        rank_of[ids[r]] = r
    base_of = np.full(n, -1, np.int64)  # per new id: the identical base cell
    base_of[ids] = matched
    free_space = _free_space(base_nav.cells, dec, matched)
    progress("cells", 1.0)
    timings["cells"] = time.perf_counter() - t0

    # ---- pvs and lod
    t0 = time.perf_counter()
    progress("pvs", 0.0)
    base_tri = np.asarray(base_nav.tri, np.float64)
    twin = _twins(base_nav.tri, base_nav.feature, tri, feature)
    changed_tri = twin < 0
    has_twin = np.zeros(len(tri), bool)
    has_twin[twin[twin >= 0]] = True
    if params.pvs_update == "cells":
        zone = np.concatenate([_xy_boxes(base_tri[changed_tri]), _xy_boxes(np.asarray(tri, np.float64)[~has_twin])])
        zone = zone + np.array([-1, -1, 1, 1]) * params.margin_m
        watch = changed_tri | _within(base_tri, zone)
        recompute = np.array([base_of[c] < 0 or bool(watch[base_nav.pvs(int(base_of[c]))].any()) for c in range(n)], bool)
    else:
        # rays where the change is small; a cell that lost most of what it saw, or a map whose triangles
        # mostly changed, is cheaper to sample afresh (and then equals a full rebuild)
        recompute = base_of < 0
        if (~has_twin).sum() > params.resample_share * max(len(tri), 1):
            recompute[:] = True
        for c in np.flatnonzero(~recompute).tolist():
            bp = base_nav.pvs(int(base_of[c]))
            recompute[c] = changed_tri[bp].sum() > params.resample_share * max(len(bp), 1)
    if NavParams.from_json(base_nav.params).content.piece_m != piece_m:
        recompute[:] = True  # the base's LOD rows name other content ids: every cell afresh
    recomputed = np.flatnonzero(recompute)
    # kept cells: the base PVS, remapped; in the "rays" update also what the change reveals
    targets = np.flatnonzero(~has_twin)
    hole_of = np.cumsum(changed_tri) - 1
    known: dict[int, np.ndarray] = {}
    holes_seen: dict[int, np.ndarray] = {}
    for c in np.flatnonzero(~recompute).tolist():
        bp = base_nav.pvs(int(base_of[c]))
        gone = changed_tri[bp]
        known[c] = np.sort(twin[bp[~gone]]).astype(np.int32)
        holes_seen[c] = hole_of[bp[gone]]
    updated = [] if params.pvs_update == "cells" else [c for c in known if len(targets) or len(holes_seen[c])]
    if updated and nav_params.pvs.range_m > 0:
        # with a visibility range only targets within it may join: a cell that saw no hole and has no
        # target in range keeps its base PVS exactly, without a ray
        t = np.asarray(tri, np.float64)[targets]
        tlo, thi = t.min(axis=1), t.max(axis=1)
        g, r_m = nav_params.pvs.guard_m, nav_params.pvs.range_m
        # a cell out of range of the targets' bounding box is out of range of each of them
        clo = np.array([cells[c].min for c in updated]).reshape(-1, 3) - g
        chi = np.array([cells[c].max for c in updated]).reshape(-1, 3) + g
        near_all = (in_range(clo, chi, tlo.min(axis=0), thi.max(axis=0), r_m) if len(tlo)
                    else np.zeros(len(updated), bool))
        updated = [c for c, close in zip(updated, near_all.tolist(), strict=True) if len(holes_seen[c])
                   or (close and in_range(tlo, thi, cells[c].min - g, cells[c].max + g, r_m).any())]
    with default_executor(params.processes) as ex:
        res = compute_pvs_result([cells[c] for c in recomputed], tri, nav_params.pvs, ex,
                                 progress=lambda f: progress("pvs", 0.4 * f), stream_index=rank_of[recomputed].tolist())
        upd = update_pvs([cells[c] for c in updated], tri, [known[c] for c in updated], targets,
                         base_tri[changed_tri], [holes_seen[c] for c in updated], nav_params.pvs, ex,
                         hole_group=np.asarray(base_nav.feature)[changed_tri],
                         progress=lambda f: progress("pvs", 0.4 + 0.4 * f),
                         stream_index=rank_of[np.asarray(updated, np.int64)].tolist())
        timings["pvs"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        lo = np.array([cells[c].min for c in recomputed]).reshape(-1, 3)
        hi = np.array([cells[c].max for c in recomputed]).reshape(-1, 3)
        lts = l_max_cells(tri, res.pvs, lo, hi, nav_params.lod) if len(recomputed) else []
        fresh_pvs = dict(zip(recomputed.tolist(), res.pvs, strict=True))
        fresh_lod = {c: cell_lod(tri, key, p, cells[c].min, cells[c].max, nav_params.lod, lt)
                     for c, p, lt in zip(recomputed.tolist(), res.pvs, lts, strict=True)}
        fresh_pvs.update(zip(updated, upd.pvs, strict=True))
        fresh_lod.update(_updated_lod(tri, key, base_nav, cells, base_of, updated, upd.pvs, known, changed_tri,
                                      nav_params.lod))
        pvs_list, lod_list = [], []
        for c in range(n):
            if c in fresh_pvs:
                pvs_list.append(np.asarray(fresh_pvs[c], np.int32))
                lod_list.append(fresh_lod[c])
            else:
                pvs_list.append(known[c])
                lod_list.append(base_nav.lod(int(base_of[c])))
        nav = NavMap(
            cells=cells, tri=np.asarray(tri, np.float32), feature=np.asarray(feature, np.int32),
            pvs_offsets=_ragged(pvs_list),
            pvs_triangles=np.concatenate(pvs_list).astype(np.int32) if pvs_list else np.zeros(0, np.int32),
            lod_offsets=_ragged([x[0] for x in lod_list]),
            lod_feature=np.concatenate([x[0] for x in lod_list]).astype(key.dtype) if lod_list else np.zeros(0, key.dtype),
            lod_l_max=np.concatenate([x[1] for x in lod_list]).astype(np.float32) if lod_list else np.zeros(0, np.float32),
            lod_level=np.concatenate([x[2] for x in lod_list]).astype(np.uint8) if lod_list else np.zeros(0, np.uint8),
            params=nav_params.to_json(),
            stats={"rays": int(res.rays.sum() + upd.rays.sum()), "pvs_recomputed": [int(c) for c in recomputed],
                   "pvs_updated": [int(c) for c in updated]},
            item=item, face=face, marks=marks,
        )
        save_nav(nav, part, pieces=cstore if piece_m > 0 else None)
        timings["lod"] = time.perf_counter() - t1
        progress("pvs", 1.0)

        # ---- content
        t0 = time.perf_counter()
        progress("content", 0.0)
        base_index = load_cell_content(MapLayout(src).content)
        base_content = base_cstore
        base_encoder = SetEncoder(base_content, center=np.asarray(base_index.center), quantize=base_index.quantized)
        encoder = SetEncoder(cstore, center=np.asarray(base_index.center), quantize=base_index.quantized)
        base_sets = content_sets(cell_sets(base_nav), base_encoder)
        sets = content_sets(cell_sets(nav), encoder)
        dirty = changed_items(base_content, cstore, dirty)
        dirty_arr = np.array(sorted(dirty), np.int64)
        reuse: list[int | None] = []
        for c in range(n):
            b = int(base_of[c])
            same = (b >= 0 and np.array_equal(sets[c][0], base_sets[b][0]) and np.array_equal(sets[c][1], base_sets[b][1])
                    and not np.isin(sets[c][0], dirty_arr).any())
            reuse.append(b if same else None)
        # the base files the cells to encode may find again: of their base cells and those cells' pairs
        # (a file found nowhere is encoded, and taken from the base when the base has it after all)
        to_encode = {c for c in range(n) if reuse[c] is None}
        to_encode |= {j for c in to_encode for j in cells[c].neighbors}
        near = sorted({int(base_of[c]) for c in to_encode if base_of[c] >= 0})
        files = known_files(base_index, base_sets, [c.neighbors for c in base_nav.cells], exclude=sorted(dirty),
                            cells=near)
        totals = write_cell_content(MapLayout(part).content, encoder, sets, [c.neighbors for c in cells],
                                    progress=lambda f: progress("content", f),
                                    map_shared=partial(_map_shared, ex), base=base_index, reuse=reuse, known=files,
                                    chunk_cells=CHUNK_CELLS,
                                    chunk_sizes=lambda k: guided_sizes(k, CHUNK_CELLS, parallelism(ex)))
    index = load_cell_content(MapLayout(part).content)
    add_cell_metadata(MapLayout(part).tileset, [c.to_json() for c in cells], index.cells)
    progress("content", 1.0)
    timings["content"] = time.perf_counter() - t0

    # ---- sharing and the report
    t0 = time.perf_counter()
    shared = _link_identical(part, src)
    n_base = len(base_nav.cells)
    cells_changed = [c for c in range(n) if c >= n_base or index.cells[c].file != base_index.cells[c].file]
    feats = [c.to_json() for c in sorted(diff.changes, key=lambda c: c.id)]
    totals_ch = {k: sum(1 for c in diff.changes if c.change == k) for k in ("kept", "moved", "reshaped", "removed", "new")}
    reg = diff.registration.to_json()
    timings["link"] = time.perf_counter() - t0
    return {
        "from": int(base), "to": int(version),
        "transform": reg["transform"],
        "registration": {k: reg[k] for k in ("residual_m", "planes_matched", "points_used")},
        "features": feats,
        "cells_changed": cells_changed,
        "cells": {"total": n, "changed": len(cells_changed), "added": max(n - n_base, 0),
                  "removed": max(n_base - n, 0), "kept_boxes": int((matched >= 0).sum()),
                  "pvs_recomputed": int(len(recomputed)), "pvs_updated": len(updated),
                  "columns": columns[0], "columns_marked": columns[0] if columns[1] is None else columns[1]},
        "totals": totals_ch,
        "free_space": free_space,
        "residual": {"kept": len(kept_rids), "removed": len(dropped_rids), "new": len(fresh_rids)},
        "content": {"files": totals["files"], "files_encoded": totals["files_encoded"], "gzip_bytes": totals["gzip_bytes"],
                    "gzip_bytes_encoded": totals["gzip_bytes_encoded"],
                    "cells_reused": int(sum(r is not None for r in reuse))},
        "ids": {"residual_min": int(min([floor, *fresh_rids])),
                "plane_max": int(max([*changes, *planes_by_id, -1]))},
        "shared_bytes": int(shared),
        "meshes": {"local": {str(f): k for f, k in sorted(local_kept.items())}},
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    }


def update_map(map_dir: Path, base: int, version: int, scan_xyz: np.ndarray, scan_rgb: np.ndarray | None,
               params: BuildParams = BuildParams(), progress: Progress = no_progress, diff_params: Any = None) -> dict:
    """:func:`workers.mapupdate.diff.diff_scan` of the scan (map-local frame) against version ``base``,
    then :func:`build_version`; the report's ``timings_s`` gains ``diff``."""
    from workers.mapupdate.diff import DiffParams, diff_scan

    t0 = time.perf_counter()
    diff = diff_scan(version_dir(Path(map_dir), base), scan_xyz, scan_rgb, diff_params or DiffParams(), progress)
    return build_version(map_dir, base, version, diff, params, progress, timings={"diff": time.perf_counter() - t0})
