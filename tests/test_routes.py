"""Routes on the cell graph of the session's built demo city: exact, inside the cells, comparable."""

from __future__ import annotations

import numpy as np
import pytest

from workers.navcells import Cell
from workers.routes import (
    OBJECTIVES,
    RouteError,
    Vehicle,
    astar,
    best_on_rect,
    build_graph,
    cost_model,
    dijkstra,
    load_graph,
    path_cost,
    plan_route,
    pull_string,
    surface_distance,
)


@pytest.fixture(scope="module")
def city(nav_city_data):
    data_dir, map_id = nav_city_data
    g, nav = load_graph(data_dir / "maps" / map_id)
    return g, nav


def _pairs(g, n, seed, band="aerial"):
    rng = np.random.default_rng(seed)
    ok = np.flatnonzero(np.ones(len(g), bool) if band == "aerial" else g.kinds == "ground")
    out = []
    while len(out) < n:
        a, b = rng.choice(ok, 2, replace=False)
        pa = g.lo[a] + (0.1 + 0.8 * rng.random(3)) * (g.hi[a] - g.lo[a])
        pb = g.lo[b] + (0.1 + 0.8 * rng.random(3)) * (g.hi[b] - g.lo[b])
        out.append((pa, pb))
    return out


def test_astar_costs_equal_dijkstra_on_every_objective(city):
    g, nav = city
    for obj in OBJECTIVES:
        for pa, pb in _pairs(g, 6, seed=len(obj)):
            try:
                ra = plan_route(g, nav.cells, pa, pb, obj, search="astar")
            except RouteError as e:
                assert e.code == "unreachable"
                with pytest.raises(RouteError):
                    plan_route(g, nav.cells, pa, pb, obj, search="dijkstra")
                continue
            rd = plan_route(g, nav.cells, pa, pb, obj, search="dijkstra")
            assert ra.cost == pytest.approx(rd.cost, rel=1e-9, abs=1e-9), (obj, ra.cost, rd.cost)


def test_astar_equals_dijkstra_on_random_graphs():
    """Random box partitions (recursive cuts of a 20 x 16 x 8 block): every pair, every cost."""
    from workers.navcells import box_neighbors

    for seed in range(4):
        rng = np.random.default_rng(seed)
        boxes = [(np.array([0, 0, 0]), np.array([20, 16, 8]))]
        for _ in range(60):
            i = int(rng.integers(len(boxes)))
            lo, hi = boxes[i]
            a = int(rng.integers(3))
            if hi[a] - lo[a] < 2:
                continue
            cut = int(rng.integers(lo[a] + 1, hi[a]))
            h1, l2 = hi.copy(), lo.copy()
            h1[a], l2[a] = cut, cut
            boxes[i] = (lo, h1)
            boxes.append((l2, hi))
        lo = np.array([b[0] for b in boxes], float)
        hi = np.array([b[1] for b in boxes], float)
        nb = box_neighbors(lo.astype(int), hi.astype(int))
        cells = [Cell(i, "aerial", lo[i], hi[i], nb[i]) for i in range(len(lo))]
        g = build_graph(cells)
        g.min_eigen = rng.random(len(g)) * 2
        g.surface_m = rng.random(len(g)) * 8
        allowed = np.ones(len(g), bool)
        for obj in ("shortest", "localizable", "safest"):
            cost, hw = cost_model(g, obj)
            for _ in range(10):
                s, t = (int(x) for x in rng.choice(len(g), 2, replace=False))
                sp, tp = g.centre[s], {t: g.centre[t]}
                a = astar(g, s, {t}, sp, tp, cost, hw, allowed)
                d = dijkstra(g, s, {t}, sp, tp, cost, allowed)
                assert a[0] == pytest.approx(d[0], rel=1e-12), (seed, obj, a, d)


def _in_cells(g, pts):
    inside = np.zeros(len(pts), bool)
    for i in range(0, len(g), 512):
        inside |= ((pts[:, None] >= g.lo[None, i:i + 512] - 1e-9)
                   & (pts[:, None] <= g.hi[None, i:i + 512] + 1e-9)).all(axis=2).any(axis=1)
    return inside


def _dense(poly, step=0.05):
    out = [poly[:1]]
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        out.append(a + (np.arange(1, n + 1) / n)[:, None] * (b - a))
    return np.concatenate(out)


@pytest.mark.parametrize("band", ["aerial", "ground"])
def test_polylines_stay_in_their_cells_and_keep_the_clearance(city, band):
    """Every route's polyline, sampled every 5 cm, lies in the route's own cells (closed boxes) and
    at least the map's clearance (minus 1 mm) from every triangle (exact point-triangle distance)."""
    g, nav = city
    routed = 0
    for obj in OBJECTIVES:
        for pa, pb in _pairs(g, 4, seed=7 + len(obj), band=band):
            try:
                r = plan_route(g, nav.cells, pa, pb, obj, Vehicle(band=band))
            except RouteError as e:
                assert e.code == "unreachable"
                continue
            routed += 1
            assert np.allclose(r.polyline[0], pa) and np.allclose(r.polyline[-1], pb)
            pts = _dense(r.polyline)
            lo, hi = g.lo[r.cells], g.hi[r.cells]
            inside = ((pts[:, None] >= lo[None] - 1e-7) & (pts[:, None] <= hi[None] + 1e-7)).all(axis=2).any(axis=1)
            assert inside.all(), (obj, pts[~inside][:3])
            if band == "ground":
                assert all(g.kinds[c] == "ground" for c in r.cells)
            d = surface_distance(nav.tri, pts)
            assert d.min() >= g.clearance_map_m - 1e-3, (obj, d.min())
            assert r.length_m == pytest.approx(float(np.linalg.norm(np.diff(r.polyline, axis=0), axis=1).sum()))
    assert routed >= 6


