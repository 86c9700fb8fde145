"""The viewer's Tours panel end to end: `navtiles serve --demo` (the demo city and its five ferrying sensors),
`web/tests/e2e.mjs --scenario tours` (steps in `web/tests/tours.mjs`) in headless Chromium.

The panel draws the sensors registered on the demo map with their communication circles, plans a tour
of them through `POST /api/tours`, draws its path and loiter circles, moves the aircraft and the bytes
per sensor with the time slider and Play, flies it through the radio link model and the ARQ protocol
(`POST /api/tours/{id}/simulate`), and compares the planners. This module checks what the
viewer showed against the API: the sites are the registered sensors, the tour is the stored one, the
aircraft sits on the path at the slider's time, the bytes per sensor are those of an independent
replay of the path (one link at a time, the same in-range rule as the server's simulation) and end
with every sensor's data, the radio table is the API's seeded simulation of that tour, and the
comparison lists each planner's stored tour. Screenshots land in
artifacts/browser/ (tours-*.png).
"""

from __future__ import annotations

import time
from urllib.parse import parse_qs, urlparse

import httpx
import numpy as np
import pytest

from server.demo import DEMO_SENSORS
from tests.conftest import Server, assert_page_clean, assert_screenshots, run_core_tests, run_e2e
from tests.test_browser import demo_server  # noqa: F401

MAP_TIMEOUT_S = 300
DRAW_ABOVE_M = 4.0


def _in_range_s(path: np.ndarray, t: np.ndarray, c: tuple[float, float], r: float, a: float, b: float) -> float:
    """Seconds within ``r`` of ``c`` between times a and b, the distance linear within each step."""
    d = np.hypot(path[:, 0] - c[0], path[:, 1] - c[1]) - r
    total = 0.0
    for i in range(len(t) - 1):
        t0, t1, d0, d1 = t[i], t[i + 1], d[i], d[i + 1]
        if t1 <= a or t0 >= b:
            continue
        if d0 <= 0 and d1 <= 0:
            lo, hi = t0, t1
        elif d0 <= 0 or d1 <= 0:
            tc = t0 + (t1 - t0) * (0.0 if d0 == d1 else min(1.0, max(0.0, -d0 / (d1 - d0))))
            lo, hi = (t0, tc) if d0 <= 0 else (tc, t1)
        else:
            continue
        total += max(0.0, min(hi, b) - max(lo, a))
    return total


def _expected_bytes(tour: dict, at: float) -> dict[str, float]:
    path, times = np.array(tour["path"]), np.array(tour["path_t_s"])
    sensors = {s["id"]: s for s in tour["sensors"]}
    out, start = {}, times[0]
    for v in tour["visits"]:
        s = sensors[v["sensor"]]
        if at >= v["depart_s"]:
            out[v["sensor"]] = v["bytes"]
        elif at < start:
            out[v["sensor"]] = 0.0
        else:
            out[v["sensor"]] = min(v["bytes"], _in_range_s(path, times, (s["x"], s["y"]), s["comm_radius_m"], start, at)
                                   * s["rate_bps"] / 8)
        start = v["depart_s"]
    return out


def test_tours_core_units() -> None:
    """Sites, circles, position along a timed path, time in range, bytes per sensor, the comparison."""
    run_core_tests("tours.test.mjs", 6)


