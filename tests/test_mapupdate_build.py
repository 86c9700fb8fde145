"""Incremental map versions (workers/mapupdate/build.py): a small demo city built with its navigation
stages, then versions built from plane diffs made of real data: a wall moved 1 m; a roof removed with a
building added (its planes extracted from the edited village's cloud)."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tiles.cells import load_cell_content
from tiles.layout import UPDATE_FILE, MapLayout, partial, version_dir
from workers.democity import CityParams, generate_city
from workers.democity.edits import generate_edited_city
from workers.ingest import prepare_cloud
from workers.io.formats import PointCloud
from workers.mapupdate.build import BuildParams, _triangle_keys, _twins, build_version, stable_ids, versions
from workers.mapupdate.diff import FeatureChange, PlaneDiff
from workers.mapupdate.register import Registration
from workers.navcells import Marks
from workers.navmap import NavParams, build_nav, load_marks, load_nav
from workers.pipeline import BuildParams as PipelineParams
from workers.pipeline import build_map, build_nav_stage, load_cloud, load_meshes, save_cloud, triangles_of
from workers.planes import PlaneParams, PlaneSet, extract_planes
from workers.planes.model import Plane

CITY = CityParams(seed=5, points=100_000, size_m=(100.0, 80.0))
#: cheap navigation parameters (as the other navigation tests), no coherence pass: a cell's PVS then
#: depends on its box, the triangles and its random stream alone
NAV = {"cells": {"voxel_m": 1.0, "clearance_m": 1.0, "max_aerial_cell_m": [24.0, 24.0, 24.0],
                 "max_ground_cell_m": [12.0, 12.0, 3.0]},
       "pvs": {"uniform_rays": 128, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 1,
               "coherence_passes": 0, "sample_edge_m": 8.0}}


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and "versions" not in p.relative_to(root).parts}


def _plane_copy(p, pid: int | None = None, shift: np.ndarray | None = None) -> Plane:
    d = np.zeros(3) if shift is None else np.asarray(shift, np.float64)
    normal = np.asarray(p.normal, np.float64)
    return Plane(id=int(p.id if pid is None else pid), normal=normal, offset=float(p.offset) - float(normal @ d),
                 inliers=int(p.inliers), area=float(p.area), boundary=np.asarray(p.boundary, np.float64) + d,
                 holes=[np.asarray(h, np.float64) + d for h in p.holes], rms=float(p.rms),
                 point_indices=np.zeros(0, np.int64))


def _labels(xyz: np.ndarray, planes: list[Plane], tol_m: float = 0.15) -> np.ndarray:
    """Per point the id of the nearest plane within ``tol_m`` whose outline's XY box holds it, else -1."""
    out = np.full(len(xyz), -1, np.int32)
    best = np.full(len(xyz), tol_m)
    for p in planes:
        lo, hi = p.boundary[:, :2].min(axis=0) - 0.2, p.boundary[:, :2].max(axis=0) + 0.2
        inside = ((xyz[:, :2] >= lo) & (xyz[:, :2] <= hi)).all(axis=1)
        d = np.abs(xyz @ p.normal + p.offset)
        hit = inside & (d < best)
        out[hit], best[hit] = p.id, d[hit]
    return out


