"""WGS 84 at the API's edges: sensors, events, events.geojson, stream plans, routes and tours of a
georeferenced map in lon, lat, height as well as in the map-local frame.

The session's built demo city is copied twice: ``geo`` has its row's georef set (EPSG:28992, its local
origin at RD 85000, 446000, 0, near Delft), ``plain`` is left as built (not georeferenced).
"""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pyproj
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import Database
from server.geoframe import to_local, to_wgs84
from server.settings import Settings
from tests.conftest import BOOTSTRAP, assert_error
from workers.geo import georef_for
from workers.routes import components, load_graph

H = {"Authorization": f"Bearer {BOOTSTRAP}"}
ORIGIN = (85_000.0, 446_000.0, 0.0)
GEOREF = georef_for("EPSG:28992", ORIGIN, 1.0)
#: pyproj directly, not through workers.geo: RD New (x, y, height taken as ellipsoidal) → lon, lat, h
RD_TO_WGS84 = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:4979", always_xy=True)


def rd_wgs84(local) -> np.ndarray:
    """(N, 3) map-local metres → [lon, lat, h] by pyproj, independently of the server's code."""
    p = np.asarray(local, float).reshape(-1, 3) + np.asarray(ORIGIN)
    return np.stack(RD_TO_WGS84.transform(p[:, 0], p[:, 1], p[:, 2]), axis=1)


def metres(lonlath_a, lonlath_b) -> float:
    """Largest distance between two lists of [lon, lat, h] points, metres (local tangent approximation)."""
    a, b = np.asarray(lonlath_a, float).reshape(-1, 3), np.asarray(lonlath_b, float).reshape(-1, 3)
    lat = np.radians(a[:, 1])
    de = np.radians(a[:, 0] - b[:, 0]) * 6_378_137.0 * np.cos(lat)
    dn = np.radians(a[:, 1] - b[:, 1]) * 6_378_137.0
    return float(np.max(np.sqrt(de ** 2 + dn ** 2 + (a[:, 2] - b[:, 2]) ** 2)))


@pytest.fixture(scope="module")
def worlds(tmp_path_factory, nav_city_data):
    data_dir, map_id = nav_city_data
    tmp = tmp_path_factory.mktemp("wgs84-api")
    out = {}
    for name in ("geo", "plain"):
        shutil.copytree(data_dir, tmp / name)  # this module writes sensors, reports and tours
        settings = Settings(data_dir=tmp / name, bootstrap_key=BOOTSTRAP, workers=0)
        if name == "geo":
            with Database(settings.db_path).transaction() as conn:
                conn.execute("UPDATE maps SET georef = ? WHERE id = ?", (json.dumps(GEOREF.to_json()), map_id))
        out[name] = settings
    g, _nav = load_graph(data_dir / "maps" / map_id)
    with TestClient(create_app(out["geo"])) as geo, TestClient(create_app(out["plain"])) as plain:
        yield {"geo": geo, "plain": plain, "map_id": map_id, "graph": g}


def _sensor(c, **body) -> dict:
    r = c.post("/api/sensors", headers=H, json={"kind": "acoustic", **body})
    assert r.status_code == 201, r.text
    return r.json()


def _lla(p: dict) -> list[float]:
    return [p["lon"], p["lat"], p["alt"]]


def _xyz(p) -> list[float]:
    return [p["x"], p["y"], p["z"]] if isinstance(p, dict) else [float(v) for v in p]


def test_a_sensor_round_trips_local_wgs84_local_within_a_millimetre(worlds):
    c, map_id = worlds["geo"], worlds["map_id"]
    rng = np.random.default_rng(17)
    for i in range(5):
        local = [float(v) for v in rng.uniform([-50, -40, -2], [50, 40, 30])]
        a = _sensor(c, id=f"rt-local-{i}", map_id=map_id, position=dict(zip("xyz", local, strict=True)))
        assert a["frame"] == "map_local" and _xyz(a["position_local"]) == local
        assert metres(_lla(a["position_wgs84"]), rd_wgs84(local)) < 1e-4
        b = _sensor(c, id=f"rt-wgs84-{i}", map_id=map_id, position=a["position_wgs84"])
        assert b["frame"] == "wgs84" and b["position"] == a["position_wgs84"] == b["position_wgs84"]
        assert np.max(np.abs(np.subtract(_xyz(b["position_local"]), local))) < 1e-4  # 1 mm asked; µm held
        assert c.get(f"/api/sensors/{b['id']}", headers=H).json() == b
    listed = {s["id"]: s for s in c.get("/api/sensors", headers=H).json()["sensors"]}
    assert listed["rt-wgs84-0"]["position_local"] == c.get("/api/sensors/rt-wgs84-0", headers=H).json()["position_local"]
    # near Delft, as RD New puts 85000, 446000
    lon, lat, _ = _lla(listed["rt-local-0"]["position_wgs84"])
    assert 4.3 < lon < 4.4 and 51.9 < lat < 52.1


