"""Plane extraction, outlines and the ground-truth matcher: quality on the demo city, invariants of
every returned plane, coplanar-but-disconnected supports, determinism, the real tiles."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from shapely import Polygon

from schemas.errors import InputError
from tests.conftest import shared_path
from workers import outline as ol
from workers.democity import LABEL_CLUTTER, LABEL_OUTLIER, CityParams, generate_city
from workers.evaluate import match_planes
from workers.planes import Plane, PlaneParams, PlaneSet, extract_planes

CITY = CityParams(seed=7, points=300_000, sigma_m=0.03, outlier_fraction=0.02)
PARAMS = PlaneParams(sigma_m=0.03)


@pytest.fixture(scope="module")
def city():
    c = generate_city(CITY)
    origin = np.asarray(c.truth["frame_origin"])
    return c, (c.xyz - origin).astype(np.float32), origin


@pytest.fixture(scope="module")
def result(city) -> PlaneSet:
    _, xyz, _ = city
    return extract_planes(xyz, PARAMS)


# ----------------------------------------------------------------------------------------------
# quality against the ground truth


def test_recall_and_precision_on_the_demo_city(city, result):
    c, _, origin = city
    m = match_planes(result.planes, c.truth, origin)
    assert m["truth_planes"] == sum(p["area"] >= 4.0 for p in c.truth["planes"]) > 100
    assert m["recall"] >= 0.95, m["missed"]
    assert m["precision"] >= 0.95, m["false"]
    assert all(r >= 0.9 for r in m["per_kind"].values()), m["per_kind"]
    assert set(m["per_kind"]) == {"ground", "wall", "roof_flat", "roof_gable"}
    for pair in m["matched"]:
        assert pair["angle_deg"] <= 5.0 and pair["offset_m"] <= 0.15 and pair["iou"] >= 0.5


def test_planes_are_made_of_their_true_plane(city, result):
    """Every plane of at least 4 m² draws at least 90 % of its inliers from one true plane, and none
    is made mostly of clutter (trees, vehicles) or outliers."""
    c, _, _ = city
    for p in result.planes:
        truth = c.labels[p.point_indices]
        assert np.mean((truth == LABEL_CLUTTER) | (truth == LABEL_OUTLIER)) < 0.5
        if p.area >= 4.0:
            assert np.bincount(truth[truth >= 0]).max() >= 0.9 * p.inliers


def test_fit_matches_the_true_plane(city, result):
    c, _, origin = city
    m = match_planes(result.planes, c.truth, origin)
    by_id = {p.id: p for p in result.planes}
    for pair in m["matched"]:
        p = by_id[pair["detected"]]
        assert pair["angle_deg"] < 1.0
        assert p.rms < 0.05  # σ = 3 cm noise, 4σ inliers
        assert p.rms > 0.015


def test_points_on_planes_and_clutter_off_them(city, result):
    """Nearly every point of a true plane is on a detected plane. Vehicles are planar boxes but
    transient, so without their faces only the clutter points within 4σ of a real plane (the ground
    under a crown, a trunk's foot) are on one; outliers only where they happen to lie within 4σ."""
    c, _, _ = city
    on = result.labels >= 0
    assert np.mean(on[c.labels >= 0]) > 0.99
    assert np.mean(on[c.labels == LABEL_CLUTTER]) < 0.015
    assert np.mean(on[c.labels == LABEL_OUTLIER]) < 0.05


# ----------------------------------------------------------------------------------------------
# invariants of every returned plane


def test_normals_are_unit_and_oriented(result):
    for p in result.planes:
        assert abs(np.linalg.norm(p.normal) - 1.0) < 1e-9
        if abs(p.normal[2]) > 0.05:
            assert p.normal[2] > 0


def test_inliers_lie_within_the_threshold(city, result):
    _, xyz, _ = city
    thr = PARAMS.threshold
    for p in result.planes:
        d = xyz[p.point_indices].astype(np.float64) @ p.normal + p.offset
        assert np.abs(d).max() <= thr + 1e-4
        assert abs(math.sqrt(np.mean(d * d)) - p.rms) < 1e-4
        assert p.inliers == p.point_indices.size >= PARAMS.min_points


def test_outlines_lie_on_their_plane_and_bound_the_area(result):
    for p in result.planes:
        for ring in [p.boundary, *p.holes]:
            assert ring.ndim == 2 and ring.shape[1] == 3 and ring.shape[0] >= 3
            assert np.abs(ring @ p.normal + p.offset).max() < 1e-6
        u, v = ol.plane_basis(p.normal)
        o = -p.offset * p.normal
        poly = Polygon(ol.to_plane(p.boundary, o, u, v), [ol.to_plane(h, o, u, v) for h in p.holes])
        assert poly.is_valid
        assert ol.signed_area(ol.to_plane(p.boundary, o, u, v)) > 0  # counter-clockwise from the normal side
        assert all(ol.signed_area(ol.to_plane(h, o, u, v)) < 0 for h in p.holes)
        assert abs(poly.area - p.area) < 1e-6 * max(1.0, p.area)
        assert p.area >= PARAMS.min_area_m2


def test_labels_match_point_indices_and_are_exclusive(result):
    labels = result.labels
    assert labels.dtype == np.int32
    seen = np.zeros(labels.size, dtype=np.int64)
    for k, p in enumerate(result.planes):
        assert p.id == k
        assert np.all(np.diff(p.point_indices) > 0)  # sorted, no duplicates
        assert np.all(labels[p.point_indices] == k)
        seen[p.point_indices] += 1
    assert seen.max() == 1  # no point on two planes
    assert np.array_equal(labels >= 0, seen == 1)
    assert [p.inliers for p in result.planes] == sorted((p.inliers for p in result.planes), reverse=True)


def test_same_input_same_seed_same_planes(city, result):
    _, xyz, _ = city
    again = extract_planes(xyz, PARAMS)
    assert np.array_equal(again.labels, result.labels)
    for a, b in zip(again.planes, result.planes, strict=True):
        assert np.array_equal(a.normal, b.normal) and a.offset == b.offset
        assert np.array_equal(a.boundary, b.boundary)


def test_timings_and_progress(city):
    _, xyz, _ = city
    sub = xyz[:60_000]
    seen: list[float] = []
    ps = extract_planes(sub, PARAMS, progress=seen.append)
    assert seen and seen[-1] == 1.0
    assert all(b >= a for a, b in zip(seen, seen[1:], strict=False))
    assert ps.timings["total"] > 0 and {"voxels", "grow", "split_outline"} <= set(ps.timings)


# ----------------------------------------------------------------------------------------------
# synthetic scenes with a known answer


def _rect(rng: np.random.Generator, corner, du, dv, n: int, sigma: float) -> np.ndarray:
    """n noisy points on the rectangle corner + a·du + b·dv (a, b in [0, 1])."""
    du, dv = np.asarray(du, float), np.asarray(dv, float)
    normal = np.cross(du, dv)
    normal /= np.linalg.norm(normal)
    ab = rng.random((n, 2))
    return np.asarray(corner, float) + ab[:, :1] * du + ab[:, 1:] * dv + rng.normal(0, sigma, (n, 1)) * normal


def test_coplanar_disconnected_supports_are_separate_planes():
    """Two walls on one street line 1.5 m apart and two roofs at one height 2 m apart: four planes."""
    rng = np.random.default_rng(3)
    pts = np.concatenate([
        _rect(rng, (0, 0, 0), (8, 0, 0), (0, 0, 6), 6000, 0.02),
        _rect(rng, (9.5, 0, 0), (7, 0, 0), (0, 0, 6), 5000, 0.02),
        _rect(rng, (0, 5, 6), (8, 0, 0), (0, 6, 0), 6000, 0.02),
        _rect(rng, (10, 5, 6), (6, 0, 0), (0, 6, 0), 5000, 0.02),
    ])
    ps = extract_planes(pts, PlaneParams(sigma_m=0.02, min_object_m2=0))
    assert len(ps.planes) == 4
    walls = [p for p in ps.planes if abs(p.normal[2]) < 0.1]
    roofs = [p for p in ps.planes if abs(p.normal[2]) > 0.9]
    assert len(walls) == 2 and len(roofs) == 2
    assert abs(walls[0].offset * walls[0].normal[1] - walls[1].offset * walls[1].normal[1]) < 0.02  # one line
    assert abs(roofs[0].offset - roofs[1].offset) < 0.02  # one height
    areas = sorted(round(p.area) for p in ps.planes)
    assert areas == pytest.approx([36, 42, 48, 48], abs=3)
    assert np.mean(ps.labels >= 0) > 0.97


def test_a_box_gives_its_faces_and_nothing_through_them():
    """A closed 10 × 8 × 6 m box: five faces (no bottom), each a separate plane, none cutting across."""
    rng = np.random.default_rng(5)
    pts = np.concatenate([
        _rect(rng, (0, 0, 6), (10, 0, 0), (0, 8, 0), 8000, 0.02),
        _rect(rng, (0, 0, 0), (10, 0, 0), (0, 0, 6), 6000, 0.02),
        _rect(rng, (0, 8, 0), (10, 0, 0), (0, 0, 6), 6000, 0.02),
        _rect(rng, (0, 0, 0), (0, 8, 0), (0, 0, 6), 4800, 0.02),
        _rect(rng, (10, 0, 0), (0, 8, 0), (0, 0, 6), 4800, 0.02),
    ])
    ps = extract_planes(pts, PlaneParams(sigma_m=0.02, min_object_m2=0))
    assert len(ps.planes) == 5
    normals = np.abs(np.array([p.normal for p in ps.planes]))
    assert sorted(np.argmax(normals, axis=1).tolist()) == [0, 0, 1, 1, 2]
    assert np.all(normals.max(axis=1) > 0.999)


def test_isotropic_clutter_gives_no_planes():
    rng = np.random.default_rng(9)
    blob = rng.normal(0.0, 2.0, (40_000, 3))
    assert extract_planes(blob, PlaneParams()).planes == []


def test_translation_does_not_change_the_planes():
    rng = np.random.default_rng(4)
    pts = np.concatenate([
        _rect(rng, (0, 0, 0), (12, 0, 0), (0, 9, 1.0), 8000, 0.03),
        _rect(rng, (0, 0, 0), (12, 0, 0), (0, 0, 5), 5000, 0.03),
    ])
    params = PlaneParams(sigma_m=0.03, min_object_m2=0)
    a = extract_planes(pts, params)
    shift = np.array([365_400.0, 4_477_300.0, 150.0])
    b = extract_planes(pts + shift, params)
    assert len(a.planes) == len(b.planes) == 2
    for pa, pb in zip(a.planes, b.planes, strict=True):
        assert pa.inliers == pb.inliers
        assert np.allclose(pa.normal, pb.normal, atol=1e-9)
        assert pb.offset == pytest.approx(pa.offset - float(pa.normal @ shift), abs=1e-5)


def test_small_objects_are_dropped_only_when_asked():
    """A van-sized box (6 × 2.5 × 2.5 m) on the ground beside a building: its faces are planes, but
    with the small-object filter on only the building's five faces and the ground remain."""
    rng = np.random.default_rng(6)
    ground = rng.random((60_000, 2)) * [60, 40]
    inside = (ground[:, 0] > 30) & (ground[:, 0] < 42) & (ground[:, 1] > 10) & (ground[:, 1] < 22)
    van = (ground[:, 0] > 10) & (ground[:, 0] < 16) & (ground[:, 1] > 10) & (ground[:, 1] < 12.5)
    ground = ground[~inside & ~van]
    parts = [
        np.column_stack([ground, rng.normal(0, 0.03, len(ground))]),
        _rect(rng, (30, 10, 0), (12, 0, 0), (0, 0, 6), 4000, 0.03),
        _rect(rng, (30, 22, 0), (12, 0, 0), (0, 0, 6), 4000, 0.03),
        _rect(rng, (30, 10, 0), (0, 12, 0), (0, 0, 6), 4000, 0.03),
        _rect(rng, (42, 10, 0), (0, 12, 0), (0, 0, 6), 4000, 0.03),
        _rect(rng, (30, 10, 6), (12, 0, 0), (0, 12, 0), 8000, 0.03),
        _rect(rng, (10, 10, 2.5), (6, 0, 0), (0, 2.5, 0), 2000, 0.03),  # the van's top
        _rect(rng, (10, 10, 0), (6, 0, 0), (0, 0, 2.5), 2000, 0.03),
        _rect(rng, (10, 12.5, 0), (6, 0, 0), (0, 0, 2.5), 2000, 0.03),
    ]
    source = np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)])
    pts = np.concatenate(parts)
    kept = extract_planes(pts, PlaneParams(sigma_m=0.03, min_object_m2=0))
    filtered = extract_planes(pts, PlaneParams(sigma_m=0.03))

    def made_of(ps: PlaneSet) -> list[int]:
        return sorted(int(np.bincount(source[p.point_indices]).argmax()) for p in ps.planes)

    assert made_of(filtered) == [0, 1, 2, 3, 4, 5]
    assert made_of(kept)[:6] == [0, 1, 2, 3, 4, 5] and len(kept.planes) >= 8
    assert set(made_of(kept)[6:]) <= {6, 7, 8}