def make_diff(map_dir: Path, kinds: tuple[str, ...]) -> PlaneDiff:
    """A diff of real data against the map, of one or more of: ``move`` (the smallest wall of over
    10 m² moved 1 m along its normal, its points with it), ``remove`` (the smallest flat roof of over
    20 m² dropped, its points too), ``add`` (the planes of the building the edited village adds,
    extracted from its cloud, as new features, with that cloud around it). The region: the XY box of
    everything changed, 1 m wider."""
    from workers.pipeline import load_planes

    xyz, rgb, meta = load_cloud(map_dir)
    xyz = np.asarray(xyz, np.float64)
    rgb = None if rgb is None else np.asarray(rgb)
    base = [_plane_copy(p) for p in load_planes(map_dir).planes]
    origin = np.asarray(meta.origin)
    changes = {p.id: FeatureChange(p.id, "kept") for p in base}
    planes = list(base)
    foci = []
    if "move" in kinds:
        w = min((p for p in base if abs(p.normal[2]) < 0.1 and p.area > 10), key=lambda p: p.area)
        d = w.normal * 1.0
        planes = [_plane_copy(p, shift=d) if p.id == w.id else p for p in planes]
        changes[w.id] = FeatureChange(w.id, "moved", 1.0)
        foci += [w.boundary, w.boundary + d]
        xyz = xyz.copy()
        xyz[np.abs(xyz @ w.normal + w.offset) < 0.2] += d
    if "remove" in kinds:
        r = min((p for p in base if p.normal[2] > 0.99 and p.area > 20
                 and p.boundary[:, 2].mean() > xyz[:, 2].min() + 3), key=lambda p: p.area)
        planes = [p for p in planes if p.id != r.id]
        changes[r.id] = FeatureChange(r.id, "removed")
        foci.append(r.boundary)
        keep = ~(np.abs(xyz @ r.normal + r.offset) < 0.2)
        xyz, rgb = xyz[keep], None if rgb is None else rgb[keep]
    if "add" in kinds:
        edited = generate_edited_city(CITY, edits=("add",))
        exyz = np.asarray(edited.city.xyz, np.float64) - origin
        mine = np.isin(edited.city.labels, list(edited.changes["new"]))
        lo, hi = exyz[mine, :2].min(axis=0) - 1.0, exyz[mine, :2].max(axis=0) + 1.0
        found = extract_planes(exyz[mine], PlaneParams(sigma_m=0.03))
        top = max(p.id for p in base)
        added = [_plane_copy(p, pid=top + 1 + i) for i, p in enumerate(found.planes)]
        planes = planes + added
        for p in added:
            changes[p.id] = FeatureChange(p.id, "new")
        foci += [p.boundary for p in added]
        out = ~((xyz[:, :2] >= lo) & (xyz[:, :2] <= hi)).all(axis=1)
        inn = ((exyz[:, :2] >= lo) & (exyz[:, :2] <= hi)).all(axis=1)
        rgb = None if rgb is None else np.concatenate([rgb[out], np.asarray(edited.city.rgb)[inn]])
        xyz = np.concatenate([xyz[out], exyz[inn]])
    focus = np.concatenate(foci)
    lo, hi = focus[:, :2].min(axis=0) - 1.0, focus[:, :2].max(axis=0) + 1.0
    region = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    planes.sort(key=lambda p: p.id)
    return PlaneDiff(registration=Registration(np.eye(4), 0.0, 0, 0), changes=sorted(changes.values(), key=lambda c: c.id),
                     planes=PlaneSet(planes=planes, labels=_labels(xyz, planes)), xyz=xyz.astype(np.float32), rgb=rgb,
                     region_xy=region)


def make_base(out: Path, nav: dict | None = None) -> Path:
    city = generate_city(CITY)
    local = prepare_cloud(PointCloud(xyz=np.asarray(city.xyz, np.float64), rgb=city.rgb, units="m",
                                     source_format="npy"), "m")
    save_cloud(local, out)
    params = PipelineParams(sigma_m=0.03, nav_params=NavParams.from_json(nav or NAV), processes=2)
    build_map(out, params=params)
    build_nav_stage(out, params=params)
    return out


@pytest.fixture(scope="module")
def updated(tmp_path_factory):
    root = make_base(tmp_path_factory.mktemp("upd") / "map")
    before = _hashes(root)
    reports = {}
    for version, kinds in ((2, ("move",)), (3, ("remove", "add"))):
        reports[kinds] = (version, build_version(root, 1, version, make_diff(root, kinds), BuildParams(processes=2)))
    return root, before, reports


