"""A tour flown through the link model and the ARQ protocol (workers/ferry/tour_link.py) and its endpoint,
POST /api/tours/{id}/simulate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.conftest import make_key
from tests.test_tours_api import assert_error, body
from workers.ferry.arq import ArqConfig
from workers.ferry.link import RATE_BPS, expected_contact_range
from workers.ferry.tour_link import ALTITUDE_M, fly_tour, sensor_link
from workers.ferry.tours import Sensor


def circle_track(cx: float, cy: float, r: float, t0: float, t1: float, speed: float = 15.0, dt: float = 0.5):
    """A loiter of radius r around (cx, cy) from t0 to t1: (path (n, 2), times (n,))."""
    t = np.arange(t0, t1 + 1e-9, dt)
    a = speed * (t - t0) / r
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)]), t


def test_sensor_link_takes_the_range_and_the_rate_of_the_sensor():
    for radius, rate in ((50.0, 5_000.0), (100.0, 20_000.0)):
        s = Sensor("a", 0.0, 0.0, 1000.0, rate, radius)
        for terrain in ("open", "forest", "open_shannon"):
            link = sensor_link(s, terrain)
            assert expected_contact_range(link) == pytest.approx(math.hypot(radius, ALTITUDE_M), abs=0.5)
            assert link.rate_bps == pytest.approx(rate * RATE_BPS / 15_000.0)
        # well inside the range frames arrive; at twice the slant range none do
        link = sensor_link(s, "open")
        assert link.packet_success(math.hypot(radius, ALTITUDE_M) * 0.7) > 0.99
        assert link.packet_success(math.hypot(radius, ALTITUDE_M) * 2.0) < 1e-6
    with pytest.raises(ValueError):
        sensor_link(Sensor("a", 0, 0, 1, 1, 50), "moon")


def test_a_long_loiter_collects_every_byte_and_hands_over_at_completion():
    a = Sensor("a", 0.0, 0.0, 20_000.0, 10_000.0, 80.0)  # 16 s of receiving
    b = Sensor("b", 40.0, 0.0, 10_000.0, 10_000.0, 80.0)
    path, t = circle_track(0.0, 0.0, 40.0, 0.0, 200.0)
    got = fly_tour(path, t, [a, b], [20.0, 30.0], chunk_bytes=256, seed=3)
    da, db = got
    assert da.complete and da.bytes_delivered == da.data_bytes == 20_000
    assert db.complete and db.bytes_delivered == 10_000
    # b's session starts when a's file is complete, and each completes after its receiving time at least
    assert da.session_end_s == da.completed_s and db.session_start_s == da.completed_s
    # kept in range the protocol delivers at least the pass rate (no edge losses), within the planned time
    assert da.effective_kbit_s >= 10.0 and db.effective_kbit_s >= 10.0
    assert da.completed_s <= 16.0 and db.completed_s - db.session_start_s <= 8.0
    assert da.data_frames_delivered >= math.ceil(20_000 / 256)
    # the same inputs give the same deliveries
    assert fly_tour(path, t, [a, b], [20.0, 30.0], chunk_bytes=256, seed=3) == got


def test_out_of_range_sensors_deliver_nothing_and_the_cut_off_holds():
    far = Sensor("far", 5_000.0, 0.0, 20_000.0, 10_000.0, 80.0)
    near = Sensor("near", 0.0, 0.0, 5_000.0, 10_000.0, 80.0)
    path, t = circle_track(0.0, 0.0, 40.0, 0.0, 120.0)
    cfg = ArqConfig()
    d_far, d_near = fly_tour(path, t, [far, near], [10.0, 20.0], seed=1)
    assert d_far.bytes_delivered == 0 and not d_far.complete and d_far.frames_delivered == 0
    # the UAV gives up on it at the contact timeout after its planned departure, then collects the next one
    assert d_far.session_end_s == pytest.approx(10.0 + cfg.contact_timeout_s)
    assert d_near.session_start_s == d_far.session_end_s and d_near.complete
    # a session cut short by the end of the path keeps what arrived
    short_path, short_t = circle_track(0.0, 0.0, 40.0, 0.0, 6.0)
    (part,) = fly_tour(short_path, short_t, [Sensor("x", 0.0, 0.0, 50_000.0, 10_000.0, 80.0)], [40.0], seed=2)
    assert not part.complete and 0 < part.bytes_delivered < 50_000 and part.session_end_s == 6.0
    assert part.bytes_delivered % 256 == 0


def test_bad_tracks_are_refused():
    s = [Sensor("a", 0, 0, 10, 10, 50)]
    with pytest.raises(ValueError):
        fly_tour(np.zeros((1, 2)), np.zeros(1), s, [1.0])
    with pytest.raises(ValueError):
        fly_tour(np.zeros((3, 2)), np.array([0.0, 2.0, 1.0]), s, [1.0])
    with pytest.raises(ValueError):
        fly_tour(np.zeros((3, 2)), np.arange(3.0), s, [])


@pytest.mark.slow
def test_simulate_endpoint(client, admin, settings):
    r = client.post("/api/tours", json=body(), headers=admin)
    assert r.status_code == 200, r.text
    tour = r.json()
    url = f"/api/tours/{tour['id']}/simulate"
    sim = client.post(url, json={"link": "open", "seed": 4}, headers=admin)
    assert sim.status_code == 200, sim.text
    out = sim.json()
    assert [d["sensor"] for d in out["sensors"]] == tour["order"]
    planned = {s["id"]: s for s in tour["sensors"]}
    departs = {v["sensor"]: v["depart_s"] for v in tour["visits"]}
    prev_end = 0.0
    for d in out["sensors"]:
        assert d["data_bytes"] == round(planned[d["sensor"]]["data_bytes"])
        assert 0 <= d["bytes_delivered"] <= d["data_bytes"]
        assert d["delivered_ratio"] == pytest.approx(d["bytes_delivered"] / d["data_bytes"])
        assert d["complete"] == (d["bytes_delivered"] == d["data_bytes"])
        assert d["planned_depart_s"] == departs[d["sensor"]]
        assert d["session_start_s"] == pytest.approx(prev_end)
        assert d["session_end_s"] <= max(d["planned_depart_s"], d["session_start_s"]) + 4.0 + 1e-9
        prev_end = d["session_end_s"]
    assert out["bytes_delivered"] == sum(d["bytes_delivered"] for d in out["sensors"])
    assert out["sensors_complete"] == sum(d["complete"] for d in out["sensors"])
    assert out["bytes_delivered"] > 0.5 * out["data_bytes"]
    # seeded: the same answer again (but for the time it took); the forest delivers no more than the open field
    again = client.post(url, json={"link": "open", "seed": 4}, headers=admin).json()
    assert {**again, "simulation_s": 0} == {**out, "simulation_s": 0}
    forest = client.post(url, json={"link": "forest", "seed": 4}, headers=admin).json()
    assert forest["link"] == "forest" and forest["bytes_delivered"] <= out["bytes_delivered"]
    # errors
    assert_error(client.post("/api/tours/tour_nope/simulate", json={}, headers=admin), 404, "tour_not_found")
    assert_error(client.post(url, json={"chunk_bytes": 8}, headers=admin), 422, "validation_error")
    assert_error(client.post(url, json={"link": "moon"}, headers=admin), 422, "validation_error")
    assert_error(client.post(url, json={}, headers=make_key(settings, "ingest", ["s1"])), 403, "forbidden")
    big = client.post("/api/tours", json=body(sensors=[{**body()["sensors"][0], "data_bytes": 4_100_000.0,
                                                        "rate_bps": 1e7}]), headers=admin).json()
    assert_error(client.post(f"/api/tours/{big['id']}/simulate", json={}, headers=admin), 422, "tour_too_large")