def test_a_wgs84_sensor_is_at_its_local_position_and_at_its_lon_lat_in_geojson(worlds):
    c, map_id = worlds["geo"], worlds["map_id"]
    local = [12.5, -7.25, 3.0]
    lon, lat, h = (float(v) for v in rd_wgs84(local)[0])
    s = _sensor(c, id="gps-mic", map_id=map_id, position={"lat": lat, "lon": lon, "alt": h})
    assert np.max(np.abs(np.subtract(_xyz(s["position_local"]), local))) < 1e-3
    _sensor(c, id="local-mic", map_id=map_id, position={"x": -20.0, "y": 15.0, "z": 1.5})
    _sensor(c, id="mapless", position={"lat": 35.0, "lon": 139.0, "alt": 5.0})
    reports = [
        {"id": "r-gps", "sensor_id": "gps-mic", "time": "2026-03-02T10:00:00Z", "type": "acoustic_event",
         "label": "gunshot"},
        {"id": "r-local", "sensor_id": "local-mic", "time": "2026-03-02T10:00:01Z", "type": "acoustic_event",
         "label": "engine"},
        {"id": "r-local-pos", "sensor_id": "gps-mic", "time": "2026-03-02T10:00:02Z", "type": "acoustic_event",
         "label": "gunshot", "position": {"x": 30.0, "y": 20.0, "z": 2.0}},
        {"id": "r-mapless", "sensor_id": "mapless", "time": "2026-03-02T10:00:03Z", "type": "acoustic_event",
         "label": "siren"},
    ]
    assert c.post("/api/reports", headers=H, json={"reports": reports}).json()["accepted"] == 4
    since = {"since": "2026-03-02T00:00:00Z"}
    events = {e["report_id"]: e for e in c.get("/api/events", headers=H, params=since).json()["events"]}
    gps = events["r-gps"]
    assert gps["position"] == {"lat": lat, "lon": lon, "alt": h} == gps["position_wgs84"]
    assert np.max(np.abs(np.subtract(_xyz(gps["position_local"]), local))) < 1e-3
    for rid, want in (("r-local", [-20.0, 15.0, 1.5]), ("r-local-pos", [30.0, 20.0, 2.0])):
        e = events[rid]
        assert _xyz(e["position"]) == want == _xyz(e["position_local"])
        assert metres(_lla(e["position_wgs84"]), rd_wgs84(want)) < 1e-4
    assert events["r-mapless"]["position_local"] is None and events["r-mapless"]["map_id"] is None

    r = c.get("/api/events.geojson", headers=H, params=since)
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/geo+json")
    fc = r.json()
    assert fc["type"] == "FeatureCollection" and "crs" not in fc
    by_report = {f["properties"]["report_id"]: f for f in fc["features"]}
    assert set(by_report) == set(events)
    for f in fc["features"]:
        assert "crs" not in f and "crs" not in f["geometry"] and f["type"] == "Feature"
        lon_f, lat_f, _h = f["geometry"]["coordinates"]
        assert f["geometry"]["type"] == "Point" and len(f["geometry"]["coordinates"]) == 3
        assert -180.0 <= lon_f <= 180.0 and -90.0 <= lat_f <= 90.0
        assert f["properties"]["frame"] == "wgs84"  # every event of a georeferenced map, and the mapless one
    assert by_report["r-gps"]["geometry"]["coordinates"] == [lon, lat, h]
    assert np.max(np.abs(np.subtract(_xyz(by_report["r-gps"]["properties"]["position_local"]), local))) < 1e-3
    for rid, want in (("r-local", [-20.0, 15.0, 1.5]), ("r-local-pos", [30.0, 20.0, 2.0])):
        assert metres(by_report[rid]["geometry"]["coordinates"], rd_wgs84(want)) < 1e-4
        assert _xyz(by_report[rid]["properties"]["position_local"]) == want
    assert by_report["r-mapless"]["geometry"]["coordinates"] == [139.0, 35.0, 5.0]

    # the live stream carries both positions too
    r = c.get("/api/events/stream", headers=H, params={"after": gps["seq"] - 1, "max_events": 1, "timeout_s": 5})
    data = [json.loads(line[len("data: "):]) for line in r.text.splitlines() if line.startswith("data: ")]
    assert [d["id"] for d in data] == [gps["id"]] and data[0]["position_local"] == gps["position_local"]