def _sets(map_dir: Path) -> list[tuple[list[int], list[int]]]:
    """Per cell, the set its content holds: (features, canonical levels)."""
    from tiles.cells import SetEncoder
    from workers.celltiles import cell_sets, content_sets

    center = np.asarray(load_cell_content(MapLayout(map_dir).content).center)
    sets = content_sets(cell_sets(load_nav(map_dir)), SetEncoder(load_meshes(map_dir), center=center))
    return [(f.tolist(), lev.tolist()) for f, lev in sets]


@pytest.mark.slow
def test_base_version_untouched_and_versions_complete(updated):
    root, before, reports = updated
    assert _hashes(root) == before
    assert versions(root) == [1, 2, 3]
    assert not list((root / "versions").glob("*.partial"))
    for v, rep in reports.values():
        assert json.loads((version_dir(root, v) / UPDATE_FILE).read_text()) == rep
        assert rep["from"] == 1 and rep["to"] == v and rep["cells"]["total"] == len(load_nav(version_dir(root, v)).cells)
        assert set(rep["timings_s"]) >= {"meshes", "tiles", "cells", "pvs", "lod", "content"}
    # the pipeline stores every mesh's errors beside the meshes; a version carries the kept ones'
    from workers.pipeline import MESH_ERRORS

    base_err = json.loads((root / "meshes" / MESH_ERRORS).read_text())["features"]
    store = load_meshes(root)
    for lod in ("fine", "medium", "coarse"):
        assert {int(f) for f, e in base_err.items() if lod in e} == set(store[lod])
        assert all(len(e[lod]) == 3 and min(e[lod]) >= 0 for e in base_err.values() if lod in e)
    for v, rep in reports.values():
        err = json.loads((version_dir(root, v) / "meshes" / MESH_ERRORS).read_text())["features"]
        kept = [f["id"] for f in rep["features"] if f["change"] == "kept"]
        assert len(kept) > 10 and all(err[str(i)] == base_err[str(i)] for i in kept)


@pytest.mark.slow
def test_unchanged_cells_are_byte_identical_hard_links(updated):
    root, _before, reports = updated
    base = load_cell_content(MapLayout(root).content)
    base_sets = _sets(root)
    for kind, (v, rep) in reports.items():
        vd = version_dir(root, v)
        index = load_cell_content(MapLayout(vd).content)
        sets = _sets(vd)
        changed = set(rep["cells_changed"])
        assert len(changed) < len(index.cells), kind
        same_set = 0
        for c, entry in enumerate(index.cells):
            if c in changed:
                assert c >= len(base.cells) or entry.file != base.cells[c].file
                continue
            a, b = index.path(entry), base.path(base.cells[c])
            assert a.read_bytes() == b.read_bytes() and a.stat().st_ino == b.stat().st_ino
            assert sets[c] == base_sets[c]
            same_set += 1
        assert same_set > 0 and rep["cells"]["changed"] == len(changed)
        # every cell whose set changed is reported
        for c in range(len(sets)):
            if c >= len(base_sets) or sets[c] != base_sets[c]:
                assert c in changed


@pytest.mark.slow
def test_removed_feature_is_gone_and_new_features_are_seen(updated):
    root, _before, reports = updated
    base_nav = load_nav(root)
    v, rep = reports[("remove", "add")]
    gone = [f["id"] for f in rep["features"] if f["change"] == "removed"]
    assert len(gone) == 1
    held_before = [c.id for c in base_nav.cells if gone[0] in base_nav.lod(c.id)[0]]
    assert held_before
    nav = load_nav(version_dir(root, v))
    assert not any(gone[0] in nav.lod(c.id)[0] for c in nav.cells)
    assert set(held_before) <= set(rep["cells_changed"])
    new = {f["id"] for f in rep["features"] if f["change"] == "new"}
    assert new and all(f > max(base_nav.feature) for f in new)
    seeing = [c.id for c in nav.cells if new & set(nav.lod(c.id)[0].tolist())]
    assert len(seeing) > 10 and set(seeing) <= set(rep["cells_changed"])
    assert rep["free_space"]["lost_m3"] > 0


