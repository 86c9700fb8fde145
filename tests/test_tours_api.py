"""POST/GET /api/tours: planning, storage, roles, validation, registered sensors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import make_key
from workers.ferry.tours import Sensor, Vehicle, lower_bound_s

VEHICLE = {"kind": "fixed_wing", "speed_mps": 15.0, "turn_radius_m": 30.0}


def field_sensors(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{"id": f"s{i}", "x": float(x), "y": float(y), "data_bytes": float(d), "rate_bps": float(r),
             "comm_radius_m": float(c)}
            for i, (x, y, d, r, c) in enumerate(zip(rng.uniform(0, 600, n), rng.uniform(0, 600, n),
                                                    rng.uniform(20e3, 80e3, n), rng.uniform(5e3, 20e3, n),
                                                    rng.uniform(50, 100, n), strict=True))]


def body(**over) -> dict:
    b = {"start": {"x": 0.0, "y": 0.0, "heading": 0.0}, "sensors": field_sensors(6, 3), "vehicle": VEHICLE,
         "planner": "optimized"}
    b.update(over)
    return b


def assert_error(r, status: int, code: str) -> dict:
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert err["code"] == code and err["message"], err
    return err


def test_plan_store_and_read_back(client, admin, settings):
    operator = make_key(settings, "operator")
    r = client.post("/api/tours", json=body(), headers=operator)
    assert r.status_code == 200, r.text
    tour = r.json()
    sensors = {s["id"]: s for s in body()["sensors"]}
    assert sorted(tour["order"]) == sorted(sensors)
    assert [v["sensor"] for v in tour["visits"]] == tour["order"]
    for v in tour["visits"]:
        s = sensors[v["sensor"]]
        assert v["bytes"] == pytest.approx(s["data_bytes"])
        assert v["depart_s"] - v["arrive_s"] >= s["data_bytes"] * 8 / s["rate_bps"] - 1e-6
    receive = sum(s["data_bytes"] * 8 / s["rate_bps"] for s in sensors.values())
    assert tour["receive_s"] == pytest.approx(receive)
    assert tour["overhead_s"] == pytest.approx(tour["duration_s"] - receive)
    bound = lower_bound_s((0.0, 0.0), [Sensor(**s) for s in sensors.values()], Vehicle("fixed_wing", 15.0, 30.0))
    assert tour["lower_bound_s"] == pytest.approx(bound)
    assert receive <= tour["lower_bound_s"] <= tour["duration_s"]
    # the path: starts at the start, steps of at most 2 m, turns no tighter than the turn radius
    path = np.array(tour["path"])
    assert path[0] == pytest.approx([0.0, 0.0])
    v = np.diff(path, axis=0)
    step = np.hypot(v[:, 0], v[:, 1])
    assert step.max() <= 2.0 + 1e-2
    assert np.sum(step) == pytest.approx(tour["length_m"], rel=1e-3)
    turn = np.abs(np.arctan2(v[:-1, 0] * v[1:, 1] - v[:-1, 1] * v[1:, 0], (v[:-1] * v[1:]).sum(axis=1)))
    assert np.all(turn <= 2 * np.arcsin(np.minimum(1, (step[:-1] + step[1:]) / (4 * 30.0))) + 1e-3)
    assert all(c["radius_m"] >= 30.0 for c in tour["loiters"])
    # the answer's sensors are the request's; every path point has its mission time (a fixed wing never stops)
    assert tour["sensors"] == body()["sensors"]
    times = np.array(tour["path_t_s"])
    assert len(times) == len(path) and times[0] == 0.0
    assert times[-1] == pytest.approx(tour["duration_s"], abs=1e-3)
    assert np.allclose(np.diff(times), step / 15.0, atol=2e-3)
    # stored: read back identically, listed
    again = client.get(f"/api/tours/{tour['id']}", headers=admin)
    assert again.status_code == 200 and again.json() == tour
    r2 = client.post("/api/tours", json=body(planner="greedy", vehicle={**VEHICLE, "kind": "quadrotor"}),
                     headers=admin)
    assert r2.status_code == 200, r2.text
    quad = r2.json()
    qt, qp = np.array(quad["path_t_s"]), np.array(quad["path"])
    assert len(qt) == len(qp) and np.all(np.diff(qt) >= 0) and qt[-1] == pytest.approx(quad["duration_s"], abs=1e-3)
    # a quadrotor hovers: its point repeats with the time jumping by the hover
    still = np.flatnonzero((np.diff(qt) > 1.0) & (np.hypot(*np.diff(qp, axis=0).T) < 1e-6))
    assert len(still) >= 1
    flying = np.hypot(*np.diff(qp, axis=0).T) > 1e-6
    assert np.allclose(np.hypot(*np.diff(qp, axis=0).T)[flying] / np.diff(qt)[flying], 15.0, rtol=0.02)
    listing = client.get("/api/tours", headers=operator).json()["tours"]
    assert {t["id"] for t in listing} == {tour["id"], r2.json()["id"]}
    by_id = {t["id"]: t for t in listing}
    assert by_id[tour["id"]]["sensors"] == 6 and by_id[tour["id"]]["planner"] == "optimized"
    assert by_id[r2.json()["id"]]["vehicle_kind"] == "quadrotor"
    assert_error(client.get("/api/tours/tour_nope", headers=admin), 404, "tour_not_found")


def test_roles(client, settings):
    ingest = make_key(settings, "ingest", ["s1"])
    assert_error(client.post("/api/tours", json=body()), 401, "missing_key")
    assert_error(client.post("/api/tours", json=body(), headers=ingest), 403, "forbidden")
    assert_error(client.get("/api/tours", headers=ingest), 403, "forbidden")


@pytest.mark.parametrize("change,field", [
    ({"planner": "fastest"}, "planner"),
    ({"sensors": []}, ""),
    ({"sensors": field_sensors(201, 1)}, "sensors"),
    ({"vehicle": {**VEHICLE, "turn_radius_m": 0.0}}, "vehicle"),
    ({"vehicle": {**VEHICLE, "speed_mps": -1.0}}, "vehicle.speed_mps"),
    ({"start": {"x": 0.0, "y": 2e6, "heading": 0.0}}, "start.y"),
    ({"sensors": [{**field_sensors(1, 0)[0], "rate_bps": 0.0}]}, "sensors.0.rate_bps"),
    ({"sensors": [{**field_sensors(1, 0)[0], "colour": "red"}]}, "sensors.0.colour"),
    ({"sensor_values": {"x1": {"data_bytes": 5.0}}}, ""),
])
def test_bad_bodies_are_422_and_store_nothing(client, admin, change, field):
    err = assert_error(client.post("/api/tours", json=body(**change), headers=admin), 422, "validation_error")
    assert any(d["field"].startswith(field) for d in err["details"]), err["details"]
    assert client.get("/api/tours", headers=admin).json()["tours"] == []


def test_non_finite_numbers_are_422(client, admin):
    raw = json.dumps(body()).replace('"heading": 0.0', '"heading": 1e999')
    r = client.post("/api/tours", content=raw, headers={**admin, "Content-Type": "application/json"})
    err = assert_error(r, 422, "validation_error")
    assert [d["field"] for d in err["details"]] == ["start.heading"]


def test_unplannable_sensors_are_422(client, admin):
    small = [{**field_sensors(1, 0)[0], "comm_radius_m": 20.0}]
    assert_error(client.post("/api/tours", json=body(sensors=small), headers=admin), 422, "range_below_turn_radius")
    # a quadrotor can collect from it
    r = client.post("/api/tours", json=body(sensors=small, vehicle={**VEHICLE, "kind": "quadrotor"}), headers=admin)
    assert r.status_code == 200, r.text
    slow = [{**field_sensors(1, 0)[0], "data_bytes": 1e9, "rate_bps": 1.0}]
    assert_error(client.post("/api/tours", json=body(sensors=slow), headers=admin), 422, "receive_time_too_long")
    twice = field_sensors(2, 0)
    twice[1]["id"] = twice[0]["id"]
    assert_error(client.post("/api/tours", json=body(sensors=twice), headers=admin), 422, "duplicate_sensor")


def test_registered_sensors_by_id(client, admin):
    for sid, x, y, radius in [("aaus-01", 100.0, 100.0, 80.0), ("aaus-02", 400.0, 200.0, None),
                              ("aaus-03", 300.0, 500.0, 60.0), ("aaus-04", 550.0, 550.0, 70.0)]:
        reg = {"id": sid, "kind": "acoustic", "position": {"x": x, "y": y, "z": 2.0}}
        if radius is not None:
            reg["comm_radius_m"] = radius
        if sid in ("aaus-03", "aaus-04"):  # data waiting and the link's rate, registered with the sensor
            reg |= {"data_bytes": 33_000.0, "rate_bps": 11_000.0}
        r = client.post("/api/sensors", json=reg, headers=admin)
        assert r.status_code == 201, r.text
        assert (r.json()["data_bytes"], r.json()["rate_bps"]) == ((33_000.0, 11_000.0) if "data_bytes" in reg
                                                                  else (None, None))
    # registering again identically is a no-op; with other data it conflicts
    again = {"id": "aaus-04", "kind": "acoustic", "position": {"x": 550.0, "y": 550.0, "z": 2.0},
             "comm_radius_m": 70.0, "data_bytes": 33_000.0, "rate_bps": 11_000.0}
    assert client.post("/api/sensors", json=again, headers=admin).status_code == 200
    assert_error(client.post("/api/sensors", json={**again, "data_bytes": 1.0}, headers=admin), 409, "sensor_exists")
    assert client.post("/api/sensors", json={"id": "geo-1", "kind": "radiation",
                                             "position": {"lat": 52.0, "lon": 4.3, "alt": 10.0}},
                       headers=admin).status_code == 201
    req = body(sensors=[{"id": "extra", "x": 50.0, "y": 500.0, "data_bytes": 1000.0, "rate_bps": 8000.0,
                         "comm_radius_m": 70.0}],
               sensor_ids=["aaus-01", "aaus-02", "aaus-03", "aaus-04"],
               sensor_defaults={"data_bytes": 40_000.0, "rate_bps": 10_000.0, "comm_radius_m": 90.0},
               sensor_values={"aaus-03": {"data_bytes": 80_000.0, "rate_bps": 5_000.0}})
    r = client.post("/api/tours", json=req, headers=admin)
    assert r.status_code == 200, r.text
    tour = r.json()
    visits = {v["sensor"]: v for v in tour["visits"]}
    assert set(visits) == {"extra", "aaus-01", "aaus-02", "aaus-03", "aaus-04"}
    assert visits["aaus-01"]["bytes"] == pytest.approx(40_000.0)
    # sensor_values beat the registration, which beats sensor_defaults
    assert visits["aaus-03"]["bytes"] == pytest.approx(80_000.0)
    assert visits["aaus-04"]["bytes"] == pytest.approx(33_000.0)
    planned = {s["id"]: s for s in tour["sensors"]}
    assert (planned["aaus-04"]["data_bytes"], planned["aaus-04"]["rate_bps"]) == (33_000.0, 11_000.0)
    assert (planned["aaus-03"]["rate_bps"], planned["aaus-02"]["comm_radius_m"]) == (5_000.0, 90.0)
    assert (planned["aaus-01"]["x"], planned["aaus-01"]["y"], planned["aaus-01"]["comm_radius_m"]) == (100.0, 100.0, 80.0)
    assert visits["aaus-03"]["depart_s"] - visits["aaus-03"]["arrive_s"] >= 80_000 * 8 / 5_000 - 1e-6
    # aaus-02 has no registered range: the default's 90 m; aaus-01 keeps its own 80 m
    loiters = {c["sensor"]: c for c in tour["loiters"]}
    if "aaus-02" in loiters:
        assert loiters["aaus-02"]["radius_m"] == pytest.approx(90.0 - 0.25)
    if "aaus-01" in loiters:
        assert loiters["aaus-01"]["radius_m"] == pytest.approx(80.0 - 0.25)
    receive = 40_000 * 8 / 10_000 * 2 + 80_000 * 8 / 5_000 + 1000 * 8 / 8000 + 33_000 * 8 / 11_000
    assert tour["receive_s"] == pytest.approx(receive)
    err = assert_error(client.post("/api/tours", json=body(sensors=[], sensor_ids=["aaus-01", "nope", "geo-1"]),
                                   headers=admin), 422, "validation_error")
    assert [d["type"] for d in err["details"]] == ["unknown_sensor", "sensor_not_local"]
    assert [d["field"] for d in err["details"]] == ["sensor_ids.1", "sensor_ids.2"]


def test_demo_sensors_on_the_demo_map(client, admin, settings, tmp_path):
    """`serve --demo` registers its sensors on the demo map once: positions inside the map, data waiting,
    ranges a fixed wing can loiter in; a tour of all of them collects every byte."""
    from server.db import Database
    from server.demo import DEMO_SENSORS, ensure_demo_sensors

    xyz = np.random.default_rng(2).uniform([0, 0, 0], [170, 120, 12], (2000, 3))
    src = tmp_path / "site.xyz"
    np.savetxt(src, xyz)
    with src.open("rb") as f:
        r = client.post("/api/maps", files={"file": ("site.xyz", f)}, data={"name": "site"}, headers=admin)
    assert r.status_code == 202, r.text
    map_id = r.json()["map_id"]
    bounds = client.get(f"/api/maps/{map_id}", headers=admin).json()["bounds"]
    db = Database(settings.db_path)
    assert ensure_demo_sensors(db, map_id) == [s[0] for s in DEMO_SENSORS]
    assert ensure_demo_sensors(db, map_id) == []
    sensors = {s["id"]: s for s in client.get("/api/sensors", headers=admin).json()["sensors"]}
    lo, hi = bounds["min"], bounds["max"]
    for sid, _fx, _fy, radius, data, rate in DEMO_SENSORS:
        s = sensors[sid]
        assert s["map_id"] == map_id and s["frame"] == "map_local"
        assert lo[0] <= s["position"]["x"] <= hi[0] and lo[1] <= s["position"]["y"] <= hi[1]
        assert (s["comm_radius_m"], s["data_bytes"], s["rate_bps"]) == (radius, data, rate)
        assert radius - 0.25 >= 30.0
    r = client.post("/api/tours", json=body(sensors=[], sensor_ids=[s[0] for s in DEMO_SENSORS]), headers=admin)
    assert r.status_code == 200, r.text
    assert {v["sensor"]: v["bytes"] for v in r.json()["visits"]} == pytest.approx({s[0]: s[4] for s in DEMO_SENSORS})