def test_bad_input_raises():
    with pytest.raises(InputError) as e:
        extract_planes(np.zeros((10, 2)))
    assert e.value.code == "invalid_points_shape"
    pts = np.zeros((100, 3))
    pts[5, 1] = np.nan
    with pytest.raises(InputError) as e:
        extract_planes(pts)
    assert e.value.code == "non_finite_points"
    with pytest.raises(InputError) as e:
        extract_planes(np.zeros((100, 3)), PlaneParams(sigma_m=0.0))
    assert e.value.code == "invalid_plane_params"


def test_degenerate_input_gives_no_planes():
    assert extract_planes(np.zeros((0, 3))).planes == []
    assert extract_planes(np.ones((500, 3))).planes == []
    line = np.column_stack([np.linspace(0, 10, 2000), np.zeros(2000), np.zeros(2000)])
    ps = extract_planes(line)
    assert ps.planes == [] and np.all(ps.labels == -1)


# ----------------------------------------------------------------------------------------------
# outlines


def test_outline_of_a_square_with_a_hole():
    rng = np.random.default_rng(2)
    uv = rng.random((40_000, 2)) * 10.0
    uv = uv[~((uv[:, 0] > 3) & (uv[:, 0] < 6) & (uv[:, 1] > 4) & (uv[:, 1] < 8))]
    outlines = ol.support_outline(uv, cell=0.1, max_hole_area=1.0)
    assert len(outlines) == 1
    o = outlines[0]
    assert len(o.holes) == 1
    assert o.area == pytest.approx(100.0 - 12.0, rel=0.03)
    assert ol.signed_area(o.outer) > 0 and ol.signed_area(o.holes[0]) < 0
    assert Polygon(o.holes[0]).area == pytest.approx(12.0, rel=0.1)