@pytest.mark.slow
def test_equals_a_full_rebuild_of_the_same_meshes(updated):
    """Cells: the same boxes, kinds and neighbour graph as a full rebuild of the version's meshes and
    cloud. Cells whose PVS was recomputed (new boxes, and kept ones that lost most of their PVS): the same PVS triangles and LOD rows as the full
    rebuild's cell of that box (their random streams are the full rebuild's). Kept cells hold their base
    PVS plus what the update's rays found; the full rebuild samples them afresh (other triangle ids, so
    other random draws), so there the predicate is the sampling's at this test's small ray budget: each
    kept cell's feature set differs from the full rebuild's by at most 30 % of its size, 10 % on average,
    not counting the base features it keeps that the new building now hides (an update only adds, so it
    stays conservative; measured next to the building: up to 18 such features in a set of 19; without
    them 16 % at most, 3 % on average). And the new building is found: of the (cell, new feature) pairs
    the full rebuild holds, the update holds at least 85 % (measured: 90 % of 3,606)."""
    root, _before, reports = updated
    v, rep = reports[("remove", "add")]
    vd = version_dir(root, v)
    nav, base_nav, full, ids, matched, stats = _against_full_rebuild(root, vd)
    tri, feature = full.tri, full.feature
    assert len(full.cells) == len(nav.cells)
    fresh, moved = set(stats["pvs_recomputed"]), set(stats["pvs_updated"])
    assert moved and not fresh & moved and rep["cells"]["pvs_updated"] == len(moved)
    recomputed = 0
    sym: list[float] = []
    revealed = found = 0
    new_features = {f["id"] for f in rep["features"] if f["change"] == "new"}
    twin_of = _twins(base_nav.tri, base_nav.feature, tri, feature)
    for r, c in enumerate(full.cells):
        mine = nav.cells[ids[r]]
        assert mine.kind == c.kind and np.array_equal(mine.min, c.min) and np.array_equal(mine.max, c.max)
        assert sorted(mine.neighbors) == sorted(int(ids[j]) for j in c.neighbors)
        assert (matched[r] < 0) <= (ids[r] in fresh)
        if ids[r] in fresh:
            recomputed += 1
            assert np.array_equal(nav.pvs(ids[r]), full.pvs(r))
            for a, b in zip(nav.lod(ids[r]), full.lod(r), strict=True):
                assert np.array_equal(a, b)
        else:
            fa, fb = set(nav.lod(ids[r])[0].tolist()), set(full.lod(r)[0].tolist())
            held = set(base_nav.lod(int(matched[r]))[0].tolist())
            # the base's features a new building now hides stay (the update only adds): not an error
            sym.append((len(fb - fa) + len(fa - fb - held)) / max(len(fb), 1))
            gained = (fb - held) & new_features
            revealed += len(gained)
            found += len(gained & fa)
            still = twin_of[base_nav.pvs(int(matched[r]))]  # a kept cell keeps every base PVS triangle still there
            assert set(still[still >= 0].tolist()) <= set(nav.pvs(ids[r]).tolist())
    assert recomputed == rep["cells"]["pvs_recomputed"]
    # the cells were cut from the base's voxel marks, marked again only where the map changed: the
    # version's marks are the full rebuild's
    mine, theirs = load_marks(vd), Marks.load(io.BytesIO(full.marks))
    assert mine.key == theirs.key and np.array_equal(mine.surf, theirs.surf)
    assert np.array_equal(mine.surf_f, theirs.surf_f)
    assert 0 < rep["cells"]["columns_marked"] < 0.5 * rep["cells"]["columns"], rep["cells"]
    assert sym and max(sym) <= 0.3 and np.mean(sym) <= 0.1, (np.mean(sym), max(sym))
    assert revealed > 1000 and found >= 0.85 * revealed, (found, revealed)


