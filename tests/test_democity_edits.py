"""The edited demo village: what the edits change (and only that), the truth of it, the survey offset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workers.democity import CityParams, generate_city
from workers.democity.edits import EDITS, GABLE_PITCH_DEG, WALL_MOVE_M, generate_edited_city, survey_offset

PARAMS = CityParams(seed=7, points=100_000, size_m=(120.0, 100.0), outlier_fraction=0.0)


@pytest.fixture(scope="module")
def base():
    return generate_city(PARAMS)


@pytest.fixture(scope="module")
def edited():
    return generate_edited_city(PARAMS)


def _planes(truth: dict) -> dict[int, dict]:
    return {p["id"]: p for p in truth["planes"]}


def _building(truth: dict, bid: int) -> dict:
    return next(b for b in truth["buildings"] if b["id"] == bid)


def test_deterministic_and_a_fresh_survey(base, edited):
    again = generate_edited_city(PARAMS)
    np.testing.assert_array_equal(again.city.xyz, edited.city.xyz)
    np.testing.assert_array_equal(again.city.labels, edited.city.labels)
    assert again.changes == edited.changes
    plain = generate_edited_city(PARAMS, edits=())
    # no edits: the same planes, every one kept, but other samples than the base survey
    assert plain.changes["removed"] == plain.changes["new"] == []
    assert plain.changes["moved"] == plain.changes["reshaped"] == []
    assert len(plain.changes["kept"]) == len(base.truth["planes"])
    assert plain.city.xyz.shape == base.xyz.shape
    assert not np.array_equal(np.sort(plain.city.xyz[:, 0]), np.sort(base.xyz[:, 0]))
    with pytest.raises(ValueError):
        generate_edited_city(PARAMS, edits=("explode",))


def test_the_truth_names_exactly_the_edited_planes(base, edited):
    bt, et, ch, ed = base.truth, edited.city.truth, edited.changes, edited.edits
    assert set(ed) == set(EDITS)
    bp, ep = _planes(bt), _planes(et)
    removed_b = _building(bt, ed["remove"]["building"])
    moved_b = _building(bt, ed["move_wall"]["building"])
    gable_b = _building(bt, ed["gable_roof"]["building"])
    added_e = _building(et, ed["add"]["building"])
    assert removed_b["row"] == "rear" and moved_b["roof"] == "flat" and gable_b["roof"] == "flat"
    flat_roof = [i for i in gable_b["planes"] if bp[i]["kind"] == "roof_flat"]
    assert ch["removed"] == sorted(removed_b["planes"] + flat_roof)
    gable_e = _building(et, ed["gable_roof"]["building"] - (ed["gable_roof"]["building"] > ed["remove"]["building"]))
    facets = [i for i in gable_e["planes"] if ep[i]["kind"] == "roof_gable"]
    assert len(facets) == 2 and gable_e["roof"] == "gable"
    assert math.isclose(gable_e["pitch_deg"], GABLE_PITCH_DEG)
    assert ch["new"] == sorted(added_e["planes"] + facets) and len(added_e["planes"]) == 5
    # the moved wall: the street-facing one, by exactly WALL_MOVE_M along its own normal
    (mv,) = ch["moved"]
    wall = bp[mv["base"]]
    assert wall["kind"] == "wall" and mv["base"] in moved_b["planes"]
    assert math.isclose(mv["moved_m"], WALL_MOVE_M, abs_tol=1e-9)
    assert abs(wall["normal"][1]) > 0.999  # faces the main street
    new_wall = ep[mv["edited"]]
    assert math.isclose(abs(new_wall["offset_local"] - wall["offset_local"]), WALL_MOVE_M, abs_tol=1e-9)
    # reshaped: the ground (its footprints changed), the moved building's roof and side walls, the
    # gable-end walls of the re-roofed building
    reshaped = {r["base"] for r in ch["reshaped"]}
    side = {i for i in moved_b["planes"] if bp[i]["kind"] == "wall" and abs(bp[i]["normal"][0]) > 0.999}
    roof = {i for i in moved_b["planes"] if bp[i]["kind"] == "roof_flat"}
    ends = {r["base"] for r in ch["reshaped"] if r["base"] in gable_b["planes"]}
    assert len(side) == 2 and len(roof) == 1 and len(ends) == 2
    assert reshaped == {0} | side | roof | ends
    for i in ends:  # a gable end grew its apex
        assert ep[next(r["edited"] for r in ch["reshaped"] if r["base"] == i)]["area"] > bp[i]["area"] + 5.0
    grown = ep[next(r["edited"] for r in ch["reshaped"] if r["base"] in roof)]
    assert math.isclose(grown["area"] - bp[next(iter(roof))]["area"],
                        WALL_MOVE_M * (max(c[0] for c in moved_b["footprint"]) - min(c[0] for c in moved_b["footprint"])),
                        rel_tol=1e-9)
    # everything else is kept, with exactly the same geometry
    named = set(ch["removed"]) | reshaped | {mv["base"]}
    kept = ch["kept"]
    assert {k["base"] for k in kept} == set(bp) - named
    for k in kept:
        a, b = bp[k["base"]], ep[k["edited"]]
        assert a["kind"] == b["kind"]
        np.testing.assert_allclose(a["normal"], b["normal"], atol=1e-12)  # same plane to round-off
        assert math.isclose(a["offset_local"], b["offset_local"], abs_tol=1e-9)
        np.testing.assert_allclose(a["polygon_local"], b["polygon_local"], atol=1e-9)


def test_points_lie_on_their_edited_planes(base, edited):
    xyz, labels = edited.city.xyz - np.asarray(edited.city.truth["frame_origin"]), edited.city.labels
    ep = _planes(edited.city.truth)
    bp = _planes(base.truth)
    for pid in [*edited.changes["new"], *(m["edited"] for m in edited.changes["moved"])]:
        pts = xyz[labels == pid]
        assert len(pts) > 30
        n, d = np.asarray(ep[pid]["normal"]), ep[pid]["offset_local"]
        assert float(np.sqrt(np.mean((pts @ n + d) ** 2))) < 4 * PARAMS.sigma_m
    mv = edited.changes["moved"][0]
    pts = xyz[labels == mv["edited"]]
    n, d = np.asarray(bp[mv["base"]]["normal"]), bp[mv["base"]]["offset_local"]
    assert abs(abs(float(np.median(pts @ n + d))) - WALL_MOVE_M) < 0.01
    # nothing of the removed building was surveyed: no point within its footprint above 1 m
    foot = np.asarray(_building(base.truth, edited.edits["remove"]["building"])["footprint"]) - edited.city.truth["frame_origin"][:2]
    lo, hi = foot.min(axis=0) + 0.2, foot.max(axis=0) - 0.2
    inside = (xyz[:, 0] > lo[0]) & (xyz[:, 0] < hi[0]) & (xyz[:, 1] > lo[1]) & (xyz[:, 1] < hi[1])
    assert inside.sum() > 50
    ground = np.asarray(base.truth["planes"][0]["normal"]) @ xyz[inside].T + base.truth["planes"][0]["offset_local"]
    assert float(np.abs(ground).max()) < 0.3


def test_survey_offset_is_the_rigid_motion_it_reports():
    rng = np.random.default_rng(3)
    pts = rng.uniform([0, 0, 0], [100, 80, 20], (500, 3))
    moved, m = survey_offset(pts)
    np.testing.assert_allclose(moved, pts @ m[:3, :3].T + m[:3, 3], atol=1e-9)
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)
    assert math.isclose(math.degrees(math.atan2(m[1, 0], m[0, 0])), 1.0, rel_tol=1e-12)
    centre = np.array([(pts[:, 0].min() + pts[:, 0].max()) / 2, (pts[:, 1].min() + pts[:, 1].max()) / 2, 0.0])
    np.testing.assert_allclose(m[:3, :3] @ centre + m[:3, 3] - centre, [0.4, 0.3, 0.0], atol=1e-9)
    back = (moved - m[:3, 3]) @ m[:3, :3]
    np.testing.assert_allclose(back, pts, atol=1e-9)
    f32, _ = survey_offset(pts.astype(np.float32), shift=(0.0, 0.0, 0.0), yaw_deg=0.0)
    assert f32.dtype == np.float32
    np.testing.assert_allclose(f32, pts, atol=1e-4)