def test_a_map_without_georeference_keeps_todays_frames(worlds):
    c, map_id = worlds["plain"], worlds["map_id"]
    s = _sensor(c, id="plain-mic", map_id=map_id, position={"x": 1.0, "y": 2.0, "z": 0.5})
    assert s["position_wgs84"] is None and _xyz(s["position_local"]) == [1.0, 2.0, 0.5]
    g = _sensor(c, id="plain-gps", map_id=map_id, position={"lat": 52.0, "lon": 4.37, "alt": 40.0})
    assert g["position_local"] is None and _lla(g["position_wgs84"]) == [4.37, 52.0, 40.0]
    reports = [{"id": f"p{i}", "sensor_id": sid, "time": f"2026-03-03T10:00:0{i}Z", "type": "acoustic_event",
                "label": "gunshot"} for i, sid in enumerate(("plain-mic", "plain-gps"))]
    assert c.post("/api/reports", headers=H, json={"reports": reports}).json()["accepted"] == 2
    fc = c.get("/api/events.geojson", headers=H, params={"since": "2026-03-03T00:00:00Z"}).json()
    local, gps = fc["features"]
    assert local["geometry"]["coordinates"] == [1.0, 2.0, 0.5] and local["properties"]["frame"] == "map_local"
    assert local["properties"]["position_local"] == {"x": 1.0, "y": 2.0, "z": 0.5}
    assert local["properties"]["position_wgs84"] is None and gps["properties"]["position_local"] is None
    assert gps["geometry"]["coordinates"] == [4.37, 52.0, 40.0] and gps["properties"]["frame"] == "wgs84"


def _cells(c, map_id) -> list[dict]:
    return c.get(f"/api/maps/{map_id}/cells", headers=H).json()["cells"]


def _centre(cell: dict) -> list[float]:
    return [(a + b) / 2 for a, b in zip(cell["min"], cell["max"], strict=True)]


def _comparable(plan: dict) -> dict:
    """What must be equal between a plan and the same plan through WGS 84: every cell and every byte."""
    return {"cells": plan["cells"], "initial_bytes": plan["initial_bytes"], "total_bytes": plan["total_bytes"],
            "skipped_points": plan["skipped_points"], "initial_ahead": plan["initial_ahead"],
            "transitions": [{k: v for k, v in t.items() if k != "t_s"} for t in plan["transitions"]]}


def _same_times(a: dict, b: dict) -> None:
    """Times and lengths agree to what a point moved by micrometres changes (answers keep 6 decimals)."""
    assert all(math.isclose(x["t_s"], y["t_s"], abs_tol=2e-6) for x, y in zip(a["transitions"], b["transitions"],
                                                                               strict=True))
    assert math.isclose(a["outside_m"], b["outside_m"], abs_tol=1e-4)
    assert math.isclose(a["length_m"], b["length_m"], abs_tol=1e-4)