@pytest.mark.slow
def test_cells_mode_recomputes_as_a_full_rebuild(updated):
    """``pvs_update="cells"``: every kept cell whose base PVS holds a changed triangle is sampled afresh with
    the full rebuild's random stream, so its PVS and LOD rows are the full rebuild's exactly."""
    root, _before, _reports = updated
    v = max(versions(root)) + 1
    rep = build_version(root, 1, v, make_diff(root, ("move",)), BuildParams(processes=2, pvs_update="cells"))
    vd = version_dir(root, v)
    try:
        _check_cells_mode(root, vd, rep)
    finally:
        shutil.rmtree(vd)  # the other tests number their versions after the fixture's


def _against_full_rebuild(root: Path, vd: Path):
    """The version's navigation, the base's, a full rebuild of the version's meshes and cloud, the rebuild's
    cells' ids in the version and their identical base cells (:func:`stable_ids`), and the version's stats."""
    from workers.navmap import load_cells_json

    nav, base_nav = load_nav(vd), load_nav(root)
    tri, feature = triangles_of(load_meshes(vd)["fine"])
    xyz, _rgb, _meta = load_cloud(vd)
    full = build_nav(tri, feature, np.asarray(xyz), NavParams.from_json(NAV))
    ids, matched = stable_ids(base_nav.cells, full.cells)
    return nav, base_nav, full, ids, matched, load_cells_json(vd)["stats"]


def _check_cells_mode(root: Path, vd: Path, rep: dict) -> None:
    nav, _base_nav, full, ids, _matched, stats = _against_full_rebuild(root, vd)
    fresh = set(stats["pvs_recomputed"])
    assert rep["cells"]["pvs_updated"] == 0 and len(fresh) == rep["cells"]["pvs_recomputed"] > 0
    for r in range(len(full.cells)):
        if ids[r] in fresh:
            assert np.array_equal(nav.pvs(ids[r]), full.pvs(r))
            for a, b in zip(nav.lod(ids[r]), full.lod(r), strict=True):
                assert np.array_equal(a, b)


@pytest.mark.slow
def test_failures_leave_nothing_and_versions_are_immutable(updated, monkeypatch):
    from schemas.errors import ConflictError, InputError
    from workers.mapupdate import build

    root, before, _reports = updated
    diff = make_diff(root, ("move",))
    bad = PlaneDiff(diff.registration, diff.changes, PlaneSet(planes=diff.planes.planes, labels=diff.planes.labels[:10]),
                    diff.xyz, diff.rgb, diff.region_xy)
    with pytest.raises(InputError) as err:
        build_version(root, 1, 5, bad, BuildParams())
    assert err.value.code == "invalid_diff"
    assert not partial(version_dir(root, 5)).exists() and not version_dir(root, 5).exists()

    def broken(*_args, **_kwargs):  # the last stage fails after every other stage wrote its files
        raise OSError("disk full")

    monkeypatch.setattr(build, "write_cell_content", broken)
    with pytest.raises(OSError):
        build_version(root, 1, 5, diff, BuildParams())
    assert not partial(version_dir(root, 5)).exists() and not version_dir(root, 5).exists()
    monkeypatch.undo()
    with pytest.raises(ConflictError) as err:
        build_version(root, 1, 2, diff, BuildParams())
    assert err.value.code == "version_exists"
    assert _hashes(root) == before


def test_stable_ids_keep_matched_cells_and_stay_contiguous():
    from workers.navcells import Cell

    def cell(i, x):
        return Cell(id=i, kind="aerial", min=np.array([x, 0.0, 0.0]), max=np.array([x + 1.0, 1.0, 1.0]))

    base = [cell(i, float(i)) for i in range(6)]
    # boxes 1 and 4 vanish, one new box appears: 5 cells
    new = [cell(0, 0.0), cell(1, 2.0), cell(2, 3.0), cell(3, 5.0), cell(4, 10.0)]
    ids, matched = stable_ids(base, new)
    assert matched.tolist() == [0, 2, 3, 5, -1]
    assert sorted(ids.tolist()) == list(range(5))
    assert ids[:3].tolist() == [0, 2, 3] and ids[4] == 1 and ids[3] == 4  # cell 5 moves into the freed id 4