@pytest.mark.browser
@pytest.mark.slow
def test_tours_panel_plan_slider_and_comparison(demo_server: Server) -> None:  # noqa: F811
    assert demo_server.login_url is not None
    base = demo_server.base
    key = parse_qs(urlparse(demo_server.login_url).query)["token"][0]
    auth = {"Authorization": f"Bearer {key}"}
    deadline = time.monotonic() + MAP_TIMEOUT_S
    while True:
        maps = httpx.get(f"{base}/api/maps", headers=auth, timeout=10).json()["maps"]
        if maps and maps[0]["state"] == "ready":
            break
        if time.monotonic() > deadline or (maps and maps[0]["state"] == "failed"):
            pytest.fail(f"the demo map did not build: {maps}\n{demo_server.log_tail()}")
        time.sleep(1.0)
    m = maps[0]
    summary, steps, context = run_e2e(demo_server, demo_server.login_url, ["--scenario", "tours", "--map-id", m["id"]],
                                      "tours")
    expected = ["tours sensors", "tours plan", "tours slider", "tours play", "tours radio", "tours compare"]
    assert not [s for s in expected if s not in steps], f"steps missing: {list(steps)}{context}"
    assert_page_clean(summary, summary, http=True)

    # 1. The sites are the demo's sensors as registered; each drawn with its circle.
    registered = {s["id"]: s for s in httpx.get(f"{base}/api/sensors", headers=auth, timeout=10).json()["sensors"]}
    sites = steps["tours sensors"]["sites"]
    assert [s["id"] for s in sites] == sorted(s[0] for s in DEMO_SENSORS)
    for s in sites:
        reg = registered[s["id"]]
        assert reg["map_id"] == m["id"]
        assert (s["x"], s["y"], s["commRadiusM"], s["dataBytes"], s["rateBps"]) == (
            reg["position"]["x"], reg["position"]["y"], reg["comm_radius_m"], reg["data_bytes"], reg["rate_bps"])
    assert steps["tours sensors"]["hiddenBefore"], "the layer is drawn before 'show on the map' is ticked"
    assert steps["tours sensors"]["rangesDrawn"] == len(DEMO_SENSORS)
    assert steps["tours sensors"]["rangePixels"] > 300, "the communication circles are not on the canvas"

    # 2. The planned tour is the stored one, of every site, drawn with its loiter circles.
    plan = steps["tours plan"]
    tour = plan["tour"]
    assert httpx.get(f"{base}/api/tours/{tour['id']}", headers=auth, timeout=10).json() == tour
    assert plan["request"]["sensor_ids"] == [s["id"] for s in sites] and plan["request"]["planner"] == "optimized"
    assert plan["request"]["vehicle"] == {"kind": "fixed_wing", "speed_mps": 15, "turn_radius_m": 30}
    assert sorted(tour["order"]) == sorted(s["id"] for s in sites)
    assert {v["sensor"]: v["bytes"] for v in tour["visits"]} == {s["id"]: s["dataBytes"] for s in sites}
    assert plan["pathVertices"] == len(tour["path"]) and plan["loitersDrawn"] == len(tour["loiters"])
    # the path's colour appears (the ground has some pixels of a similar colour before)
    assert plan["pathPixels"] > steps["tours sensors"]["pathPixelsBefore"] + 300, "the tour's path is not on the canvas"
    assert float(plan["totals"]["duration_s"]) == tour["duration_s"]
    assert float(plan["totals"]["lower_bound_s"]) == tour["lower_bound_s"] <= tour["duration_s"]

    # 3. The slider: the aircraft on the path at its time, the bytes of an independent replay.
    path, times = np.array(tour["path"]), np.array(tour["path_t_s"])
    top = m["bounds"]["max"][2]
    samples = steps["tours slider"]["samples"]
    assert [round(s["t"], 1) for s in samples] == [round(s["slider"], 1) for s in samples]
    assert samples[0]["t"] == 0 and samples[-1]["t"] == pytest.approx(tour["duration_s"], abs=0.05)
    seen_states = set()
    for s in samples:
        t = s["t"]
        x, y, z = s["aircraft"]
        assert (x, y) == pytest.approx((np.interp(t, times, path[:, 0]), np.interp(t, times, path[:, 1])), abs=1e-3)
        assert z == pytest.approx(top + DRAW_ABOVE_M, abs=1e-3)
        want = _expected_bytes(tour, t)
        got = {p["sensor"]: p["bytes"] for p in s["progress"]}
        assert list(got) == tour["order"]
        for sid, b in want.items():
            assert got[sid] == pytest.approx(b, abs=1e-6), (t, sid)
        assert {r["sensor"]: float(r["bytes"]) for r in s["rows"]} == pytest.approx(got)
        sending = [p["sensor"] for p in s["progress"] if p["state"] == "sending"]
        assert s["sending"] == (sending[0] if sending else None)
        seen_states |= {p["state"] for p in s["progress"]}
    assert seen_states == {"waiting", "sending", "done"}
    assert all(p["state"] == "done" and p["bytes"] == p["dataBytes"] for p in samples[-1]["progress"])
    # bytes never go down as time goes on
    for a, b in zip(samples, samples[1:], strict=False):
        assert all(q["bytes"] >= p["bytes"] - 1e-9 for p, q in zip(a["progress"], b["progress"], strict=True))
    assert all(s["screen"] is not None for s in samples[1:-1]), "the aircraft is off the view"

    # 4. Play at 30x: about 60 simulated seconds in 2 s (fewer when frames are slow); pausing stops it.
    play = steps["tours play"]
    assert tour["duration_s"] > 75, "the demo tour is too short to watch it play"
    assert play["mid"]["playing"] and 15 <= play["mid"]["t"] <= 75, play
    assert not play["paused"]["playing"] and play["still"]["t"] == play["paused"]["t"]

    # 5. The radio: the API's simulation of the same tour (seeded), shown per sensor; the forest delivers less.
    for link in ("open", "forest"):
        shown = steps["tours radio"][link]
        assert shown["tourId"] == tour["id"]
        r = httpx.post(f"{base}/api/tours/{tour['id']}/simulate", headers=auth, json={"link": link, "seed": 0}, timeout=120)
        assert r.status_code == 200, r.text
        api = r.json()
        assert {**shown["radio"], "simulation_s": 0} == {**api, "simulation_s": 0}
        assert [(x["sensor"], int(x["delivered"]), x["complete"] == "true") for x in shown["rows"]] == [
            (d["sensor"], d["bytes_delivered"], d["complete"]) for d in api["sensors"]]
        assert [d["sensor"] for d in api["sensors"]] == tour["order"]
    open_, forest = steps["tours radio"]["open"]["radio"], steps["tours radio"]["forest"]["radio"]
    assert 0 < forest["bytes_delivered"] < open_["bytes_delivered"] <= open_["data_bytes"]

    # 6. The comparison: every planner's stored tour of the same sensors, the shortest marked.
    cmp = steps["tours compare"]
    rows = cmp["comparison"]
    assert [r["planner"] for r in rows] == ["random", "greedy", "data_driven", "optimized"]
    assert cmp["comparedSensors"] == [s["id"] for s in sites]
    for r in rows:
        stored = httpx.get(f"{base}/api/tours/{r['tourId']}", headers=auth, timeout=10).json()
        assert stored["planner"] == r["planner"] and stored["duration_s"] == r["durationS"]
        assert r["gapS"] == pytest.approx(stored["duration_s"] - stored["lower_bound_s"])
        assert sorted(stored["order"]) == sorted(cmp["comparedSensors"])
    best = min(r["durationS"] for r in rows)
    assert [r["best"] for r in rows] == [r["durationS"] == best for r in rows]
    assert [(r["planner"], float(r["duration"])) for r in cmp["rows"]] == [(r["planner"], r["durationS"]) for r in rows]
    by = {r["planner"]: r["durationS"] for r in rows}
    assert by["optimized"] <= min(by["greedy"], by["random"], by["data_driven"]), by
    assert cmp["tour"]["planner"] == "optimized"

    assert_screenshots("tours-sensors.png", "tours-plan.png", "tours-panel.png", "tours-slider.png", "tours-radio.png",
                       "tours-compare.png", "tours-compare-map.png")
