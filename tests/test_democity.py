"""The procedural demo city: determinism, exact ground truth, sampling statistics, layout invariants."""

from __future__ import annotations

import itertools
import json
import math

import laspy
import numpy as np
import pytest

from schemas.errors import InputError
from workers.democity import (
    LABEL_CLUTTER,
    LABEL_OUTLIER,
    MAX_POINTS,
    MIN_POINTS,
    CityParams,
    generate_city,
    truth_path_for,
    write_demo_city,
)

DEFAULT = CityParams(seed=11, points=200_000)
ROTATED = CityParams(seed=5, points=150_000, sigma_m=0.05, outlier_fraction=0.013, rotation_deg=33.0)


@pytest.fixture(scope="module")
def city():
    return generate_city(DEFAULT)


@pytest.fixture(scope="module")
def rotated():
    return generate_city(ROTATED)


@pytest.fixture(scope="module", params=["default", "rotated"])
def any_city(request, city, rotated):
    return city if request.param == "default" else rotated


# ---------------------------------------------------------------------------------------------- helpers


def basis(n: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal in-plane axes of the plane with unit normal n."""
    e = np.zeros(3)
    e[int(np.argmin(np.abs(n)))] = 1.0
    u = np.cross(n, e)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def in_ring(pts: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon. pts: (K, 2), ring: (M, 2) -> (K,) bool."""
    x, y = pts[:, 0], pts[:, 1]
    inside = np.zeros(len(pts), dtype=bool)
    xj, yj = ring[-1]
    for xi, yi in ring:
        crosses = (yi > y) != (yj > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = (xj - xi) * (y - yi) / (yj - yi) + xi
        inside ^= crosses & (x < x_at)
        xj, yj = xi, yi
    return inside


def ring_area(ring: np.ndarray) -> float:
    """Shoelace area of a (M, 2) ring (signed: positive when counter-clockwise)."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def local(c, xyz: np.ndarray) -> np.ndarray:
    return xyz - np.asarray(c.truth["frame_origin"])


def planes_by_id(truth: dict) -> dict[int, dict]:
    return {p["id"]: p for p in truth["planes"]}


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def polygon_distance(pa: np.ndarray, pb: np.ndarray) -> float:
    """Distance between two disjoint convex polygons (M, 2), (K, 2); 0 when they overlap."""
    if in_ring(pa, pb).any() or in_ring(pb, pa).any():
        return 0.0
    best = math.inf
    for p, q in ((pa, pb), (pb, pa)):
        for v in p:
            for a, b in zip(q, np.roll(q, -1, axis=0), strict=True):
                best = min(best, point_segment_distance(v, a, b))
    return best


def find_canyon(truth: dict) -> tuple[float, float, int, int]:
    """From the wall planes alone: the facing facade lines across the main street.

    Returns (position of the facades facing +p, position of those facing -p, their counts), p the
    horizontal perpendicular of the main street; raises AssertionError when there is none.
    """
    main = next(s for s in truth["streets"] if s["kind"] == "main")
    d = np.array([*main["direction"], 0.0])
    p = np.array([-d[1], d[0], 0.0])
    groups: dict[tuple[int, float], list[dict]] = {}
    for pl in truth["planes"]:
        if pl["kind"] != "wall":
            continue
        n = np.asarray(pl["normal"])
        along = float(n @ p)
        if abs(along) > 1 - 1e-9:
            sign = 1 if along > 0 else -1
            pos = round(-pl["offset_local"] / along, 6)
            groups.setdefault((sign, pos), []).append(pl)
    best = None
    for (sa, a), (sb, b) in itertools.product(groups, groups):
        if sa == 1 and sb == -1 and 12.0 <= b - a <= 16.0:
            na, nb = len(groups[(sa, a)]), len(groups[(sb, b)])
            if best is None or na + nb > best[2] + best[3]:
                best = (a, b, na, nb)
    assert best is not None, "no two rows of walls face each other 12-16 m apart"
    return best


# ---------------------------------------------------------------------------------------------- determinism


def test_same_seed_gives_identical_arrays_and_truth():
    a = generate_city(CityParams(seed=3, points=100_000))
    b = generate_city(CityParams(seed=3, points=100_000))
    assert np.array_equal(a.xyz, b.xyz) and np.array_equal(a.rgb, b.rgb) and np.array_equal(a.labels, b.labels)
    assert json.dumps(a.truth, sort_keys=True) == json.dumps(b.truth, sort_keys=True)


def test_different_seed_gives_a_different_city():
    a = generate_city(CityParams(seed=3, points=100_000))
    b = generate_city(CityParams(seed=4, points=100_000))
    assert not np.array_equal(a.xyz, b.xyz)
    assert a.truth["planes"][1]["polygon"] != b.truth["planes"][1]["polygon"]


def test_geometry_depends_on_seed_not_on_point_count():
    a = generate_city(CityParams(seed=9, points=100_000)).truth
    b = generate_city(CityParams(seed=9, points=300_000)).truth
    strip = ("points",)
    assert [{k: v for k, v in p.items() if k not in strip} for p in a["planes"]] == [
        {k: v for k, v in p.items() if k not in strip} for p in b["planes"]
    ]
    assert a["buildings"] == b["buildings"]


def test_arrays_have_the_promised_types(city):
    n = DEFAULT.points
    assert city.xyz.shape == (n, 3) and city.xyz.dtype == np.float64
    assert city.rgb.shape == (n, 3) and city.rgb.dtype == np.uint8
    assert city.labels.shape == (n,) and city.labels.dtype == np.int32
    assert np.isfinite(city.xyz).all()
    json.dumps(city.truth)  # plain JSON types only


def test_points_are_shuffled_not_grouped_by_surface(city):
    # a prefix of the file is a fair sample: the ground share of the first 10 % matches the whole
    ground = city.labels == 0
    head = ground[: len(ground) // 10]
    assert abs(head.mean() - ground.mean()) < 0.01


# ---------------------------------------------------------------------------------------------- frame and site


def test_coordinates_look_like_utm_18n(city):
    t = city.truth
    assert t["crs"] == "EPSG:32618" and t["units"] == "m"
    ox, oy, oz = t["frame_origin"]
    assert 300_000 < ox < 700_000 and 4_400_000 < oy < 4_550_000 and 100 < oz < 300
    lo, hi = city.xyz.min(axis=0), city.xyz.max(axis=0)
    margin = 6 * t["sigma_m"]  # the bounds are those of the noise-free scene
    assert np.all(lo >= np.asarray(t["bounds"]["min"]) - margin) and np.all(hi <= np.asarray(t["bounds"]["max"]) + margin)
    assert lo[0] > 300_000 and lo[1] > 4_400_000
    assert t["cloud_bounds"] == {"min": lo.tolist(), "max": hi.tolist()}


def test_site_area_is_about_20000_m2(any_city):
    t = any_city.truth
    assert 17_000 <= t["area_m2"] <= 23_000
    ground = t["planes"][0]
    assert ground["kind"] == "ground"
    outer = np.asarray(ground["polygon_local"])
    assert ring_area(outer[:, :2]) == pytest.approx(t["area_m2"], rel=1e-9)  # horizontal footprint, CCW
    assert CityParams().size_m[0] * CityParams().size_m[1] == pytest.approx(20_000, rel=0.15)


def test_plane_areas_match_their_polygons(any_city):
    for p in any_city.truth["planes"]:
        n = np.asarray(p["normal"])
        b = basis(n)
        area = ring_area(np.asarray(p["polygon_local"]) @ b.T)
        holes = sum(ring_area(np.asarray(h) @ b.T) for h in p["holes_local"])
        # u x v = n, so counter-clockwise from the normal side is positive and holes are negative
        assert area > 0 and all(ring_area(np.asarray(h) @ b.T) < 0 for h in p["holes_local"])
        assert p["area"] == pytest.approx(area + holes, rel=1e-9)


# ---------------------------------------------------------------------------------------------- truth planes


def test_truth_planes_are_exact_and_oriented(any_city):
    t = any_city.truth
    origin = np.asarray(t["frame_origin"])
    kinds = {"ground", "wall", "roof_flat", "roof_gable"}
    assert [p["id"] for p in t["planes"]] == list(range(len(t["planes"])))
    assert sum(p["kind"] == "ground" for p in t["planes"]) == 1
    for p in t["planes"]:
        assert p["kind"] in kinds
        n = np.asarray(p["normal"])
        assert abs(np.linalg.norm(n) - 1.0) < 1e-12
        rings = [np.asarray(p["polygon_local"])] + [np.asarray(h) for h in p["holes_local"]]
        for ring in rings:
            assert np.abs(ring @ n + p["offset_local"]).max() < 1e-9
        absolute = np.asarray(p["polygon"])
        assert np.allclose(absolute - origin, rings[0], atol=1e-8, rtol=0)
        assert np.abs(absolute @ n + p["offset"]).max() < 1e-6  # same plane in the absolute frame
        assert p["offset"] == pytest.approx(p["offset_local"] - float(n @ origin), abs=1e-6)
        ring = rings[0]
        newell = np.cross(ring, np.roll(ring, -1, axis=0)).sum(axis=0)
        assert newell @ n == pytest.approx(np.linalg.norm(newell), rel=1e-9)  # CCW seen from the normal
        if p["kind"] == "ground":
            assert 0.999 < n[2] < 1.0  # slightly sloped, facing up
        elif p["kind"] == "wall":
            assert abs(n[2]) < 1e-12
        elif p["kind"] == "roof_flat":
            assert n[2] == pytest.approx(1.0, abs=1e-12)
        else:
            assert math.cos(math.radians(41)) < n[2] < math.cos(math.radians(24))
        if p["kind"] != "ground":
            assert p["building"] is not None and p["holes"] == []
        assert p["points"] >= 0


def test_walls_point_out_of_their_building_and_reach_the_ground(any_city):
    t = any_city.truth
    planes = planes_by_id(t)
    g = planes[0]
    gn, gd = np.asarray(g["normal"]), g["offset_local"]
    origin = np.asarray(t["frame_origin"])
    for b in t["buildings"]:
        centre = np.asarray(b["footprint"]).mean(axis=0) - origin[:2]
        walls = [planes[i] for i in b["planes"] if planes[i]["kind"] == "wall"]
        roofs = [planes[i] for i in b["planes"] if planes[i]["kind"] != "wall"]
        assert len(walls) == 4 and len(roofs) == (1 if b["roof"] == "flat" else 2)
        for w in walls:
            ring = np.asarray(w["polygon_local"])
            n = np.asarray(w["normal"])
            assert float((ring[:, :2].mean(axis=0) - centre) @ n[:2]) > 0
            on_ground = np.abs(ring @ gn + gd) < 1e-9
            assert on_ground.sum() == 2  # the bottom edge lies on the ground plane
            assert ring[on_ground, 2].max() <= ring[~on_ground, 2].min()
        height = b["eave_z"] - b["base_z"]
        assert height == pytest.approx(3.0 * b["storeys"], abs=1e-9)
        top = max(v[2] for r in roofs for v in r["polygon"])
        assert top == pytest.approx(b["ridge_z"] if b["roof"] == "gable" else b["eave_z"], abs=1e-9)


def test_front_rows_have_two_to_four_storeys(any_city):
    front = [b for b in any_city.truth["buildings"] if b["row"] == "front"]
    assert len(front) >= 16
    assert {b["storeys"] for b in front} <= {2, 3, 4}


def test_buildings_keep_at_least_one_metre_apart_and_their_footprints_are_ground_holes(any_city):
    t = any_city.truth
    feet = [np.asarray(b["footprint"]) - np.asarray(t["frame_origin"][:2]) for b in t["buildings"]]
    for fa, fb in itertools.combinations(feet, 2):
        assert polygon_distance(fa, fb) >= 1.0
    holes = {frozenset(map(tuple, np.round(np.asarray(h)[:, :2], 6))) for h in t["planes"][0]["holes_local"]}
    for foot in feet:
        assert frozenset(map(tuple, np.round(foot, 6))) in holes


def test_gable_roofs_have_two_symmetric_tilted_facets(any_city):
    t = any_city.truth
    planes = planes_by_id(t)
    gabled = 0
    for b in t["buildings"]:
        facets = [planes[i] for i in b["planes"] if planes[i]["kind"] == "roof_gable"]
        if not facets:
            continue
        assert len(facets) == 2
        n1, n2 = (np.asarray(f["normal"]) for f in facets)
        assert np.allclose(n1[:2], -n2[:2], atol=1e-12) and n1[2] == pytest.approx(n2[2], abs=1e-12)
        tilt = math.degrees(math.acos(n1[2]))
        assert tilt == pytest.approx(b["pitch_deg"], abs=1e-9) and 25.0 <= tilt <= 40.0
        ridge1, ridge2 = (
            {tuple(np.round(v, 9)) for v in f["polygon_local"] if abs(v[2] - b["ridge_z"] + t["frame_origin"][2]) < 1e-9}
            for f in facets
        )
        assert len(ridge1) == 2 and ridge1 == ridge2  # the facets meet at the ridge
        gabled += 1
    assert gabled >= 3


def test_at_least_40_planes_of_4_m2(any_city):
    assert sum(p["area"] >= 4.0 for p in any_city.truth["planes"]) >= 40


def test_main_street_is_a_canyon_between_facing_rows(any_city):
    t = any_city.truth
    a, b, na, nb = find_canyon(t)
    assert na >= 4 and nb >= 4
    assert b - a == pytest.approx(t["canyon"]["width_m"], abs=1e-6)
    main = next(s for s in t["streets"] if s["kind"] == "main")
    assert main["width_m"] == t["canyon"]["width_m"]
    d = np.array([*main["direction"], 0.0])
    p = np.array([-d[1], d[0], 0.0])
    # no building reaches into the street between the facades
    for pl in t["planes"]:
        if pl["building"] is not None:
            s = np.asarray(pl["polygon_local"]) @ p
            assert np.all((s <= a + 1e-6) | (s >= b - 1e-6))
    # the facades line a good part of the street on both sides
    length = float(np.ptp(np.asarray(main["polygon"])[:, :2] @ d[:2]))
    planes = planes_by_id(t)
    for side in t["canyon"]["facade_planes"]:
        covered = sum(float(np.ptp(np.asarray(planes[i]["polygon_local"]) @ d)) for i in side)
        assert covered >= 0.5 * length
    # the street's own polygon spans exactly the canyon
    across = (np.asarray(main["polygon"])[:, :2] - np.asarray(t["frame_origin"][:2])) @ p[:2]
    assert across.min() == pytest.approx(a, abs=1e-6) and across.max() == pytest.approx(b, abs=1e-6)


@pytest.mark.parametrize("seed", range(8))
def test_layout_invariants_hold_for_many_seeds(seed):
    t = generate_city(CityParams(seed=seed, points=MIN_POINTS)).truth
    a, b, na, nb = find_canyon(t)
    assert na >= 4 and nb >= 4
    assert sum(p["area"] >= 4.0 for p in t["planes"]) >= 40
    planes = planes_by_id(t)
    assert sum(sum(planes[i]["kind"] == "roof_gable" for i in bl["planes"]) == 2 for bl in t["buildings"]) >= 3
    feet = [np.asarray(bl["footprint"]) for bl in t["buildings"]]
    assert min(polygon_distance(fa, fb) for fa, fb in itertools.combinations(feet, 2)) >= 1.0
    assert 17_000 <= t["area_m2"] <= 23_000


# ---------------------------------------------------------------------------------------------- sampling


def test_plane_points_lie_on_and_inside_their_planes(any_city):
    c = any_city
    t = c.truth
    sigma = t["sigma_m"]
    xyz = local(c, c.xyz)
    counts = np.bincount(c.labels[c.labels >= 0], minlength=len(t["planes"]))
    for p in t["planes"]:
        pts = xyz[c.labels == p["id"]]
        assert len(pts) == p["points"] == counts[p["id"]]
        if not len(pts):
            continue
        n = np.asarray(p["normal"])
        dist = pts @ n + p["offset_local"]
        assert np.mean(np.abs(dist) <= 4 * sigma) > 0.99
        b = basis(n)
        uv = (pts - dist[:, None] * n) @ b.T
        assert in_ring(uv, np.asarray(p["polygon_local"]) @ b.T).all()
        for h in p["holes_local"]:
            assert not in_ring(uv, np.asarray(h) @ b.T).any()


def test_noise_along_normals_has_the_requested_sigma(any_city):
    c = any_city
    t = c.truth
    sigma = t["sigma_m"]
    xyz = local(c, c.xyz)
    pooled = []
    for p in t["planes"]:
        dist = xyz[c.labels == p["id"]] @ np.asarray(p["normal"]) + p["offset_local"]
        pooled.append(dist)
        if len(dist) >= 2000:
            assert abs(dist.std() - sigma) <= 0.1 * sigma
            assert abs(dist.mean()) < 0.1 * sigma
    pooled = np.concatenate(pooled)
    assert abs(pooled.std() - sigma) <= 0.03 * sigma


def test_zero_sigma_puts_points_exactly_on_planes():
    c = generate_city(CityParams(seed=2, points=MIN_POINTS, sigma_m=0.0, outlier_fraction=0.0))
    xyz = local(c, c.xyz)
    for p in c.truth["planes"]:
        dist = xyz[c.labels == p["id"]] @ np.asarray(p["normal"]) + p["offset_local"]
        assert np.abs(dist).max() < 1e-8
    assert not (c.labels == LABEL_OUTLIER).any()


def test_density_is_proportional_to_area_and_thinner_on_walls(any_city):
    t = any_city.truth
    ground = t["planes"][0]
    rho = ground["points"] / ground["area"]
    assert rho > 0
    for p in t["planes"]:
        factor = t["wall_density"] if p["kind"] == "wall" else 1.0
        expected = rho * factor * p["area"]
        assert abs(p["points"] - expected) <= 1.5 + 2e-4 * expected  # largest-remainder rounding


def test_outlier_fraction_and_spread(any_city):
    c = any_city
    t = c.truth
    out = c.labels == LABEL_OUTLIER
    assert abs(out.mean() - t["outlier_fraction"]) <= 0.002
    assert out.sum() == t["counts"]["outliers"]
    lo, hi = np.asarray(t["bounds"]["min"]), np.asarray(t["bounds"]["max"])
    pts = c.xyz[out]
    assert np.all(pts >= lo) and np.all(pts <= hi)
    below_mid = (pts < (lo + hi) / 2).mean(axis=0)  # uniform in the box: about half below each mid-plane
    assert np.all(np.abs(below_mid - 0.5) < 0.05)


@pytest.mark.parametrize("fraction", [0.01, 0.03])
def test_requested_outlier_fractions(fraction):
    c = generate_city(CityParams(seed=1, points=MIN_POINTS, outlier_fraction=fraction))
    assert abs((c.labels == LABEL_OUTLIER).mean() - fraction) <= 0.002


def test_every_point_is_accounted_for(any_city):
    c = any_city
    t = c.truth
    assert len(c.labels) == t["points"]
    assert sum(p["points"] for p in t["planes"]) == t["counts"]["planes"] == (c.labels >= 0).sum()
    assert sum(o["points"] for o in t["clutter"]) == t["counts"]["clutter"] == (c.labels == LABEL_CLUTTER).sum()
    assert t["counts"]["planes"] + t["counts"]["clutter"] + t["counts"]["outliers"] == t["points"]
    assert set(np.unique(c.labels)) <= set(range(len(t["planes"]))) | {LABEL_CLUTTER, LABEL_OUTLIER}


def test_clutter_points_stay_on_their_objects(any_city):
    c = any_city
    t = c.truth
    sigma = t["sigma_m"]
    pts = c.xyz[c.labels == LABEL_CLUTTER]
    claimed = np.zeros(len(pts), dtype=bool)
    kinds = {o["kind"] for o in t["clutter"]}
    assert kinds == {"tree", "vehicle"}
    streets = [np.asarray(s["polygon"])[:, :2] for s in t["streets"]]
    for o in t["clutter"]:
        centre, size = np.asarray(o["centre"]), np.asarray(o["size"])
        rel = pts - centre
        if o["kind"] == "vehicle":
            yaw = o["yaw_rad"]
            u = rel[:, 0] * math.cos(yaw) + rel[:, 1] * math.sin(yaw)
            v = -rel[:, 0] * math.sin(yaw) + rel[:, 1] * math.cos(yaw)
            rel = np.column_stack([u, v, rel[:, 2]])
            assert any(in_ring(centre[None, :2], s)[0] for s in streets)  # parked on a street
        mine = np.all(np.abs(rel) <= size / 2 + 5 * sigma, axis=1)
        assert mine.sum() >= o["points"]
        claimed |= mine
    assert claimed.all()
    # trees and vehicles stay out of the buildings
    origin = np.asarray(t["frame_origin"][:2])
    for b in t["buildings"]:
        assert not in_ring(pts[:, :2] - origin, np.asarray(b["footprint"]) - origin).any()


def test_colours_follow_the_surface_kind(city):
    t = city.truth
    kind = np.array([p["kind"] for p in t["planes"]])
    rgb = city.rgb.astype(int)
    on_plane = city.labels >= 0
    k = kind[city.labels[on_plane]]
    c = rgb[on_plane]
    walls, gables = c[k == "wall"], c[k == "roof_gable"]
    assert np.all(walls.mean(axis=0) > 150)  # beige
    assert gables[:, 0].mean() > gables[:, 1].mean() + 40  # red
    ground = c[k == "ground"]
    assert (ground[:, 1] > ground[:, 0] + 15).mean() > 0.4  # grass
    assert (np.abs(ground[:, 0] - ground[:, 2]) < 25).mean() > 0.15  # asphalt


def test_progress_is_monotone_and_finishes():
    seen: list[float] = []
    generate_city(CityParams(seed=1, points=MIN_POINTS), progress=seen.append)
    assert seen and seen[-1] == 1.0 and all(0.0 <= v <= 1.0 for v in seen)
    assert all(b > a for a, b in itertools.pairwise(seen)) and len(seen) >= 10


# ---------------------------------------------------------------------------------------------- validation


@pytest.mark.parametrize("points", [MIN_POINTS - 1, MAX_POINTS + 1, 0, -5, 150_000.0, True, "200000"])
def test_point_count_out_of_range_is_an_input_error(points):
    with pytest.raises(InputError) as err:
        generate_city(CityParams(points=points))
    assert err.value.code == "invalid_points" and err.value.status == 400
    assert str(MIN_POINTS) in err.value.message.replace(",", "")


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ({"sigma_m": -0.01}, "invalid_sigma"),
        ({"sigma_m": 2.0}, "invalid_sigma"),
        ({"outlier_fraction": 0.5}, "invalid_outlier_fraction"),
        ({"outlier_fraction": -0.01}, "invalid_outlier_fraction"),
        ({"size_m": (50.0, 50.0)}, "invalid_size"),
        ({"size_m": (170.0,)}, "invalid_size"),
        ({"wall_density": 0.0}, "invalid_wall_density"),
        ({"rotation_deg": math.nan}, "invalid_rotation"),
        ({"seed": -1}, "invalid_seed"),
    ],
)
def test_other_parameters_are_validated(change, code):
    with pytest.raises(InputError) as err:
        generate_city(CityParams(points=MIN_POINTS, **change))
    assert err.value.code == code


@pytest.mark.slow
def test_five_million_points_generate():
    c = generate_city(CityParams(seed=7, points=MAX_POINTS))
    assert len(c.xyz) == MAX_POINTS and c.xyz.dtype == np.float64
    assert abs((c.labels == LABEL_OUTLIER).mean() - 0.02) <= 0.002


# ---------------------------------------------------------------------------------------------- writing


def test_write_demo_city_writes_cloud_and_truth(tmp_path):
    params = CityParams(seed=4, points=MIN_POINTS)
    out = tmp_path / "site" / "village.npy"
    seen: list[float] = []
    summary = write_demo_city(out, params, progress=seen.append)
    city = generate_city(params)
    table = np.load(out)
    assert table.shape == (MIN_POINTS, 6)
    assert np.array_equal(table[:, :3], city.xyz) and np.array_equal(table[:, 3:].astype(np.uint8), city.rgb)
    truth_path = tmp_path / "site" / "village.truth.json"
    assert truth_path_for(out) == truth_path
    truth = json.loads(truth_path.read_text())
    assert truth == dict(city.truth, cloud_file="village.npy")
    assert summary == {
        "points": MIN_POINTS, "planes": len(truth["planes"]), "buildings": len(truth["buildings"]),
        "path": str(out), "truth_path": str(truth_path), "area_m2": truth["area_m2"],
    }
    assert seen[-1] == 1.0 and all(b > a for a, b in itertools.pairwise(seen))


def test_write_demo_city_as_laz_keeps_millimetres(tmp_path):
    params = CityParams(seed=4, points=MIN_POINTS)
    out = tmp_path / "village.laz"
    write_demo_city(out, params)
    city = generate_city(params)
    las = laspy.read(str(out))
    xyz = np.column_stack([las.x, las.y, las.z])
    assert len(xyz) == MIN_POINTS and np.abs(xyz - city.xyz).max() <= 0.0005 + 1e-9
    assert (tmp_path / "village.truth.json").exists()


def test_write_demo_city_rejects_unknown_extensions_before_work(tmp_path):
    with pytest.raises(InputError) as err:
        write_demo_city(tmp_path / "village.obj", CityParams(points=MIN_POINTS))
    assert err.value.code == "unsupported_format"
    assert list(tmp_path.iterdir()) == []
