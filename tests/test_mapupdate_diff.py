"""Comparing a re-survey with the map: registration against a known survey offset, and the change of
every feature named exactly against the edited demo village's truth (workers/democity/edits.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from scipy.spatial import cKDTree

from schemas.errors import InputError
from workers.democity import CityParams, generate_city
from workers.democity.edits import generate_edited_city, survey_offset
from workers.ingest import LocalCloud
from workers.mapupdate.diff import CHANGES, FeatureChange, _Frame, diff_scan, region_polygon
from workers.pipeline import load_planes, save_cloud, save_planes
from workers.planes import PlaneParams, extract_planes

PARAMS = CityParams(seed=7, points=300_000, size_m=(120.0, 100.0))



@pytest.fixture(scope="module")
def base_map(tmp_path_factory):
    """The base village as a map directory (cloud and planes), its origin, and map feature -> truth plane."""
    city = generate_city(PARAMS)
    origin = np.floor(city.xyz.mean(axis=0))
    xyz = (city.xyz - origin).astype(np.float32)
    d = tmp_path_factory.mktemp("map")
    save_cloud(LocalCloud(xyz, city.rgb, tuple(origin), 1.0, "m", tuple(xyz.min(0)), tuple(xyz.max(0)), 0, "npy"), d)
    planes = extract_planes(xyz, PlaneParams(sigma_m=0.05))
    save_planes(planes, d)
    to_truth = {}
    for p in planes.planes:
        lab = city.labels[p.point_indices]
        top = np.bincount(lab[lab >= 0], minlength=1)
        to_truth[p.id] = int(top.argmax())
        assert top.max() >= 0.9 * p.inliers  # each map feature is one truth plane
    # and each truth plane of a building or the ground is one map feature: the premise of "exactly"
    assert len(set(to_truth.values())) == len(to_truth)
    return {"dir": d, "origin": origin, "city": city, "planes": planes, "to_truth": to_truth}


def _scan(base_map, edits, survey, offset=True):
    ed = generate_edited_city(PARAMS, edits=edits, survey=survey)
    local = (ed.city.xyz - base_map["origin"]).astype(np.float32)
    if offset:
        moved, m = survey_offset(local)
    else:
        moved, m = local, np.eye(4)
    return ed, moved, m


def _registration_error(reg, offset, pts):
    """(largest point error over the scan (m), rotation error (deg)) of the registration against the
    inverse of the applied offset."""
    truth = np.linalg.inv(offset)
    p = np.asarray(pts, np.float64)
    err = np.linalg.norm(reg.apply(p) - (p @ truth[:3, :3].T + truth[:3, 3]), axis=1)
    e = reg.matrix @ offset
    rot = math.degrees(math.acos(min(1.0, (np.trace(e[:3, :3]) - 1.0) / 2.0)))
    return float(err.max()), rot


def _expected(base_map, changes, only=None):
    """feature id -> change the truth implies for the map's features (base planes only)."""
    inv = {}
    for c in changes["removed"]:
        inv[c] = "removed"
    for c in changes["reshaped"]:
        inv[c["base"]] = "reshaped"
    for c in changes["moved"]:
        inv[c["base"]] = "moved"
    out = {}
    for fid, tid in base_map["to_truth"].items():
        c = inv.get(tid, "kept")
        out[fid] = c if only is None or tid in only else "kept"
    return out


def _new_truth(diff, labels, scan_moved):
    """Each new feature -> the edited truth plane (of ``labels``, the scan's) most of its points come from."""
    tree = cKDTree(diff.registration.apply(scan_moved))
    out = {}
    for fid in diff.by_change()["new"]:
        plane = next(p for p in diff.planes.planes if p.id == fid)
        _, nn = tree.query(diff.xyz[plane.point_indices].astype(np.float64))
        lab = labels[nn]
        out[fid] = int(np.bincount(lab[lab >= 0]).argmax())
    return out