def test_a_stream_plan_in_wgs84_is_the_plan_in_local_coordinates(worlds):
    geo, plain, map_id = worlds["geo"], worlds["plain"], worlds["map_id"]
    cells = _cells(geo, map_id)
    rng = np.random.default_rng(3)
    picks = rng.choice(len(cells), 6, replace=False)
    path = [_centre(cells[i]) for i in picks]
    for extra in ({}, {"deltas": "cached", "lookahead_s": 2.0}, {"lod": "coarse"}):
        local = geo.post(f"/api/maps/{map_id}/stream-plan", headers=H, json={"path": path, **extra})
        assert local.status_code == 200, local.text
        a = local.json()
        assert metres(a["path_wgs84"], rd_wgs84(path)) < 1e-4
        b = geo.post(f"/api/maps/{map_id}/stream-plan", headers=H,
                     json={"path": a["path_wgs84"], "frame": "wgs84", **extra}).json()
        assert _comparable(b) == _comparable(a) and len(a["cells"]) >= 2 and a["total_bytes"] > 0
        _same_times(a, b)
        assert b["path_wgs84"] == a["path_wgs84"]
        # the same local request on the map without georeference: the same plan, no WGS 84 path
        p = plain.post(f"/api/maps/{map_id}/stream-plan", headers=H, json={"path": path, **extra}).json()
        assert p["path_wgs84"] is None and {**p, "path_wgs84": a["path_wgs84"]} == a
    wgs = {"path": a["path_wgs84"], "frame": "wgs84"}
    err = assert_error(plain.post(f"/api/maps/{map_id}/stream-plan", headers=H, json=wgs), 422,
                       "map_not_georeferenced")
    assert err["details"][0]["field"] == "frame"
    bad = {"path": [[4.37, 95.0, 0.0], [4.37, 52.0, 0.0]], "frame": "wgs84"}
    assert_error(geo.post(f"/api/maps/{map_id}/stream-plan", headers=H, json=bad), 422, "validation_error")
    assert_error(geo.post(f"/api/maps/{map_id}/stream-plan", headers=H, json={**wgs, "frame": "ecef"}), 422,
                 "validation_error")


def _pair(g, seed: int):
    """Two seeded interior points in cells of one component, at least 30 m apart."""
    lab = components(g, np.ones(len(g), bool))
    rng = np.random.default_rng(seed)
    while True:
        a, b = (int(v) for v in rng.choice(len(g), 2, replace=False))
        if lab[a] == lab[b] and np.linalg.norm(g.centre[a] - g.centre[b]) > 30:
            return [(g.lo[i] + (0.2 + 0.6 * rng.random(3)) * (g.hi[i] - g.lo[i])).tolist() for i in (a, b)]


def _lla_obj(local) -> dict:
    lon, lat, h = (float(v) for v in rd_wgs84(local)[0])
    return {"lat": lat, "lon": lon, "alt": h}


def test_a_route_in_wgs84_is_the_route_in_local_coordinates(worlds):
    geo, plain, map_id, g = worlds["geo"], worlds["plain"], worlds["map_id"], worlds["graph"]
    for seed in (3, 11):
        pa, pb = _pair(g, seed)
        xyz = {"start": dict(zip("xyz", pa, strict=True)), "goal": dict(zip("xyz", pb, strict=True))}
        a = geo.post(f"/api/maps/{map_id}/routes", headers=H, json=xyz)
        assert a.status_code == 200, a.text
        a = a.json()
        b = geo.post(f"/api/maps/{map_id}/routes", headers=H,
                     json={"start": _lla_obj(pa), "goal": _lla_obj(pb)}).json()
        assert b["cells"] == a["cells"] and b["stream"]["total_bytes"] == a["stream"]["total_bytes"]
        assert _comparable(b["stream"]) == _comparable(a["stream"])
        _same_times(a["stream"], b["stream"])
        assert np.max(np.abs(np.subtract(b["polyline"], a["polyline"]))) < 1e-4
        assert len(a["path_wgs84"]) == len(a["polyline"])
        assert metres(a["path_wgs84"], rd_wgs84(a["polyline"])) < 1e-4
        back = to_local(GEOREF, a["path_wgs84"])  # the server's inverse: round trips to micrometres
        assert np.max(np.abs(back - np.asarray(a["polyline"]))) < 1e-4
        p = plain.post(f"/api/maps/{map_id}/routes", headers=H, json=xyz).json()
        assert p["path_wgs84"] is None and {**p, "path_wgs84": a["path_wgs84"]} == a
    # a point to see, given in WGS 84, and an event with a WGS 84 position on this map
    start = int(np.flatnonzero(g.kinds == "ground")[0])
    see_local = _route_see(geo, map_id, start, {"see": dict(zip("xyz", pb, strict=True))})
    see_wgs84 = _route_see(geo, map_id, start, {"see": _lla_obj(pb)})
    assert see_wgs84["cells"] == see_local["cells"]
    assert np.max(np.abs(np.subtract(see_wgs84["vantage"]["point"], pb))) < 1e-3
    assert metres(see_local["vantage"]["point_wgs84"], rd_wgs84(pb)) < 1e-4
    _sensor(geo, id="route-gps", map_id=map_id, position=_lla_obj(pb))
    assert geo.post("/api/reports", headers=H, json={"reports": [
        {"id": "route-shot", "sensor_id": "route-gps", "time": "2026-03-04T10:00:00Z", "type": "acoustic_event",
         "label": "gunshot"}]}).json()["accepted"] == 1
    event = geo.get("/api/events", headers=H, params={"since": "2026-03-04T00:00:00Z"}).json()["events"][0]
    seen_event = _route_see(geo, map_id, start, {"see_event": event["id"]})
    assert seen_event["cells"] == see_local["cells"]
    # WGS 84 on a map without georeference
    for body in ({"start": _lla_obj(pa), "goal": {"cell": start}},
                 {"start": {"cell": start}, "goal": _lla_obj(pb)},
                 {"start": {"cell": start}, "goal": {"see": _lla_obj(pb)}}):
        err = assert_error(plain.post(f"/api/maps/{map_id}/routes", headers=H, json=body), 422,
                           "map_not_georeferenced")
        assert err["details"][0]["map_id"] == map_id
    assert_error(geo.post(f"/api/maps/{map_id}/routes", headers=H,
                          json={"start": {"lat": 91.0, "lon": 4.0, "alt": 0.0}, "goal": {"cell": start}}),
                 422, "validation_error")


