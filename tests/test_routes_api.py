"""POST /api/maps/{map_id}/routes and GET /api/maps/{map_id}/visibility on the session's built demo city."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import Database
from server.settings import Settings
from tests.conftest import BOOTSTRAP, assert_error
from workers.routes import OBJECTIVES, Vehicle, components, load_graph, path_cost, plan_route
from workers.visibility import Visibility

H = {"Authorization": f"Bearer {BOOTSTRAP}"}


@pytest.fixture(scope="module")
def world(tmp_path_factory, nav_city_data):
    data_dir, map_id = nav_city_data
    tmp = tmp_path_factory.mktemp("routes-api")
    shutil.copytree(data_dir, tmp / "data")  # this module writes sensors and reports
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=0)
    g, nav = load_graph(tmp / "data" / "maps" / map_id)
    vis = Visibility.of_nav(nav)
    with TestClient(create_app(settings)) as c:
        yield c, map_id, g, nav, vis


def _interior(g, cell: int, rng) -> np.ndarray:
    return g.lo[cell] + (0.2 + 0.6 * rng.random(3)) * (g.hi[cell] - g.lo[cell])


def _xyz(p) -> dict:
    return dict(zip("xyz", (float(v) for v in p), strict=True))


def _pair(g, seed: int, band: str = "aerial"):
    """Two seeded points in cells of one component of the band, at least 30 m apart."""
    allowed = np.ones(len(g), bool) if band == "aerial" else g.kinds == "ground"
    lab = components(g, allowed)
    rng = np.random.default_rng(seed)
    ok = np.flatnonzero(allowed)
    while True:
        a, b = rng.choice(ok, 2, replace=False)
        if lab[a] == lab[b] and np.linalg.norm(g.centre[a] - g.centre[b]) > 30:
            return int(a), int(b), _interior(g, a, rng), _interior(g, b, rng)


def _route(c, map_id, **body):
    return c.post(f"/api/maps/{map_id}/routes", headers=H, json=body)


def test_routes_between_points_and_between_cells_are_the_workers_plan(world):
    c, map_id, g, nav, _vis = world
    a, b, pa, pb = _pair(g, seed=3)
    for start, goal, ws, wg, vehicle in (
            (_xyz(pa), _xyz(pb), pa, pb, Vehicle()),
            ({"cell": a}, {"cell": b}, a, b, Vehicle(speed_mps=2.5)),
    ):
        r = _route(c, map_id, start=start, goal=goal, vehicle={"band": "aerial", "speed_mps": vehicle.speed_mps})
        assert r.status_code == 200, r.text
        got = r.json()
        want = plan_route(g, nav.cells, ws, wg, "shortest", vehicle)
        assert got["objective"] == "shortest" and got["vantage"] is None
        assert got["cells"] == want.cells and got["cells"][0] == a and got["cells"][-1] == b
        assert np.allclose(got["polyline"], want.polyline, atol=2e-6)
        assert got["length_m"] == pytest.approx(want.length_m, abs=1e-5)
        assert got["duration_s"] == pytest.approx(want.length_m / vehicle.speed_mps, abs=1e-5)
        assert got["cost"] == pytest.approx(want.cost, abs=1e-5)
        f = got["figures"]
        assert f["length_m"] == want.figures["length_m"] and f["duration_s"] == want.figures["duration_s"]
        assert f["worst_lambda_min"] == want.figures["worst_min_eigen"]
        assert f["least_clearance_m"] == want.figures["clearance_m"] >= 1.0 - 1e-6  # the map's clearance
        # CONTRACT.md's names for the same figures
        assert got["path"] == got["polyline"] and got["bytes"] == f["bytes"]
        assert got["metrics"] == {"length_m": f["length_m"], "bytes": f["bytes"],
                                  "min_localizability": f["worst_lambda_min"], "min_clearance_m": f["least_clearance_m"]}
        # the stream is stream-plan's answer for the same polyline and speed, and crosses the route's cells
        sp = c.post(f"/api/maps/{map_id}/stream-plan", headers=H,
                    json={"path": got["polyline"], "speed_mps": vehicle.speed_mps})
        assert sp.status_code == 200, sp.text
        # a route's stream prices the up-front alternatives as stream-plan does
        plan = sp.json()
        assert plan["strategies"]["stream"] == plan["total_bytes"] and plan["cheapest"] in plan["strategies"]
        assert got["stream"] == plan
        assert got["stream"]["cells"] == got["cells"] and f["bytes"] == got["stream"]["total_bytes"]
        # the same stream the workers price along the route's own cell visits
        assert want.stream is not None and got["stream"]["total_bytes"] == want.stream["total_bytes"]


def test_every_objective_answers_and_they_compare(world):
    c, map_id, g, nav, _vis = world
    a, b, pa, pb = _pair(g, seed=11)
    got = {}
    for obj in OBJECTIVES:
        r = _route(c, map_id, start=_xyz(pa), goal=_xyz(pb), objective=obj)
        assert r.status_code == 200, (obj, r.text)
        got[obj] = r.json()
        want = plan_route(g, nav.cells, pa, pb, obj)
        assert got[obj]["objective"] == obj and got[obj]["cells"] == want.cells
        assert got[obj]["cost"] == pytest.approx(want.cost, rel=1e-9, abs=1e-5)
        for x, y in zip(got[obj]["cells"][:-1], got[obj]["cells"][1:], strict=True):
            assert y in nav.cells[x].neighbors
    # least_data minimises bytes + 1 byte per metre of graph length: at most shortest's bytes plus that slack
    slack = got["shortest"]["length_m"] * 2
    assert got["least_data"]["figures"]["bytes"] <= got["shortest"]["figures"]["bytes"] + slack
    # each objective's route costs no more, by that objective, than any other objective's route
    for obj in OBJECTIVES:
        for other in OBJECTIVES:
            assert got[obj]["cost"] <= path_cost(g, got[other]["cells"], pa, pb, obj) + 1e-6, (obj, other)


def test_route_errors_answer_422_with_their_codes(world):
    c, map_id, g, nav, _vis = world
    a, b, pa, pb = _pair(g, seed=5)
    err = assert_error(_route(c, map_id, start=_xyz(pa), goal={"x": pb[0], "y": pb[1], "z": -50.0}), 422,
                       "no_cell_at_point")
    assert err["details"]["goal"] == [pb[0], pb[1], -50.0]
    assert_error(_route(c, map_id, start={"cell": len(g) + 5}, goal={"cell": b}), 422, "no_cell_at_point")
    aerial = int(np.flatnonzero(g.kinds == "aerial")[0])
    ground = int(np.flatnonzero(g.kinds == "ground")[0])
    err = assert_error(_route(c, map_id, start={"cell": aerial}, goal={"cell": ground}, vehicle={"band": "ground"}),
                       422, "no_cell_in_band")
    assert err["details"] == {"start": aerial, "kind": "aerial"}
    err = assert_error(_route(c, map_id, start={"cell": a}, goal={"cell": b}, vehicle={"clearance_m": 5.0}), 422,
                       "clearance_unavailable")
    assert err["details"] == {"map_clearance_m": 1.0, "vehicle_clearance_m": 5.0}
    # separate components of the ground band
    lab = components(g, g.kinds == "ground")
    first = np.flatnonzero(lab == 0)[0]
    other = np.flatnonzero(lab > 0)
    assert len(other), "the demo city's ground band is in one piece: no unreachable pair to test"
    err = assert_error(_route(c, map_id, start={"cell": int(first)}, goal={"cell": int(other[0])},
                              vehicle={"band": "ground"}), 422, "unreachable")
    assert err["details"]["start_component"] != err["details"]["goal_components"][0]
    # the schema's own refusals
    for body in ({"start": {"cell": a}, "goal": {"cell": b}, "objective": "fastest"},
                 {"start": {"cell": a}, "goal": {"cell": b}, "vehicle": {"speed_mps": 0}},
                 {"start": {"x": 1e8, "y": 0, "z": 0}, "goal": {"cell": b}},
                 {"start": {"cell": a}, "goal": {"see": {"x": 1.0, "y": 2.0}}}):
        assert_error(_route(c, map_id, **body), 422, "validation_error")
    assert_error(_route(c, "map_ffffffffffffffff", start={"cell": a}, goal={"cell": b}), 404, "map_not_found")


def _surface_point(g, vis, rng) -> np.ndarray:
    """A seeded point on a triangle that some cell sees (the centroid of a random triangle)."""
    while True:
        p = vis.tri[rng.integers(len(vis.tri))].mean(axis=0)
        if vis.brute_force(p):
            return p


def test_see_goals_end_in_a_cell_that_sees_the_point(world):
    c, map_id, g, nav, vis = world
    rng = np.random.default_rng(7)
    p = _surface_point(g, vis, rng)
    seers = {s.cell: s for s in vis.brute_force(p)}
    start = next(int(x) for x in rng.permutation(len(g)) if int(x) not in seers)
    r = _route(c, map_id, start={"cell": start}, goal={"see": _xyz(p)})
    assert r.status_code == 200, r.text
    got = r.json()
    want = plan_route(g, nav.cells, start, sorted(seers), "shortest")
    assert got["cells"] == want.cells and got["cost"] == pytest.approx(want.cost, abs=1e-5)
    last = got["cells"][-1]
    seen = c.get(f"/api/maps/{map_id}/visibility", headers=H, params=_xyz(p)).json()
    by_cell = {s["cell"]: s for s in seen["cells"]}
    assert last in by_cell and set(by_cell) == set(seers)
    v = got["vantage"]
    assert v["cell"] == last and np.allclose(v["point"], p) and v["event_id"] is None
    assert (v["distance_m"], v["l_value"], v["samples"]) == (by_cell[last]["distance_m"], by_cell[last]["l_value"],
                                                            by_cell[last]["samples"])
    # the route stops at the first cell that sees the point
    assert all(x not in seers for x in got["cells"][:-1])
    # from a cell that sees it already: a route of no length, the first cell's GLB its whole stream
    r = _route(c, map_id, start={"cell": last}, goal={"see": _xyz(p)})
    assert r.status_code == 200, r.text
    z = r.json()
    assert z["cells"] == [last] and z["length_m"] == 0 and z["stream"]["transitions"] == []
    assert z["stream"]["total_bytes"] == z["stream"]["initial_bytes"] > 0


def test_a_point_no_cell_sees_is_not_visible(world, monkeypatch):
    """No point of the demo city is hidden from every cell (its wall planes leave gaps: points under the
    ground and inside buildings were all seen), so the visibility answer is emptied here to check the 422."""
    c, map_id, g, _nav, _vis = world
    monkeypatch.setattr(Visibility, "point", lambda self, p: [])
    err = assert_error(_route(c, map_id, start={"cell": 0}, goal={"see": {"x": 1.0, "y": 2.0, "z": 3.0}}), 422,
                       "not_visible")
    assert err["details"] == {"point": [1.0, 2.0, 3.0]}


def test_see_event_goals(world):
    c, map_id, g, nav, vis = world
    db_path = c.app.state.navtiles.settings.db_path
    p = _surface_point(g, vis, np.random.default_rng(13))
    assert c.post("/api/sensors", headers=H, json={"id": "mic1", "kind": "acoustic", "map_id": map_id,
                                                   "position": {"x": 1.0, "y": 2.0, "z": 0.5}}).status_code == 201
    assert c.post("/api/sensors", headers=H, json={"id": "geo1", "kind": "acoustic",
                                                   "position": {"lat": 35.0, "lon": 139.0, "alt": 5.0}}
                  ).status_code == 201
    reports = [{"id": "shot", "sensor_id": "mic1", "time": "2026-03-01T10:00:00Z", "type": "acoustic_event",
                "label": "gunshot", "position": _xyz(p)},
               {"id": "far", "sensor_id": "geo1", "time": "2026-03-01T10:00:01Z", "type": "acoustic_event",
                "label": "gunshot"}]
    assert c.post("/api/reports", headers=H, json={"reports": reports}).json()["accepted"] == 2
    events = {e["report_id"]: e for e in c.get("/api/events", headers=H).json()["events"]}
    shot = events["shot"]["id"]
    start = int(np.flatnonzero(g.kinds == "ground")[0])
    r = _route(c, map_id, start={"cell": start}, goal={"see_event": shot}, objective="least_data")
    assert r.status_code == 200, r.text
    got = r.json()
    seers = sorted(s.cell for s in vis.brute_force(p))
    want = plan_route(g, nav.cells, start, seers, "least_data")
    assert got["cells"] == want.cells and got["objective"] == "least_data"
    assert got["vantage"]["event_id"] == shot and np.allclose(got["vantage"]["point"], p)
    seen = c.get(f"/api/maps/{map_id}/visibility", headers=H, params=_xyz(p)).json()
    assert got["cells"][-1] in {s["cell"] for s in seen["cells"]}
    assert_error(_route(c, map_id, start={"cell": start}, goal={"see_event": "ev_nope"}), 404, "event_not_found")
    assert_error(_route(c, map_id, start={"cell": start}, goal={"see_event": events["far"]["id"]}), 422,
                 "event_not_map_local")
    # an event stored without a position, and one in another map's frame
    with Database(db_path).transaction() as conn:
        conn.execute("UPDATE events SET frame = NULL, px = NULL, py = NULL, pz = NULL WHERE id = ?",
                     (events["far"]["id"],))
        conn.execute("UPDATE events SET map_id = 'map_0000000000000000' WHERE id = ?", (shot,))
    assert_error(_route(c, map_id, start={"cell": start}, goal={"see_event": events["far"]["id"]}), 422,
                 "event_without_position")
    err = assert_error(_route(c, map_id, start={"cell": start}, goal={"see_event": shot}), 422, "event_other_map")
    assert err["details"] == {"event_id": shot, "map_id": "map_0000000000000000"}


def test_visibility_by_point_and_by_cell(world):
    c, map_id, g, nav, vis = world
    rng = np.random.default_rng(21)
    for p in (_surface_point(g, vis, rng), _interior(g, int(rng.integers(len(g))), rng)):
        r = c.get(f"/api/maps/{map_id}/visibility", headers=H, params=_xyz(p))
        assert r.status_code == 200, r.text
        got = r.json()
        assert np.allclose(got["point"], p) and got["cell"] is None
        want = vis.brute_force(p)  # the exact test from every cell
        assert [s["cell"] for s in got["cells"]] == [s.cell for s in want] and want
        assert [s["samples"] for s in got["cells"]] == [s.samples for s in want]
        assert np.allclose([s["distance_m"] for s in got["cells"]], [s.distance_m for s in want], atol=1e-6)
        assert np.allclose([s["l_value"] for s in got["cells"]], [s.l_value for s in want], atol=1e-6)
        assert all(s["id"] == s["cell"] and s["l"] == s["l_value"] for s in got["cells"])  # CONTRACT.md's names
    cell = int(rng.integers(len(g)))
    r = c.get(f"/api/maps/{map_id}/visibility", headers=H, params={"cell": cell})
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["point"] is None and got["cell"] == cell
    want = vis.cell(cell)
    assert [s["cell"] for s in got["cells"]] == [s.cell for s in want] and cell not in {s.cell for s in want}
    # the cell's own neighbours see into it through their shared face
    assert set(nav.cells[cell].neighbors) <= {s.cell for s in want}
    for params in ({}, {"x": 1.0, "y": 2.0}, {"x": 1.0, "y": 2.0, "z": 3.0, "cell": 0}):
        assert_error(c.get(f"/api/maps/{map_id}/visibility", headers=H, params=params), 422,
                     "invalid_visibility_query")
    assert_error(c.get(f"/api/maps/{map_id}/visibility", headers=H, params={"x": 1e8, "y": 0, "z": 0}), 422,
                 "validation_error")
    assert_error(c.get(f"/api/maps/{map_id}/visibility", headers=H, params={"cell": len(g)}), 404, "cell_not_found")