def _check_version(diff, base_map):
    """The new version's planes and cloud are consistent, and kept features are the base's exactly."""
    base = {p.id: p for p in load_planes(base_map["dir"]).planes}
    assert [c.id for c in diff.changes] == sorted({c.id for c in diff.changes})
    assert {c.change for c in diff.changes} <= set(CHANGES)
    status = {c.id: c.change for c in diff.changes}
    assert set(base) <= set(status)
    new_ids = [i for i, c in status.items() if c == "new"]
    assert all(i > max(base) for i in new_ids)
    assert {p.id for p in diff.planes.planes} == {i for i, c in status.items() if c != "removed"}
    assert len(diff.planes.labels) == len(diff.xyz) and diff.xyz.dtype == np.float32
    assert diff.rgb is not None and len(diff.rgb) == len(diff.xyz)
    for p in diff.planes.planes:
        np.testing.assert_array_equal(p.point_indices, np.flatnonzero(diff.planes.labels == p.id))
        if status[p.id] == "kept":
            b = base[p.id]
            assert list(p.normal) == b.normal and p.offset == b.offset and p.inliers == b.inliers
            assert p.area == b.area and p.rms == b.rms
            assert np.asarray(p.boundary).tolist() == b.boundary
            assert [np.asarray(h).tolist() for h in p.holes] == b.holes
        else:
            assert len(p.point_indices) >= 30
            assert np.linalg.norm(p.normal) == pytest.approx(1.0)
            ring = np.asarray(p.boundary)
            assert np.abs(ring @ p.normal + p.offset).max() < 1e-6  # the outline lies on its plane
    return status


@pytest.mark.slow
def test_four_edits_and_a_survey_offset(base_map):
    ed, scan, offset = _scan(base_map, ("remove", "add", "move_wall", "gable_roof"), survey=1)
    diff = diff_scan(base_map["dir"], scan, ed.city.rgb)
    reg = diff.registration
    err_m, rot_deg = _registration_error(reg, offset, scan)
    assert err_m < 0.02 and rot_deg < 0.02  # measured: 5 mm, 0.004°
    assert 0.02 < reg.residual_m < 0.04  # σ = 3 cm
    assert reg.planes_matched >= 80 and reg.points_used >= 10_000
    doc = reg.to_json()
    assert set(doc) == {"transform", "residual_m", "planes_matched", "points_used"}
    np.testing.assert_allclose(doc["transform"], reg.matrix)

    status = _check_version(diff, base_map)
    want = _expected(base_map, ed.changes)
    assert {i: status[i] for i in want} == want
    moved = [c for c in diff.changes if c.change == "moved"]
    assert len(moved) == 1 and abs(moved[0].moved_m - 1.0) < 0.1
    assert all(c.moved_m is None for c in diff.changes if c.change != "moved")
    new = _new_truth(diff, ed.city.labels, scan)
    assert sorted(new.values()) == ed.changes["new"]  # one new feature per new truth plane
    # the region is the whole site; the ground now covers the removed building's plot and has a
    # hole where the added one stands
    region = shapely.Polygon(diff.region_xy)
    assert region.area > 0.95 * PARAMS.size_m[0] * PARAMS.size_m[1]
    ground_id = next(f for f, t in base_map["to_truth"].items() if t == 0)
    ground = next(p for p in diff.planes.planes if p.id == ground_id)
    old = next(p for p in load_planes(base_map["dir"]).planes if p.id == ground_id)
    shift = base_map["origin"][:2]
    truth = base_map["city"].truth
    gone = np.mean(np.asarray(next(b for b in truth["buildings"] if b["id"] == ed.edits["remove"]["building"])["footprint"]), axis=0) - shift
    added = np.array(ed.edits["add"]["rect"][:2]) + np.asarray(truth["frame_origin"][:2]) - shift

    def covers(p, xy):
        return shapely.Polygon(np.asarray(p.boundary)[:, :2], [np.asarray(h)[:, :2] for h in p.holes]).contains(shapely.Point(xy))

    assert covers(ground, gone) and not covers(old, gone)
    assert covers(old, added) and not covers(ground, added)
    # and its outline is the base's but around the footprints that changed: elsewhere the scan's own
    # outline of the ground, which wanders by its noise, changed nothing
    def outline(p):
        return shapely.Polygon(np.asarray(p.boundary)[:, :2], [np.asarray(h)[:, :2] for h in p.holes])

    edited = (ed.edits["remove"]["building"], ed.edits["move_wall"]["building"])
    feet = [shapely.Polygon(np.asarray(b["footprint"])[:, :2] - shift) for b in truth["buildings"] if b["id"] in edited]
    cx, cy, w, h = ed.edits["add"]["rect"]
    fo = np.asarray(truth["frame_origin"][:2]) - shift
    feet.append(shapely.box(cx - w / 2 + fo[0], cy - h / 2 + fo[1], cx + w / 2 + fo[0], cy + h / 2 + fo[1]))
    changed = outline(ground).symmetric_difference(outline(old))
    assert changed.area > 100.0 and changed.difference(shapely.union_all(feet).buffer(2.5)).area < 0.01
    assert set(diff.timings_s) >= {"register", "match", "total"}