def _route_see(c, map_id, start: int, goal: dict) -> dict:
    r = c.post(f"/api/maps/{map_id}/routes", headers=H, json={"start": {"cell": start}, "goal": goal})
    assert r.status_code == 200, r.text
    return r.json()


VEHICLE = {"kind": "quadrotor", "speed_mps": 10.0, "turn_radius_m": 0.0}


def _tour_sensors(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{"id": f"t{i}", "x": float(x), "y": float(y), "data_bytes": 20_000.0, "rate_bps": 10_000.0,
             "comm_radius_m": 15.0} for i, (x, y) in enumerate(rng.uniform([-45, -35], [45, 35], (n, 2)))]


def _as_lat_lon(s: dict) -> dict:
    lon, lat, _ = rd_wgs84([s["x"], s["y"], 0.0])[0]
    out = {k: v for k, v in s.items() if k not in ("x", "y")}
    return {**out, "lat": float(lat), "lon": float(lon)}


def test_a_tour_in_wgs84_is_the_tour_in_local_coordinates(worlds):
    geo, plain, map_id = worlds["geo"], worlds["plain"], worlds["map_id"]
    sensors = _tour_sensors(5, 7)
    local = {"start": {"x": 0.0, "y": 0.0, "heading": 0.0}, "sensors": sensors, "vehicle": VEHICLE,
             "planner": "greedy"}
    r = geo.post("/api/tours", headers=H, json=local)
    assert r.status_code == 200, r.text
    bare = r.json()
    assert bare["map_id"] is None and bare["path_wgs84"] is None  # no map: today's answer
    a = geo.post("/api/tours", headers=H, json={**local, "map_id": map_id}).json()
    assert a["order"] == bare["order"] and a["path"] == bare["path"] and a["map_id"] == map_id
    assert len(a["path_wgs84"]) == len(a["path"]) and all(len(p) == 2 for p in a["path_wgs84"])
    flat = np.array([[x, y, 0.0] for x, y in a["path"]])
    assert metres([[*p, 0.0] for p in a["path_wgs84"]], rd_wgs84(flat) * [1, 1, 0]) < 1e-4
    start_wgs = _as_lat_lon({"x": 0.0, "y": 0.0})
    wgs = {**local, "map_id": map_id, "start": {"lat": start_wgs["lat"], "lon": start_wgs["lon"], "heading": 0.0},
           "sensors": [_as_lat_lon(s) for s in sensors]}
    r = geo.post("/api/tours", headers=H, json=wgs)
    assert r.status_code == 200, r.text
    b = r.json()
    assert b["order"] == a["order"] and math.isclose(b["length_m"], a["length_m"], abs_tol=1e-3)
    assert abs(b["start"]["x"]) < 1e-3 and abs(b["start"]["y"]) < 1e-3
    for want, got in zip(a["sensors"], b["sensors"], strict=True):
        assert abs(want["x"] - got["x"]) < 1e-3 and abs(want["y"] - got["y"]) < 1e-3
    assert geo.get(f"/api/tours/{b['id']}", headers=H).json() == b
    # registered sensors with WGS 84 positions take part with a georeferenced map_id
    for s in sensors[:2]:
        _sensor(geo, id=f"reg-{s['id']}", map_id=map_id, position={**_lla_obj([s["x"], s["y"], 0.0])},
                comm_radius_m=15.0, data_bytes=20_000.0, rate_bps=10_000.0)
    reg = {"start": local["start"], "sensor_ids": ["reg-t0", "reg-t1"], "vehicle": VEHICLE, "planner": "greedy"}
    err = assert_error(geo.post("/api/tours", headers=H, json=reg), 422, "sensor_not_local")
    r = geo.post("/api/tours", headers=H, json={**reg, "map_id": map_id})
    assert r.status_code == 200, r.text
    got = {s["id"]: s for s in r.json()["sensors"]}
    for s in sensors[:2]:
        assert abs(got[f"reg-{s['id']}"]["x"] - s["x"]) < 1e-3 and abs(got[f"reg-{s['id']}"]["y"] - s["y"]) < 1e-3
    # errors: WGS 84 without a map, on a map without georeference, an unknown map, mixed or half pairs
    no_map = {k: v for k, v in wgs.items() if k != "map_id"}
    err = assert_error(geo.post("/api/tours", headers=H, json=no_map), 422, "map_not_georeferenced")
    assert err["details"][0]["field"] == "start"
    assert_error(plain.post("/api/tours", headers=H, json=wgs), 422, "map_not_georeferenced")
    assert_error(geo.post("/api/tours", headers=H, json={**wgs, "map_id": "map_ffffffffffffffff"}), 422,
                 "unknown_map")
    for start in ({"x": 0.0, "y": 0.0, "lat": 52.0, "lon": 4.3, "heading": 0.0}, {"x": 0.0, "heading": 0.0},
                  {"lat": 52.0, "heading": 0.0}, {"heading": 0.0}):
        err = assert_error(geo.post("/api/tours", headers=H, json={**local, "start": start}), 422, "validation_error")
        assert any(d["field"] == "start" for d in err["details"]), err["details"]
    half = [{**sensors[0], "lat": 52.0}]
    assert_error(geo.post("/api/tours", headers=H, json={**local, "map_id": map_id, "sensors": half}), 422,
                 "validation_error")