@pytest.mark.slow
def test_cli_update_builds_the_next_version_from_a_scan_file(updated, tmp_path, capsys):
    """``navtiles update``: a re-survey of one corner of the map, as a file in the input frame (the
    map's origin added back), becomes version 4 through diff_scan and build_version."""
    from server.cli import main

    root, before, _reports = updated
    xyz, _rgb, meta = load_cloud(root)
    xyz = np.asarray(xyz, np.float64)
    lo = xyz[:, :2].min(axis=0)
    corner = ((xyz[:, :2] >= lo) & (xyz[:, :2] <= lo + 25.0)).all(axis=1)
    scan = tmp_path / "scan.npy"
    np.save(scan, xyz[corner] + np.asarray(meta.origin))
    assert main(["update", str(root), str(scan), "--units", "m", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["from"] == 3 and rep["to"] == 4 and versions(root) == [1, 2, 3, 4]
    assert json.loads((version_dir(root, 4) / UPDATE_FILE).read_text()) == rep
    assert "diff" in rep["timings_s"] and rep["registration"]["residual_m"] < 0.1
    assert _hashes(root) == before


def _ground_hole_diff(map_dir: Path) -> tuple[PlaneDiff, int]:
    """A diff that reshapes only the ground: a 6 m × 6 m footprint appears in it (a hole in its outline,
    its points gone), at the first spot on a 1 m grid lying 3 m inside the ground's outline clear of
    its holes. The region: the footprint's box, 1 m wider."""
    from shapely.geometry import Polygon as ShPolygon
    from shapely.geometry import box as sh_box

    from workers.pipeline import load_planes

    xyz, rgb, _meta = load_cloud(map_dir)
    xyz = np.asarray(xyz, np.float64)
    base = [_plane_copy(p) for p in load_planes(map_dir).planes]
    ground = max((p for p in base if p.normal[2] > 0.99), key=lambda p: p.area)
    outline = ShPolygon(ground.boundary[:, :2], [h[:, :2] for h in ground.holes]).buffer(0)
    lo, hi = ground.boundary[:, :2].min(axis=0), ground.boundary[:, :2].max(axis=0)
    spot = next(sh_box(x, y, x + 6, y + 6) for x in np.arange(lo[0] + 10, hi[0] - 16, 1.0)
                for y in np.arange(lo[1] + 10, hi[1] - 16, 1.0) if outline.contains(sh_box(x, y, x + 6, y + 6).buffer(3.0)))
    ring = np.asarray(spot.exterior.coords)[:-1]
    z = -(ground.normal[0] * ring[:, 0] + ground.normal[1] * ring[:, 1] + ground.offset) / ground.normal[2]
    hole = np.column_stack([ring, z])
    planes = [Plane(id=p.id, normal=p.normal, offset=p.offset, inliers=p.inliers, area=p.area - 36.0,
                    boundary=p.boundary, holes=[*p.holes, hole], rms=p.rms, point_indices=p.point_indices)
              if p.id == ground.id else p for p in base]
    keep = ~((xyz[:, :2] >= ring.min(axis=0)) & (xyz[:, :2] <= ring.max(axis=0))).all(axis=1)
    xyz, rgb = xyz[keep], None if rgb is None else np.asarray(rgb)[keep]
    changes = [FeatureChange(p.id, "reshaped" if p.id == ground.id else "kept") for p in base]
    x0, y0, x1, y1 = spot.buffer(1.0, join_style=2).bounds
    region = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return PlaneDiff(registration=Registration(np.eye(4), 0.0, 0, 0), changes=changes,
                     planes=PlaneSet(planes=planes, labels=_labels(xyz, planes)), xyz=xyz.astype(np.float32), rgb=rgb,
                     region_xy=region), ground.id


@pytest.mark.slow
def test_local_ground_change_keeps_the_ground_and_shrinks_the_pvs_work(updated):
    """A footprint appearing in the ground: the local re-mesh keeps at least 90 % of the ground's fine
    base triangles (the ones the PVS sees) identical, and some at every LOD (a simplified outline may
    change far from the footprint); at every LOD the result covers the new outline and lies on the
    plane; fewer cells have their PVS recomputed than with the ground re-triangulated whole."""
    root, before, _reports = updated
    diff, gid = _ground_hole_diff(root)
    first = max(versions(root)) + 1
    local = build_version(root, 1, first, diff, BuildParams(processes=2, pvs_update="cells"))
    whole = build_version(root, 1, first + 1, diff, BuildParams(processes=2, local_remesh=False, pvs_update="cells"))
    base_store = load_meshes(root)
    store = load_meshes(version_dir(root, first))
    whole_store = load_meshes(version_dir(root, first + 1))
    ground = next(p for p in diff.planes.planes if p.id == gid)
    n = ground.normal / np.linalg.norm(ground.normal)
    assert set(local["meshes"]["local"]) == {str(gid)} and whole["meshes"]["local"] == {}
    for lod in ("fine", "medium", "coarse"):
        bv, bf = base_store[lod][gid]
        v, f = store[lod][gid]
        base_keys = set(_triangle_keys(bv[bf], np.full(len(bf), gid)))
        same = sum(k in base_keys for k in _triangle_keys(v[f], np.full(len(f), gid)))
        kept = local["meshes"]["local"][str(gid)][lod]
        assert same >= kept > (0.9 * len(bf) if lod == "fine" else 0), (lod, same, kept, len(bf))
        # the new ground covers exactly the area of the whole re-mesh (the same outline), on the plane
        def area(vv, ff):
            t = np.asarray(vv, np.float64)[ff]
            return float(np.abs(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]) @ n).sum() / 2)
        wv, wf = whole_store[lod][gid]
        assert abs(area(v, f) - area(wv, wf)) < 1e-3 * area(wv, wf)
        assert np.abs(np.asarray(v, np.float64) @ n + ground.offset / np.linalg.norm(ground.normal)).max() < 1e-3
        if lod == "fine":
            assert abs(area(bv, bf) - area(v, f) - 36.0) < 0.05
    # every other feature's meshes are the base's, untouched
    for fid in base_store["fine"]:
        if fid >= 0 and fid != gid:
            assert np.array_equal(store["fine"][fid][0], base_store["fine"][fid][0])
    assert 0 < local["cells"]["pvs_recomputed"] < whole["cells"]["pvs_recomputed"]
    assert _hashes(root) == before