def test_outline_is_concave_for_an_l_shape_and_splits_components():
    rng = np.random.default_rng(8)
    uv = rng.random((60_000, 2)) * 10.0
    l_shape = uv[(uv[:, 0] < 4) | (uv[:, 1] < 4)]
    o = ol.support_outline(l_shape, cell=0.1)
    assert len(o) == 1
    assert o[0].area == pytest.approx(64.0, rel=0.03)  # a convex hull would give 92
    two = np.concatenate([uv[uv[:, 0] < 4], uv[uv[:, 0] > 5]])
    parts = ol.support_outline(two, cell=0.1)
    assert len(parts) == 2
    assert [round(p.area) for p in parts] == [50, 40]


def test_small_holes_are_filled_and_big_ones_kept():
    rng = np.random.default_rng(12)
    uv = rng.random((40_000, 2)) * 10.0
    small = (np.hypot(uv[:, 0] - 2, uv[:, 1] - 2) < 0.4)  # 0.5 m²
    big = (np.hypot(uv[:, 0] - 7, uv[:, 1] - 7) < 1.5)  # 7 m²
    o = ol.support_outline(uv[~small & ~big], cell=0.1, max_hole_area=1.0)
    assert len(o) == 1 and len(o[0].holes) == 1


def test_trace_rings_on_a_pinch_free_mask():
    mask = np.zeros((6, 6), dtype=bool)
    mask[1:5, 1:5] = True
    mask[2:4, 2:4] = False
    rings = ol.trace_rings(mask)
    areas = sorted(ol.signed_area(r) for r in rings)
    assert areas == [-4.0, 16.0]
    assert all(len(r) == 4 for r in rings)
    pinched = np.zeros((4, 4), dtype=bool)
    pinched[1, 1] = pinched[2, 2] = True
    fixed = ol.remove_pinches(pinched)
    assert fixed.sum() == 3 and len(ol.trace_rings(fixed)) == 1


