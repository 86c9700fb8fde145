"""The viewer's mission planning end to end: a path clicked on the map, its stream plan, a fly-through.

The e2e runner is that of tests/test_browser_cells.py; the server is `navtiles serve` with the navigation
stages on over a copy of conftest's ``nav_city_data`` (the seeded 100 m x 80 m demo city, built with its
cells); this module waits for the map's build_nav job to have succeeded, then `web/tests/e2e.mjs --scenario
mission` (steps in `web/tests/mission.mjs`) drives headless Chromium: four clicks across the map
canvas make an aerial path, the Mission panel plans it, and the drone flies it twice at 10x real
time, once with the browser's own Accept-Encoding and once asking for gzip (the coding the plan
counts), while playwright records every GLB response. This module checks the panel's totals
against its own POST of the same path, the GLB requests (one per cell entered, on the plan's
routes) and bytes (the counter is what the server sent; with gzip, exactly the plan's figures; the
server sends the same sizes to this test), and that the fly-through ends holding exactly the last
cell's GLB set. Screenshots land in artifacts/browser/ (mission*.png).
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest

from tests.conftest import BOOTSTRAP, FAST_NAV_PARAMS, Server, assert_screenshots, run_core_tests
from tests.test_browser_cells import NAV_TIMEOUT_S, CellsServer, _run_cells_e2e

E2E_TIMEOUT_S = 300
SPEED_MPS = 20.0


@pytest.fixture(scope="module")
def mission_server(navtiles_server: Callable[..., Server], nav_city_data: tuple[Path, str]) -> CellsServer:
    """`navtiles serve` with the nav stages on, over a copy of the built small demo city."""
    data, map_id = nav_city_data
    server = navtiles_server("mission", health_timeout_s=60, key=BOOTSTRAP, data_from=data, env={
        "NAVTILES_NAV": "true", "NAVTILES_NAV_PARAMS": json.dumps(FAST_NAV_PARAMS), "NAVTILES_WORKERS": "1"})
    assert server.key is not None and server.data_dir is not None
    return CellsServer(server=server, key=server.key, map_id=map_id, data_dir=server.data_dir)


def _glb_levels(data: bytes) -> list[tuple[int, str]]:
    """(feature, lod) of every node of a GLB with ``extras.feature``, read from its JSON chunk."""
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and length == len(data), "not a glTF 2.0 binary"
    chunk_len, chunk_type = struct.unpack_from("<II", data, 12)
    assert chunk_type == 0x4E4F534A, "the GLB's first chunk is not JSON"
    doc = json.loads(data[20:20 + chunk_len])
    return sorted((n["extras"]["feature"], n["extras"]["lod"]) for n in doc.get("nodes", [])
                  if isinstance(n.get("extras", {}).get("feature"), int))


def _wait_for_cells(cs: CellsServer) -> dict:
    deadline = time.monotonic() + NAV_TIMEOUT_S
    while True:
        m = cs.get(f"/api/maps/{cs.map_id}")
        job = m.get("job") or {}
        if m.get("cells") and job.get("kind") == "build_nav" and job.get("state") == "succeeded":
            return m
        if job.get("state") == "failed" or time.monotonic() > deadline:
            pytest.fail(f"the build_nav job did not succeed: {job}\n{cs.server.log_tail()}")
        time.sleep(1.0)


def _served(cs: CellsServer, path: str, accept_encoding: str) -> tuple[str, int]:
    """(Content-Encoding, Content-Length) the server sends this test for a tile with that Accept-Encoding."""
    r = httpx.get(f"{cs.base}{path}", headers={"Authorization": f"Bearer {cs.key}", "Accept-Encoding": accept_encoding},
                  timeout=30)
    assert r.status_code == 200, f"GET {path}: {r.status_code}"
    return r.headers.get("content-encoding", "identity"), int(r.headers["content-length"])


def test_mission_core_units() -> None:
    """Path from clicks, positions along it, the download schedule, the held set, GLB extras, the chart."""
    run_core_tests("mission.test.mjs", 20)


@pytest.mark.browser
@pytest.mark.slow
def test_mission_path_plan_and_fly_through(mission_server: CellsServer) -> None:
    cs = mission_server
    m = _wait_for_cells(cs)
    summary, steps, context = _run_cells_e2e(cs, "mission", E2E_TIMEOUT_S)
    assert summary["httpErrors"] == [], f"{summary['httpErrors']}{context}"
    expected = ["mission panel", "mission path", "mission plan", "mission flight browser", "mission flight gzip",
                "mission plan upgrade", "mission flight upgrade", "mission plan cached", "mission flight cached",
                "mission plan lookahead", "mission flight lookahead", "mission plan planned", "mission flight planned",
                "mission plan buffered", "mission flight buffered",
                "mission ended"]
    missing = [s for s in expected if s not in steps]
    assert not missing, f"e2e steps missing: {missing}{context}"

    # 1. The path: four clicked mesh points spread across the map, flown 6 m above the highest.
    path_step = steps["mission path"]
    clicks, path = path_step["clicks"], path_step["path"]
    lo, hi = m["bounds"]["min"], m["bounds"]["max"]
    assert len(clicks) == 4 and len(path) == 4
    xs = [p[0] for p in clicks]
    assert max(xs) - min(xs) >= 0.4 * (hi[0] - lo[0]), f"the clicks do not span the map: {clicks}"
    for p in clicks:
        assert all(lo[i] - 0.5 <= p[i] <= hi[i] + 0.5 for i in range(3)), f"click {p} is off the map {m['bounds']}"
    top = max(p[2] for p in clicks)
    assert all(q[:2] == p[:2] and abs(q[2] - (top + 6.0)) < 1e-9 for p, q in zip(clicks, path, strict=True)), path

    # 2. The panel shows the stream-plan route's answer for that path.
    plan_step = steps["mission plan"]
    assert plan_step["planPath"] == path
    r = httpx.post(f"{cs.base}/api/maps/{cs.map_id}/stream-plan", headers={"Authorization": f"Bearer {cs.key}"},
                   json={"path": path, "speed_mps": SPEED_MPS, "lod": "auto"}, timeout=60)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan_step["plan"] == plan, "the viewer's plan differs from the API's for the same path"
    assert len(plan["transitions"]) >= 5, f"the path crosses too few cells to test streaming: {plan['cells']}"
    assert {t["kind"] for t in plan["transitions"]} <= {"delta", "cell"}
    totals = {k: v["value"] for k, v in plan_step["totals"].items()}
    assert int(totals["initial_bytes"]) == plan["initial_bytes"]
    assert int(totals["total_bytes"]) == plan["total_bytes"] == plan["initial_bytes"] + sum(
        t["bytes"] for t in plan["transitions"])
    assert float(totals["duration_s"]) == plan["duration_s"]
    assert float(totals["mean_kBps"]) == pytest.approx(plan["mean_bandwidth_bps"] / 1000, rel=1e-12)
    assert int(totals["cells"]) == len(plan["cells"]) and int(totals["transitions"]) == len(plan["transitions"])
    assert float(totals["length_m"]) == plan["length_m"] and totals["lod"] == "auto"
    assert plan_step["cellsHighlighted"] == len(set(plan["cells"]))

    base = f"/tiles/{cs.map_id}/cells"
    routes = [f"{base}/{plan['cells'][0]}.glb"] + [
        f"{base}/{t['from']}/to/{t['to']}.glb" if t["kind"] == "delta" else f"{base}/{t['to']}.glb"
        for t in plan["transitions"]]
    planned = [plan["initial_bytes"]] + [t["bytes"] for t in plan["transitions"]]

    last_cell = plan["cells"][-1]
    r = httpx.get(f"{cs.base}{base}/{last_cell}.glb", headers={"Authorization": f"Bearer {cs.key}",
                                                               "Accept-Encoding": "identity"}, timeout=30)
    assert r.status_code == 200
    last_set = _glb_levels(r.content)
    lod = cs.get(f"/api/maps/{cs.map_id}/cells/{last_cell}/lod")
    # the same features as the lod route lists (a level may carry the label of a finer, identical mesh)
    assert sorted(f for f, _ in last_set) == sorted(f["feature"] for f in lod["features"])

    for coding in ("browser", "gzip"):
        st = steps[f"mission flight {coding}"]
        f, live, reqs = st["flight"], st["live"], st["requests"]
        where = f"({coding} coding)"
        # 3. One GLB per cell entered, on the plan's routes, in order: 1 + transitions.
        assert f["state"] == "done" and f["error"] is None, f
        assert f["t"] == plan["duration_s"] and f["cell"] == last_cell, where
        assert len(reqs) == 1 + len(plan["transitions"]) == f["glbRequests"] == int(live["glb_requests"]["value"]), where
        assert [q["url"] for q in reqs] == routes, f"the GLBs fetched are not the plan's routes {where}"
        assert all(q["status"] == 200 for q in reqs), where
        # 4. The counter is the bytes the server sent (the coded bodies), request by request.
        assert all(q["bodyBytes"] == q["contentLength"] for q in reqs), where
        sent = sum(q["bodyBytes"] for q in reqs)
        assert f["bytesReceived"] == int(live["bytes_received"]["value"]) == sent, where
        assert [e["transferBytes"] for e in f["log"]] == [q["bodyBytes"] for q in reqs], where
        assert f["bytesPlanned"] == int(live["bytes_planned"]["value"]) == plan["total_bytes"], where
        assert f["unknownSizes"] == 0 and all(e["missing"] == 0 for e in f["log"]), where
        # 5. It ends holding exactly the last cell's GLB set (features and levels), and draws it.
        held = sorted((h["feature"], h["lod"]) for h in f["held"])
        assert held == last_set, f"held {len(held)} items, the last cell's GLB has {len(last_set)} {where}"
        assert int(live["held_features"]["value"]) == len(last_set) == f["streamedMeshes"], where
        assert not st["tilesetVisible"] and st["render"]["triangles"] > 0, where

    # With gzip, the coding the plan counts, every download is exactly the plan's figure.
    gz = steps["mission flight gzip"]
    assert all(q["encoding"] == "gzip" for q in gz["requests"]), {q["encoding"] for q in gz["requests"]}
    assert [q["bodyBytes"] for q in gz["requests"]] == planned
    assert gz["flight"]["bytesReceived"] == plan["total_bytes"]
    # The browser's own coding: the server sends this test the same sizes for the same Accept-Encoding,
    # and with gzip the plan's sizes (it counts the bytes it serves).
    br = steps["mission flight browser"]
    for q, want in zip(br["requests"], planned, strict=True):
        assert _served(cs, q["url"], q["requestAcceptEncoding"] or "identity") == (q["encoding"], q["bodyBytes"]), q
        assert _served(cs, q["url"], "gzip") == ("gzip", want), q

    # 6. Upgrade and cached deltas on the same path (gzip): the plan's routes and bytes, download by download,
    # and at the end the last cell's features, none coarser than the cell wants.
    fineness = {"coarse": 0, "medium": 1, "fine": 2}
    want_level = dict(last_set)
    # With a 1 s lookahead (cached): the first download is the missing route too, each POST names the cells
    # ahead that it covers, and the bytes are still the plan's, download by download.
    # Planned: every download is the missing route, each naming the cells the path passes after it.
    # Buffered (planned, a 2 s lookahead refilled below 0.5 s): no request on the held transitions.
    for name, deltas, lookahead, refill in (("upgrade", "upgrade", 0, None), ("cached", "cached", 0, None),
                                            ("lookahead", "cached", 1, None), ("planned", "planned", 0, None),
                                            ("buffered", "planned", 2, 0.5)):
        ps = steps[f"mission plan {name}"]
        assert ps["planPath"] == path
        r = httpx.post(f"{cs.base}/api/maps/{cs.map_id}/stream-plan", headers={"Authorization": f"Bearer {cs.key}"},
                       json={"path": path, "speed_mps": SPEED_MPS, "lod": "auto", "deltas": deltas,
                             "lookahead_s": lookahead, **({} if refill is None else {"refill_s": refill})},
                       timeout=120)
        assert r.status_code == 200, r.text
        p2 = r.json()
        assert ps["plan"] == p2 and p2["cells"] == plan["cells"], f"the viewer's {name} plan differs from the API's"
        assert int(ps["totals"]["total_bytes"]["value"]) == p2["total_bytes"] and ps["totals"]["deltas"]["value"] == deltas
        assert float(ps["totals"]["lookahead_s"]["value"]) == lookahead
        kinds = {"upgrade": {"upgrade", "cell"}, "cached": {"missing"}, "planned": {"missing"}}[deltas]
        if refill is not None:
            kinds = {"missing", "held"}
            assert {t["kind"] for t in p2["transitions"]} == kinds, "the buffer covered no cell, or ran dry never"
            assert float(ps["totals"]["refill_s"]["value"]) == refill
        assert {t["kind"] for t in p2["transitions"]} <= kinds, {t["kind"] for t in p2["transitions"]}
        if lookahead:
            assert p2["initial_ahead"] and any(t["ahead"] for t in p2["transitions"]), "the lookahead covered no cell"
        if lookahead or deltas == "planned":
            first = ("POST", f"/api/maps/{cs.map_id}/cells/{p2['cells'][0]}/missing")
        else:
            first = ("GET", f"{base}/{p2['cells'][0]}.glb")
        fetched = [(k, t) for k, t in enumerate(p2["transitions"], start=1) if t["kind"] != "held"]
        want = [first] + [
            ("GET", f"{base}/{t['from']}/upgrade/{t['to']}.glb") if t["kind"] == "upgrade"
            else ("POST", f"/api/maps/{cs.map_id}/cells/{t['to']}/missing") if t["kind"] == "missing"
            else ("GET", f"{base}/{t['to']}.glb") for _, t in fetched]
        fl = steps[f"mission flight {name}"]
        f, reqs = fl["flight"], fl["requests"]
        assert f["state"] == "done" and f["error"] is None, f
        assert [(q["method"], q["url"]) for q in reqs] == want, f"the {deltas} fly-through did not fetch the plan's routes"
        posts = [q["ahead"] for q in reqs if q["method"] == "POST"]
        if lookahead:
            assert posts == [p2["initial_ahead"]] + [t["ahead"] for _, t in fetched], "cells ahead not sent"
        else:
            assert all(a == [] for a in posts), posts
        routes = [q["route"] for q in reqs if q["method"] == "POST"]
        if deltas == "planned":
            assert routes == [p2["cells"][k + 1:] for k in [0, *(k for k, _ in fetched)]], "the path's later cells not sent"
        else:
            assert all(r == [] for r in routes), routes
        assert all(q["status"] == 200 and q["encoding"] == "gzip" for q in reqs), deltas
        assert [q["bodyBytes"] for q in reqs] == [p2["initial_bytes"]] + [t["bytes"] for _, t in fetched], deltas
        assert f["bytesReceived"] == f["bytesPlanned"] == p2["total_bytes"], deltas
        assert all(e["missing"] == 0 for e in f["log"]), deltas
        held = {h["feature"]: h["lod"] for h in f["held"]}
        assert sorted(held) == sorted(want_level), f"{deltas}: the held features are not the last cell's"
        assert all(fineness[held[k]] >= fineness[v] for k, v in want_level.items()), f"{deltas}: a feature held coarser"

    assert_screenshots("mission-chart.png", "mission-plan.png", "mission-flight.png", "mission-flight-done.png",
                       "mission-flight-canvas.png", "mission-flight-gzip.png")
