"""The ops dashboard end to end: the real server with the demo city, sensors registered through the
API, live reports posted while the viewer is open in headless Chromium.

`web/tests/e2e.mjs --scenario ops` (the steps are in `web/tests/ops.mjs`) posts a history, opens
the Ops tab, posts reports after the page is open and checks they arrive through the stream,
pages, filters, pauses and resumes the stream across refused reconnects, counts the map markers
and plays an audio clip. This module starts `navtiles serve --demo` with a bootstrap key,
registers the two sensors, runs it and checks its summary against the API. Screenshots land in
artifacts/browser/ (ops*.png).
"""

from __future__ import annotations

import wave
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.conftest import DEMO_POINTS, Server, assert_page_clean, assert_screenshots, run_core_tests, run_e2e

ACOUSTIC = "aaus-e2e-01"
RADIATION = "bgeigie-e2e-01"
#: Map-local positions on the demo city (170 m × 120 m, a street runs along x = 25 m).
ACOUSTIC_AT = {"x": -30.0, "y": 10.0, "z": 2.0}
RADIATION_AT = {"x": 25.0, "y": -20.0, "z": 1.0}
#: How long a posted report may take to show in the open page.
LIVE_LATENCY_S = 5.0
CLIP_SR = 22050


def write_siren_clip(path: Path, seed: int = 1) -> Path:
    """A 6 s mono WAV: faint pink noise with a 3 s synthesized siren from 1.5 s (the default model's own class)."""
    from workers.acoustic.synth import coloured_noise, siren

    rng = np.random.default_rng(seed)
    event = siren(rng, CLIP_SR, 3.0)
    x = 0.01 * coloured_noise(rng, int(6.0 * CLIP_SR), 1.0)
    start = int(1.5 * CLIP_SR)
    x[start:start + len(event)] += event
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(CLIP_SR)
        w.writeframes((np.clip(x, -1, 1) * 32767).astype("<i2").tobytes())
    return path


@pytest.fixture(scope="module")
def ops_server(navtiles_server: Callable[..., Server]) -> tuple[Server, str, str]:
    """`navtiles serve --demo` with a bootstrap key; yields the server, the key and the demo map id."""
    server = navtiles_server("ops", demo=True, env={
        "NAVTILES_DEMO_POINTS": str(DEMO_POINTS),
        "NAVTILES_DEMO_SENSORS": "0"})  # this test counts the markers of the two sensors it registers
    assert server.key is not None
    return server, server.key, server.first_map(120)["id"]


def _register(base: str, key: str, map_id: str) -> dict[str, dict]:
    headers = {"Authorization": f"Bearer {key}"}
    out = {}
    for sid, kind, pos in ((ACOUSTIC, "acoustic", ACOUSTIC_AT), (RADIATION, "radiation", RADIATION_AT)):
        r = httpx.post(f"{base}/api/sensors", headers=headers, timeout=10,
                       json={"id": sid, "kind": kind, "position": pos, "map_id": map_id})
        assert r.status_code == 201, f"POST /api/sensors {sid}: {r.status_code} {r.text}"
        out[sid] = r.json()
    return out


def test_ops_core_units() -> None:
    """The dashboard's core (SSE parser, event stream, event log, filters, heat grid, terrain) under node --test."""
    run_core_tests("ops.test.mjs", 30)