# ----------------------------------------------------------------------------------------------
# the matcher


def _truth_as_planes(truth: dict, origin: np.ndarray) -> list[Plane]:
    out = []
    for k, tp in enumerate(truth["planes"]):
        n = np.asarray(tp["normal"])
        out.append(Plane(id=k, normal=n, offset=tp["offset"] + float(n @ origin), inliers=tp["points"],
                         area=tp["area"], boundary=np.asarray(tp["polygon"]) - origin,
                         holes=[np.asarray(h) - origin for h in tp["holes"]], rms=0.0,
                         point_indices=np.zeros(0, dtype=np.int64)))
    return out


def test_matcher_on_the_truth_itself_and_on_perturbations(city):
    c, _, origin = city
    perfect = _truth_as_planes(c.truth, origin)
    m = match_planes(perfect, c.truth, origin)
    assert m["recall"] == 1.0 and m["precision"] == 1.0 and m["area_recall"] == 1.0
    assert all(pair["iou"] > 0.999 for pair in m["matched"])
    # a flipped normal is the same plane
    flipped = [dataclasses.replace(p, normal=-p.normal, offset=-p.offset) for p in perfect]
    assert match_planes(flipped, c.truth, origin)["recall"] == 1.0
    # shifted by 0.2 m along the normal: no longer within 0.15 m
    shifted = [dataclasses.replace(p, offset=p.offset - 0.2, boundary=p.boundary + 0.2 * p.normal) for p in perfect]
    assert match_planes(shifted, c.truth, origin)["recall"] == 0.0
    # tilted by 6° about the outline centre: outside the 5° limit
    tilted = []
    for p in perfect:
        u, _ = ol.plane_basis(p.normal)
        t = math.radians(6.0)
        n = math.cos(t) * p.normal + math.sin(t) * u
        centre = p.boundary.mean(axis=0)
        tilted.append(dataclasses.replace(p, normal=n, offset=-float(n @ centre)))
    assert match_planes(tilted, c.truth, origin)["recall"] == 0.0
    # an extra detection of 4 m² or more lowers precision; a tiny one does not count
    extra = dataclasses.replace(perfect[0], id=len(perfect), offset=perfect[0].offset - 5.0,
                                boundary=perfect[0].boundary[:, :] + 5.0 * perfect[0].normal)
    assert match_planes([*perfect, extra], c.truth, origin)["precision"] == pytest.approx(
        len(perfect) / (len(perfect) + 1))
    tiny = dataclasses.replace(extra, area=1.0)
    assert match_planes([*perfect, tiny], c.truth, origin)["precision"] == 1.0