def test_pulled_string_is_no_longer_than_the_portal_centres_and_straight_when_free():
    rng = np.random.default_rng(3)
    # a straight corridor of 5 boxes along x: the pulled string is the straight segment
    portals = [(np.array([x, 0.0, 0.0]), np.array([x, 4.0, 3.0]), 0) for x in (2.0, 4.0, 6.0, 8.0)]
    s, t = np.array([0.5, 0.5, 0.5]), np.array([9.5, 3.5, 2.5])
    poly = pull_string(s, t, portals)
    assert np.linalg.norm(np.diff(poly, axis=0), axis=1).sum() == pytest.approx(np.linalg.norm(t - s), abs=1e-6)
    # an L-bend: the optimum touches the inner corner; compare with a brute-force grid on each portal
    a, b = np.array([0.0, 0.0, 0.0]), np.array([3.0, 3.0, 0.0])
    x = best_on_rect(a, b, np.array([1.0, 1.5, -1.0]), np.array([1.0, 4.0, 1.0]), 0)
    u = np.linspace(1.5, 4.0, 501)
    w = np.linspace(-1.0, 1.0, 201)
    grid = np.stack(np.meshgrid([1.0], u, w, indexing="ij"), axis=-1).reshape(-1, 3)
    f = np.linalg.norm(grid - a, axis=1) + np.linalg.norm(grid - b, axis=1)
    assert np.linalg.norm(x - a) + np.linalg.norm(x - b) <= f.min() + 1e-9
    for _ in range(50):
        plo = rng.uniform(-3, 0, 3)
        phi = plo + rng.uniform(0.5, 3, 3)
        ax = int(rng.integers(3))
        phi[ax] = plo[ax]
        a, b = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
        x = best_on_rect(a, b, plo, phi, ax)
        o = [i for i in range(3) if i != ax]
        g0 = np.linspace(plo[o[0]], phi[o[0]], 121)
        g1 = np.linspace(plo[o[1]], phi[o[1]], 121)
        m0, m1 = np.meshgrid(g0, g1, indexing="ij")
        grid = np.zeros((m0.size, 3))
        grid[:, ax] = plo[ax]
        grid[:, o[0]], grid[:, o[1]] = m0.ravel(), m1.ravel()
        f = np.linalg.norm(grid - a, axis=1) + np.linalg.norm(grid - b, axis=1)
        assert np.linalg.norm(x - a) + np.linalg.norm(x - b) <= f.min() + 1e-7


def test_least_data_never_streams_more_than_shortest(city):
    g, nav = city
    assert g.sizes is not None
    n = 0
    for pa, pb in _pairs(g, 12, seed=11):
        try:
            sh = plan_route(g, nav.cells, pa, pb, "shortest")
        except RouteError:
            continue
        ld = plan_route(g, nav.cells, pa, pb, "least_data")
        assert ld.stream["total_bytes"] <= sh.stream["total_bytes"], (sh.stream["total_bytes"], ld.stream["total_bytes"])
        # the stream plan prices exactly the route's cells, by the stream-plan code
        assert ld.stream["cells"] == ld.cells and sh.stream["cells"] == sh.cells
        n += 1
    assert n >= 8


def test_each_objective_is_optimal_on_its_own_cost(city):
    """Over seeded pairs, each objective's route costs (by its own edge costs) no more than the
    shortest route's cells do, and the shortest route's graph length is the least."""
    g, nav = city
    n = 0
    for pa, pb in _pairs(g, 5, seed=21):
        try:
            sh = plan_route(g, nav.cells, pa, pb, "shortest")
        except RouteError:
            continue
        n += 1
        for obj in OBJECTIVES:
            r = plan_route(g, nav.cells, pa, pb, obj)
            assert r.cost == pytest.approx(path_cost(g, r.cells, pa, pb, obj), rel=1e-9)
            assert r.cost <= path_cost(g, sh.cells, pa, pb, obj) + 1e-9
            assert sh.cost <= path_cost(g, r.cells, pa, pb, "shortest") + 1e-9
    assert n >= 3


def test_unreachable_and_bad_endpoints_are_named(city):
    g, nav = city
    with pytest.raises(RouteError) as e:
        plan_route(g, nav.cells, np.array([1e6, 0.0, 0.0]), 0)
    assert e.value.code == "no_cell_at_point"
    aerial = int(np.flatnonzero(g.kinds == "aerial")[-1])
    ground = int(np.flatnonzero(g.kinds == "ground")[0])
    with pytest.raises(RouteError) as e:
        plan_route(g, nav.cells, ground, aerial, vehicle=Vehicle(band="ground"))
    assert e.value.code == "no_cell_in_band"
    with pytest.raises(RouteError) as e:
        plan_route(g, nav.cells, ground, aerial, vehicle=Vehicle(clearance_m=5.0))
    assert e.value.code == "clearance_unavailable"
    # two separate components: a graph of two boxes that do not touch
    cells = [Cell(0, "aerial", np.zeros(3), np.ones(3), []), Cell(1, "aerial", np.full(3, 3.0), np.full(3, 4.0), [])]
    g2 = build_graph(cells)
    with pytest.raises(RouteError) as e:
        plan_route(g2, cells, np.full(3, 0.5), np.full(3, 3.5))
    assert e.value.code == "unreachable"
    assert e.value.details["start_component"] != e.value.details["goal_components"][0]