@pytest.mark.slow
def test_an_unedited_resurvey_reports_nothing_and_recovers_the_offset(base_map):
    ed, scan, offset = _scan(base_map, (), survey=2)
    diff = diff_scan(base_map["dir"], scan, ed.city.rgb)
    err_m, rot_deg = _registration_error(diff.registration, offset, scan)
    assert err_m < 0.02 and rot_deg < 0.02
    status = _check_version(diff, base_map)
    assert diff.changed_ids() == set()
    assert set(status.values()) == {"kept"}
    # kept everywhere: the new planes are the base's, field for field
    assert len(diff.planes.planes) == len(base_map["planes"].planes)


@pytest.mark.slow
def test_a_partial_scan_reports_only_what_is_inside_it(base_map):
    ed, scan, offset = _scan(base_map, ("remove", "add", "move_wall", "gable_roof"), survey=3)
    truth = ed.city.truth
    cross = next(s for s in truth["streets"] if s["kind"] == "cross")
    x_cut = float(np.mean(np.asarray(cross["polygon"])[:, 0]) - base_map["origin"][0])
    removed = ed.edits["remove"]["building"]
    gable_id = ed.edits["gable_roof"]["building"]  # base ids; the edited village renumbers after the removed one
    gable_b = next(b for b in truth["buildings"] if b["id"] == gable_id - (gable_id > removed))
    y_cut = float(np.asarray(gable_b["footprint"])[:, 1].max() - base_map["origin"][1]) + 5.0
    unmoved = np.linalg.inv(offset)
    local = scan @ unmoved[:3, :3].T.astype(np.float32) + unmoved[:3, 3].astype(np.float32)  # where points really are

    # block 1 south of the added building: only the re-roofed building changed; the ground is kept
    keep = (local[:, 0] > x_cut) & (local[:, 1] < y_cut)
    part = diff_scan(base_map["dir"], scan[keep], ed.city.rgb[keep])
    err_m, rot_deg = _registration_error(part.registration, offset, scan[keep])
    assert err_m < 0.03 and rot_deg < 0.03
    status = _check_version(part, base_map)
    base_truth = base_map["city"].truth
    gable_base = next(b for b in base_truth["buildings"] if b["id"] == ed.edits["gable_roof"]["building"])
    want = _expected(base_map, ed.changes, only=set(gable_base["planes"]))
    assert {i: status[i] for i in want} == want
    assert sorted(_new_truth(part, ed.city.labels[keep], scan[keep]).values()) == [
        i for i in ed.changes["new"] if i in gable_b["planes"]]
    assert sum(c == "removed" for c in want.values()) == 1 and sum(c == "reshaped" for c in want.values()) == 2
    # the base's points outside the region are all still there
    region = shapely.Polygon(part.region_xy)
    bxyz = np.load(base_map["dir"] / "cloud" / "xyz.npy")
    outside = ~shapely.contains_xy(region, bxyz[:, 0], bxyz[:, 1])
    assert outside.sum() > 0.4 * len(bxyz)
    assert len(part.xyz) == outside.sum() + int(shapely.contains_xy(region, *part.registration.apply(scan[keep])[:, :2].T).sum())

    # block 0: the removed building and the moved wall, and the ground they changed
    keep = local[:, 0] < x_cut
    part = diff_scan(base_map["dir"], scan[keep], ed.city.rgb[keep])
    status = _check_version(part, base_map)
    block0 = {p for b in base_truth["buildings"] if b["id"] in (ed.edits["remove"]["building"], ed.edits["move_wall"]["building"])
              for p in b["planes"]} | {0}
    want = _expected(base_map, ed.changes, only=block0)
    assert {i: status[i] for i in want} == want
    assert sorted(want.values()).count("removed") == 5 and sorted(want.values()).count("moved") == 1
    assert part.by_change()["new"] == []