@pytest.mark.parametrize("crs,origin,unit_scale", [
    ("EPSG:28992", ORIGIN, 1.0),  # RD New, metres: pyproj's own inverse is off by up to 0.4 mm here
    ("EPSG:2229", (6_500_000 * 1200 / 3937, 1_900_000 * 1200 / 3937, 0.0), 1200 / 3937),  # California 5, US ft
])
def test_the_conversions_round_trip_to_micrometres_and_agree_with_pyproj(crs, origin, unit_scale):
    g = georef_for(crs, origin, unit_scale)
    rng = np.random.default_rng(23)
    local = rng.uniform([-300, -300, -10], [300, 300, 200], (500, 3))
    answered = to_wgs84(g, local)
    direct = pyproj.Transformer.from_crs(crs, "EPSG:4979", always_xy=True)
    crs_xyz = (local + np.asarray(origin)) / unit_scale  # x, y, z in the CRS's unit
    want = np.stack(direct.transform(crs_xyz[:, 0], crs_xyz[:, 1], crs_xyz[:, 2]), axis=1)
    # a 2D projected CRS has no vertical datum: map heights (metres) pass through as ellipsoidal heights
    assert np.allclose(np.asarray(answered)[:, 2], local[:, 2], atol=1e-6)
    assert metres(np.asarray(answered) * [1, 1, 0], want * [1, 1, 0]) < 1e-4
    assert np.max(np.abs(to_local(g, answered) - local)) < 2e-5
    assert np.max(np.abs(g.wgs84_to_local(answered) - local)) < 1e-3  # pyproj's inverse alone: within 1 mm