@pytest.mark.browser
@pytest.mark.slow
def test_ops_dashboard_live(ops_server: tuple[Server, str, str], tmp_path: Path) -> None:
    """Reports posted while the page is open show up live; filters, paging, resume, markers, sensors, audio."""
    server, key, map_id = ops_server
    clip = write_siren_clip(tmp_path / "siren-synth.wav")
    base = server.base
    registered = _register(base, key, map_id)
    assert server.login_url is not None and server.login_url.endswith(key), "the demo link should carry the bootstrap key"
    summary, steps, context = run_e2e(server, server.login_url,
                                      ["--scenario", "ops", "--acoustic-sensor", ACOUSTIC, "--radiation-sensor", RADIATION,
                                       "--audio", str(clip)], "ops")
    expected = ["ops history posted", "ops opened", "ops paged", "ops live", "ops filter confidence",
                "ops filters", "ops resume", "ops audio", "ops maps tab"]
    missing = [s for s in expected if s not in steps]
    assert not missing, f"steps missing from the summary: {missing}{context}"

    opened = steps["ops opened"]
    assert opened["mapId"] == map_id
    assert opened["sensorMarkers"] == 2, "both sensors have map-local positions on the demo map"
    assert opened["heatTexels"] > 0, "the radiation drive should colour the heat layer"
    assert opened["health"][ACOUSTIC]["health"] == "stale" and opened["health"][RADIATION]["health"] == "ok"
    history = steps["ops history posted"]["reports"]
    assert steps["ops paged"]["rows"] == history and steps["ops paged"]["eventMarkers"] == 1

    live = steps["ops live"]
    assert live["latency_s"] < LIVE_LATENCY_S, f"live reports took {live['latency_s']} s to show"
    assert live["received"] == 7
    assert live["markers"] == {"eventMarkers": 3, "sensorMarkers": 2, "heatTexels": live["markers"]["heatTexels"]}
    assert live["sirenPixels"]["after"] > live["sirenPixels"]["before"] + 20, live["sirenPixels"]
    # The status panel shows exactly what the API says about the sensor.
    api = httpx.get(f"{base}/api/sensors", headers={"Authorization": f"Bearer {key}"}, timeout=10).json()["sensors"]
    status = {s["id"]: s["status"] for s in api}
    shown = live["health"][ACOUSTIC]
    assert shown["lastTime"] == live["api"][ACOUSTIC]["last_report_time"]
    assert datetime.fromisoformat(shown["lastTime"].replace("Z", "+00:00")) == datetime.fromisoformat(
        live["topRows"][-2]["time"].replace("Z", "+00:00")), "the last report is the newest acoustic report (dog_bark)"
    assert shown["health"] == "ok" and shown["reports"] == "3"
    assert shown["battery"] == "3.64 V · 71 %", shown["battery"]
    assert live["health"][RADIATION]["battery"] == "3.70 V"
    assert status[ACOUSTIC]["reports"] >= 3 and registered[ACOUSTIC]["status"]["reports"] == 0

    conf = steps["ops filter confidence"]
    assert sorted(conf["rows"]) == ["hist-gunshot", "live-siren"], conf
    assert conf["eventMarkers"] == 2 and conf["heatTexels"] > 0, "markers follow the filter, the heat layer does not"
    assert conf["eventMarkersAfterLive"] == 3, "the confident live event got a marker"
    assert "live-horn-high" in conf["afterLive"] and "live-horn-low" not in conf["afterLive"]
    filters = steps["ops filters"]
    assert filters["bySiren"] == ["live-siren"]
    assert filters["bySensor"] == {"rows": 100, "hasMore": True}
    assert filters["byAudioSource"]["rows"] == 0 and filters["byTime"]["rows"] == 0
    assert filters["byTime"]["eventMarkers"] == 0 and filters["byTime"]["heatTexels"] == 0

    resume = steps["ops resume"]
    assert resume["lastEventIds"] == [str(resume["lastSeq"])] * 3
    assert [s["failures"] for s in resume["states"] if s["state"] == "retrying"] == [1, 2], resume["states"]
    first, second = resume["gaps_ms"]
    assert 900 <= first <= 2600 and 1900 <= second <= 4600, f"backoff gaps {resume['gaps_ms']} ms"

    audio = steps["ops audio"]
    target, meta = audio["target"], audio["clip"]
    assert target["label"] == "siren" and target["source"] == "audio" and target["clip_id"] == audio["clipId"], target
    assert 1.0 <= target["onset_s"] <= 2.0 and 4.0 <= target["offset_s"] <= 5.0, "the siren lies at 1.5–4.5 s in the clip"
    assert all(r["buttons"] == 1 for r in audio["rows"]) and target["id"] in [r["id"] for r in audio["rows"]]
    assert audio["played"]["clip"]["bytes"] == audio["wavBytes"] == meta["bytes"]
    assert abs(audio["played"]["duration"] - meta["duration_s"]) < 0.05
    paths = [r["url"] for r in audio["clipRequests"]]
    assert f"/api/clips/{audio['clipId']}" in paths and meta["audio_url"] in paths, paths
    assert all(r["authorization"] == f"Bearer {key}" for r in audio["clipRequests"]), audio["clipRequests"]
    assert target["offset_s"] - 0.05 <= audio["stoppedAt_s"] <= target["offset_s"] + 0.25 < meta["duration_s"], (
        f"the clip should stop at the event's offset ({target['offset_s']} s), stopped at {audio['stoppedAt_s']}")
    assert audio["replay"]["played"] > audio["played"]["clip"]["played"]
    assert steps["ops maps tab"]["hash"] == ""

    assert_screenshots("ops.png", "ops-canvas.png", "ops-filtered.png", "ops-audio.png")
    assert_page_clean(summary)
    assert all(" 503 " in e for e in summary["httpErrors"]), f"unexpected HTTP errors: {summary['httpErrors']}"