def test_local_remesh_falls_back_to_the_whole_new_mesh_when_the_rest_cannot_be_triangulated(monkeypatch):
    """A ground whose base mesh is a 10 m grid and whose new outline lost a 10 m corner square: the
    local re-mesh keeps the base triangles away from the corner; when the rest's triangulation is
    refused (a ring's vertex on another ring's edge, as on a real district), the LOD gets the whole
    new mesh instead of failing the update."""
    from types import SimpleNamespace

    from schemas.errors import InputError
    from workers.mapupdate import localmesh
    from workers.meshes.model import FeatureMesh

    def grid(cells: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
        verts, faces = [], []
        for i, j in cells:
            k = len(verts)
            verts += [(10.0 * i, 10.0 * j, 0.0), (10.0 * i + 10, 10.0 * j, 0.0), (10.0 * i + 10, 10.0 * j + 10, 0.0),
                      (10.0 * i, 10.0 * j + 10, 0.0)]
            faces += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
        return np.asarray(verts, np.float32), np.asarray(faces, np.int32)

    everything = [(i, j) for i in range(4) for j in range(4)]
    base = {"fine": grid(everything)}
    nv, nf = grid([c for c in everything if c != (3, 3)])
    new = {"fine": FeatureMesh(feature=0, lod="fine", vertices=nv, faces=nf, hausdorff_m=0.0, outline_error_m=0.0)}
    plane = SimpleNamespace(normal=np.array([0.0, 0.0, 1.0]), offset=0.0,
                            boundary=np.array([[0, 0, 0], [40, 0, 0], [40, 40, 0], [0, 40, 0]], np.float64))
    out, kept = localmesh.local_remesh(plane, base, new, margin_m=2.0)
    assert 0 < kept["fine"] < len(base["fine"][1]) and len(out["fine"].faces) > kept["fine"]

    def refuse(_parts):
        raise InputError("the outline has a vertex on another ring's edge", code="invalid_outline")

    monkeypatch.setattr(localmesh, "triangulate", refuse)
    out, kept = localmesh.local_remesh(plane, base, new, margin_m=2.0)
    assert kept == {"fine": 0} and out["fine"] is new["fine"]


def test_local_remesh_ignores_outline_changes_the_region_does_not_reach():
    """The new outline lost the 10 m square at one corner (inside the updated region) and, far from
    it, had a corner vertex moved by 0.3 m (a whole ring simplified again moves vertices anywhere).
    Without the region both places are re-triangulated; with it every base triangle away from the
    region is kept bit for bit (the far corner too), and the result covers the base outline outside
    the region and the new one inside it."""
    from types import SimpleNamespace

    import shapely

    from workers.mapupdate import localmesh
    from workers.meshes.model import FeatureMesh

    def grid(cells: list[tuple[int, int]], nudge: bool = False) -> tuple[np.ndarray, np.ndarray]:
        verts, faces = [], []
        for i, j in cells:
            k = len(verts)
            corner = (0.3, 0.0, 0.0) if nudge and (i, j) == (0, 0) else (10.0 * i, 10.0 * j, 0.0)
            verts += [corner, (10.0 * i + 10, 10.0 * j, 0.0), (10.0 * i + 10, 10.0 * j + 10, 0.0),
                      (10.0 * i, 10.0 * j + 10, 0.0)]
            faces += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
        return np.asarray(verts, np.float32), np.asarray(faces, np.int32)

    everything = [(i, j) for i in range(4) for j in range(4)]
    base = {"fine": grid(everything)}
    nv, nf = grid([c for c in everything if c != (3, 3)], nudge=True)
    new = {"fine": FeatureMesh(feature=0, lod="fine", vertices=nv, faces=nf, hausdorff_m=0.0, outline_error_m=0.0)}
    plane = SimpleNamespace(normal=np.array([0.0, 0.0, 1.0]), offset=0.0,
                            boundary=np.array([[0, 0, 0], [40, 0, 0], [40, 40, 0], [0, 40, 0]], np.float64))
    bv, bf = np.asarray(base["fine"][0], np.float64), base["fine"][1]
    far = [0, 1]  # the two triangles of square (0, 0)

    def kept_triangles(out) -> set[bytes]:
        v, f = out["fine"].vertices, out["fine"].faces
        return {np.asarray(v, np.float64)[t].tobytes() for t in f}

    out, kept = localmesh.local_remesh(plane, base, new, margin_m=2.0)
    assert not {bv[list(t)].tobytes() for t in bf[far]} & kept_triangles(out)

    region = shapely.box(29.0, 29.0, 41.0, 41.0)
    out, kept = localmesh.local_remesh(plane, base, new, margin_m=2.0, region=region)
    assert {bv[list(t)].tobytes() for t in bf[far]} <= kept_triangles(out)
    # every base triangle whose box keeps 2 m (the margin) from the region's is kept
    lo, hi = bv[bf][:, :, :2].min(axis=1), bv[bf][:, :, :2].max(axis=1)
    away = ~shapely.intersects(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]), region.buffer(2.0 + 1e-6))
    assert kept["fine"] >= int(away.sum()) > 0
    assert {bv[list(t)].tobytes() for t in bf[away]} <= kept_triangles(out)
    tri = np.asarray(out["fine"].vertices, np.float64)[out["fine"].faces]
    covered = shapely.union_all(shapely.polygons(tri[:, :, :2]))
    want = shapely.box(0, 0, 40, 40).difference(shapely.box(30, 30, 40, 40))
    assert abs(covered.area - want.area) < 1e-6 and covered.symmetric_difference(want).area < 1e-6