def test_matcher_iou_threshold():
    """A detection covering one third of a 10 × 10 m truth square has IoU 1/3 and does not match."""
    truth = {"planes": [{"id": 0, "kind": "roof_flat", "normal": [0.0, 0.0, 1.0], "offset": -5.0, "area": 100.0,
                         "polygon": [[0, 0, 5], [10, 0, 5], [10, 10, 5], [0, 10, 5]], "holes": []}]}

    def det(x1: float) -> Plane:
        ring = np.array([[0, 0, 5], [x1, 0, 5], [x1, 10, 5], [0, 10, 5]], dtype=float)
        return Plane(0, np.array([0.0, 0.0, 1.0]), -5.0, 100, x1 * 10, ring, [], 0.01, np.zeros(0, np.int64))

    assert match_planes([det(10 / 3)], truth)["recall"] == 0.0
    assert match_planes([det(6.0)], truth)["recall"] == 1.0
    assert match_planes([det(6.0)], truth)["matched"][0]["iou"] == pytest.approx(0.6)


# ----------------------------------------------------------------------------------------------
# real airborne data


@pytest.mark.slow
def test_real_airborne_tile_runs():
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud

    cloud = prepare_cloud(read_point_cloud(shared_path("data/realworld/ahn3_cropped_2.laz")))
    ps = extract_planes(cloud.xyz, PlaneParams())
    assert len(ps.planes) > 50
    roofs_and_ground = [p for p in ps.planes if abs(p.normal[2]) > 0.5]
    assert len(roofs_and_ground) > 0.6 * len(ps.planes)  # airborne: facades are sparse
    assert 0.3 < np.mean(ps.labels >= 0) < 0.95
    for p in ps.planes[:50]:
        d = cloud.xyz[p.point_indices].astype(np.float64) @ p.normal + p.offset
        assert np.abs(d).max() <= PlaneParams().threshold + 1e-4
        assert np.abs(p.boundary @ p.normal + p.offset).max() < 1e-6