def test_the_region_is_the_scans_grid_squares_closed_and_filled():
    rng = np.random.default_rng(5)
    # an L of two rectangles, with an empty courtyard inside the long arm that is filled
    a = rng.uniform([0, 0], [40, 10], (20_000, 2))
    b = rng.uniform([0, 10], [10, 30], (8_000, 2))
    a = a[~((a[:, 0] > 20) & (a[:, 0] < 26) & (a[:, 1] > 3) & (a[:, 1] < 7))]
    far = rng.uniform([100, 100], [104, 104], (200, 2))  # a separate patch: not the largest part
    poly = region_polygon(np.concatenate([a, b, far]), 2.0)
    assert poly.is_valid and len(poly.interiors) == 0
    assert poly.area == pytest.approx(40 * 10 + 10 * 20, abs=2.0 * (40 + 30) * 2)
    assert poly.contains(shapely.Point(23, 5)) and not poly.contains(shapely.Point(30, 20))
    assert not poly.contains(shapely.Point(102, 102))


def test_plane_frames_round_trip():
    rng = np.random.default_rng(2)
    for normal in ([0.6, 0.8, 0.0], [0.0, -0.5, 0.8660254037844386], [0.02, 0.999, 0.0447]):
        n = np.asarray(normal) / np.linalg.norm(normal)
        f = _Frame.of(n, -3.5)
        pts = rng.uniform(-20, 20, (50, 3))
        pts -= (pts @ n - 3.5)[:, None] * n  # onto the plane n·p - 3.5 = 0
        np.testing.assert_allclose(f.to3d(f.to2d(pts)), pts, atol=1e-9)
    assert FeatureChange(3, "moved", 1.0).to_json() == {"id": 3, "change": "moved", "moved_m": 1.0}
    assert FeatureChange(4, "kept").to_json() == {"id": 4, "change": "kept"}


def test_a_malformed_scan_is_refused_before_the_map_is_read(tmp_path):
    with pytest.raises(InputError) as e:
        diff_scan(tmp_path, np.zeros((10, 3)), None)
    assert e.value.code == "invalid_scan"
    bad = np.zeros((500, 3))
    bad[3, 1] = np.nan
    with pytest.raises(InputError) as e:
        diff_scan(tmp_path, bad, None)
    assert e.value.code == "non_finite_points"
    with pytest.raises(InputError) as e:
        diff_scan(tmp_path, np.zeros((500, 3)), np.zeros((499, 3), np.uint8))
    assert e.value.code == "invalid_scan_rgb"


def test_new_ids_stay_above_every_id_the_map_used(tmp_path):
    import json

    from workers.mapupdate.diff import _used_ids

    root = tmp_path / "m"
    (root / "versions" / "2").mkdir(parents=True)
    (root / "versions" / "3").mkdir(parents=True)
    assert _used_ids(root, [0, 4, 9]) == 10
    (root / "versions" / "2" / "update.json").write_text(json.dumps({"features": [{"id": 41, "change": "removed"}]}))
    (root / "versions" / "3" / "update.json").write_text(json.dumps({"features": [{"id": 12, "change": "new"}]}))
    assert _used_ids(root, [0, 4, 9]) == 42  # 41 was removed in version 2: never reused
    assert _used_ids(root / "versions" / "3", [0, 12]) == 42  # from a later version's directory too
