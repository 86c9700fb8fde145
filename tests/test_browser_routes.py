"""The viewer's routes end to end: a start and a goal clicked on the map, one route, the four objectives
compared, the visibility query painted, and a route planned to see an event of the Ops tab.

A real server (`navtiles serve` over a copy of conftest's ``nav_city_data``: the seeded 100 m x 80 m demo
city built with the fast navigation parameters of the tests) gets an acoustic sensor registered and one report posted at the centre of one of its cells
(a point in free space, so that cell sees it). `web/tests/e2e.mjs --scenario routes` (steps in
`web/tests/routes.mjs`) drives headless Chromium: it clicks the start and the goal on the map canvas
(aerial vehicle, 8 m above the clicked surfaces), plans the shortest route, compares the four objectives,
asks for a clearance the cells cannot give, paints the cells that see a clicked point, and plans from the
start to see the event from its row in the Ops tab. This module checks what the viewer holds, draws and
shows against its own calls of the same routes. Screenshots land in artifacts/browser/ (routes*.png).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest

from tests.conftest import (
    BOOTSTRAP,
    FAST_NAV_PARAMS,
    Server,
    assert_page_clean,
    assert_screenshots,
    run_core_tests,
    run_e2e,
)

NAV_TIMEOUT_S = 600
E2E_TIMEOUT_S = 360
VIEW = ("--width", "1100", "--height", "720")
OBJECTIVES = ["shortest", "least_data", "localizable", "safest"]
FIGURES = ["length_m", "duration_s", "bytes", "worst_lambda_min", "least_clearance_m"]
SENSOR = "routes-mic-1"
REPORT = "routes-gunshot-1"


def _wait_for_cells(server: Server, map_id: str) -> dict:
    deadline = time.monotonic() + NAV_TIMEOUT_S
    while True:
        m = server.get(f"/api/maps/{map_id}")
        job = m.get("job") or {}
        nav_done = job.get("kind") == "build_nav" or job.get("nav_job_id") is not None
        if m.get("cells") and nav_done and job.get("state") == "succeeded":
            return m
        if job.get("state") == "failed" or time.monotonic() > deadline:
            pytest.fail(f"the build_nav job did not succeed: {job}\n{server.log_tail()}")
        time.sleep(1.0)


def _post_route(server: Server, map_id: str, body: dict) -> httpx.Response:
    return httpx.post(f"{server.base}/api/maps/{map_id}/routes", headers=server.auth, json=body, timeout=120)


def test_routes_core_units() -> None:
    """Endpoints, the request body, the comparison (best per column), the visibility colours."""
    run_core_tests("routes.test.mjs", 11)


@pytest.mark.browser
@pytest.mark.slow
def test_routes_plan_compare_visibility_and_see_event(navtiles_server: Callable[..., Server],
                                                     nav_city_data: tuple[Path, str]) -> None:
    data, map_id = nav_city_data
    server = navtiles_server("routes", key=BOOTSTRAP, data_from=data, env={
        "NAVTILES_NAV": "true", "NAVTILES_NAV_PARAMS": json.dumps(FAST_NAV_PARAMS), "NAVTILES_WORKERS": "1"})
    _wait_for_cells(server, map_id)
    cells = server.get(f"/api/maps/{map_id}/cells")["cells"]
    # the event: at the centre of the largest aerial cell (free space: that cell sees it)
    big = max((c for c in cells if c["kind"] == "aerial"),
              key=lambda c: (c["max"][0] - c["min"][0]) * (c["max"][1] - c["min"][1]) * (c["max"][2] - c["min"][2]))
    at = {k: (big["min"][i] + big["max"][i]) / 2 for i, k in enumerate("xyz")}
    r = httpx.post(f"{server.base}/api/sensors", headers=server.auth, timeout=10,
                   json={"id": SENSOR, "kind": "acoustic", "position": at, "map_id": map_id})
    assert r.status_code == 201, r.text
    now = datetime.now(UTC).isoformat().replace("+00:00", "Z")
    r = httpx.post(f"{server.base}/api/reports", headers=server.auth, timeout=10, json={"reports": [
        {"id": REPORT, "sensor_id": SENSOR, "time": now, "type": "acoustic_event", "label": "gun_shot",
         "confidence": 0.9, "position": at}]})
    assert r.status_code in (200, 201, 202) and r.json()["accepted"] == 1, r.text
    events = server.get("/api/events?limit=10")["events"]
    event = next(e for e in events if e.get("report_id") == REPORT)

    summary, steps, context = run_e2e(server, f"{server.base}/?token={server.key}",
                                      ["--scenario", "routes", "--map-id", map_id, "--event-id", event["id"],
                                       "--map-timeout-s", str(NAV_TIMEOUT_S), *VIEW], "routes", E2E_TIMEOUT_S)
    assert_page_clean(summary, context)
    expected = ["routes panel", "routes picked", "routes plan", "routes compare", "routes shown", "routes refused",
                "routes visibility", "routes see event"]
    missing = [s for s in expected if s not in steps]
    assert not missing, f"e2e steps missing: {missing}{context}"
    # the only failed request is the refused clearance
    assert len(summary["httpErrors"]) == 1 and " 422 POST " in summary["httpErrors"][0], summary["httpErrors"]

    # 1. Start and goal: clicked surface points lifted 8 m, inside the map's bounds.
    picked = steps["routes picked"]
    start, goal = picked["start"], picked["goal"]
    for p in (start, goal):
        assert p["kind"] == "point" and p["point"][2] == pytest.approx(p["surface"][2] + 8.0, abs=1e-9)
    vehicle = {"band": "aerial", "speed_mps": 5.0, "clearance_m": 0.0}
    xyz = lambda p: dict(zip("xyz", p["point"], strict=True))  # noqa: E731
    base = {"start": xyz(start), "goal": xyz(goal), "vehicle": vehicle}

    # 2. The one route: the viewer holds the API's answer and draws its polyline vertex by vertex.
    api = {}
    for objective in OBJECTIVES:
        r = _post_route(server, map_id, {**base, "objective": objective})
        assert r.status_code == 200, r.text
        api[objective] = r.json()
    plan = steps["routes plan"]
    assert plan["route"] == api["shortest"], "the viewer's shortest route differs from the API's"
    drawn = plan["drawn"]["shortest"]
    assert drawn["vertices"] == len(api["shortest"]["polyline"]) >= 2
    assert all(abs(a - b) < 1e-3 for v, w in zip(drawn["polyline"], api["shortest"]["polyline"], strict=True)
               for a, b in zip(v, w, strict=True)), "the drawn polyline is not the route's"
    assert drawn["cells"] == len(api["shortest"]["cells"]) and len(api["shortest"]["cells"]) >= 2
    fig = {k: v["value"] for k, v in plan["figures"].items()}
    stream = api["shortest"]["stream"]
    assert int(fig["total_bytes"]) == stream["total_bytes"] == api["shortest"]["figures"]["bytes"]
    assert int(fig["initial_bytes"]) == stream["initial_bytes"]
    assert int(fig["transitions"]) == len(stream["transitions"])
    assert float(fig["length_m"]) == api["shortest"]["length_m"] and int(fig["cells"]) == len(api["shortest"]["cells"])

    # 3. The comparison: four rows, in objective order, each figure the API's; a polyline per objective.
    comp = steps["routes compare"]
    assert [r["objective"] for r in comp["routes"]] == OBJECTIVES
    for r in comp["routes"]:
        assert r == api[r["objective"]], f"the viewer's {r['objective']} route differs from the API's"
    table = comp["table"]
    assert [row["objective"] for row in table] == OBJECTIVES
    for row in table:
        want = api[row["objective"]]["figures"]
        for k in FIGURES:
            shown = row["cells"][k]["value"]
            assert (shown == "" and want[k] is None) or float(shown) == want[k], (row["objective"], k, shown, want[k])
    # the best of each column is marked, and only it
    for k, better in zip(FIGURES, [min, min, min, max, max], strict=True):
        vals = [api[o]["figures"][k] for o in OBJECTIVES if api[o]["figures"][k] is not None]
        best = better(vals)
        assert [row["cells"][k]["best"] for row in table] == [api[o]["figures"][k] == best for o in OBJECTIVES], k
    # least_data never streams more than shortest
    assert api["least_data"]["figures"]["bytes"] <= api["shortest"]["figures"]["bytes"]
    assert set(comp["drawn"]) == set(OBJECTIVES)
    assert len({d["color"] for d in comp["drawn"].values()}) == 4, "the objectives' routes share a colour"
    for o in OBJECTIVES:
        assert comp["drawn"][o]["vertices"] == len(api[o]["polyline"]), o

    # 4. A row click shows that route's cells.
    shown = steps["routes shown"]
    assert shown["shown"] == "safest" and shown["selectedRow"] == "safest"
    assert shown["drawn"]["safest"]["cells"] == len(api["safest"]["cells"])
    assert all(shown["drawn"][o]["cells"] == 0 for o in OBJECTIVES if o != "safest")
    assert float(shown["figures"]["length_m"]["value"]) == api["safest"]["length_m"]

    # 5. The refused clearance: the server's code and message are what the panel shows.
    r = _post_route(server, map_id, {**base, "vehicle": {**vehicle, "clearance_m": 1000.0}, "objective": "shortest"})
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert err["code"] == "clearance_unavailable", err
    refused = steps["routes refused"]
    assert err["message"] in refused["text"] and err["message"] in refused["error"], (err, refused)

    # 6. Visibility: exactly the cells the API answers for the same point are painted, by L.
    vis = steps["routes visibility"]
    point = vis["visibility"]["point"]
    q = "&".join(f"{k}={v!r}" for k, v in zip("xyz", point, strict=True))
    want = server.get(f"/api/maps/{map_id}/visibility?{q}")
    assert vis["visibility"] == want
    painted = {p["cell"] for p in vis["painted"]}
    assert painted == {c["cell"] for c in want["cells"]} and len(painted) == len(vis["painted"]) > 0
    ls = {c["cell"]: c["l_value"] for c in want["cells"]}
    if len(set(ls.values())) > 1:
        lo, hi = min(ls, key=ls.get), max(ls, key=ls.get)
        colors = {p["cell"]: p["color"] for p in vis["painted"]}
        assert colors[lo] != colors[hi], "the cells seeing the point at the least and the most L share a colour"
    assert vis["text"].startswith(f"{len(painted):,} cells see the point")

    # 7. "Plan a route to see it": the goal is the event; the route is the API's for the same body.
    see = steps["routes see event"]
    assert see["goal"] == {"kind": "see_event", "eventId": event["id"], "label": "gun_shot"}
    assert event["id"] in see["goalText"]
    r = _post_route(server, map_id, {"start": xyz(see["start"]), "goal": {"see_event": event["id"]},
                                     "vehicle": vehicle, "objective": "shortest"})
    assert r.status_code == 200, r.text
    route = r.json()
    assert see["route"] == route
    assert route["vantage"]["event_id"] == event["id"] and route["cells"][-1] == route["vantage"]["cell"]
    assert see["drawn"]["shortest"]["vertices"] == len(route["polyline"])
    assert int(see["figures"]["vantage"]["value"]) == route["vantage"]["cell"]

    assert_screenshots("routes-plan.png", "routes-compare.png", "routes-compare-table.png", "routes-visibility.png",
                       "routes-see-event.png")
