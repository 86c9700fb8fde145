"""The viewer's localisation replay end to end.

A real server (`navtiles serve --demo`, the seeded demo city at 100,000 points) and
`web/tests/e2e.mjs --scenario localize` (steps in `web/tests/localize.mjs`) in headless Chromium:
the Localization replay panel asks for a seeded flight down the map's long axis, draws the true,
our, ICP and GPS tracks, outlines the planes matched in the scan shown, and tables and charts the
errors; the slider and Play step through the scans. This module checks what the viewer showed
against the API's own answer to the same request. Screenshots land in artifacts/browser/
(localize*.png).
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from tests.conftest import Server, assert_page_clean, run_core_tests, run_e2e

DEMO_POINTS = 100_000
DEMO_SEED = 7
VIEW = ("--width", "1200", "--height", "760")


@pytest.fixture(scope="module")
def demo_server(navtiles_server: Callable[..., Server]) -> tuple[Server, str]:
    """`navtiles serve --demo` (100,000 points, seed 7) with a bootstrap key; (the server, the demo map's id)
    once that map is ready."""
    server = navtiles_server("localize", demo=True, env={
        "NAVTILES_DEMO_POINTS": str(DEMO_POINTS), "NAVTILES_DEMO_SEED": str(DEMO_SEED), "NAVTILES_WORKERS": "1"})
    return server, server.first_map(300, ready=True)["id"]


def _metres(v: float | None) -> str:
    return "–" if v is None else f"{v:.2f} m"


def test_localize_core_units() -> None:
    """Scan at a time, track runs and segments, the summary rows and the error chart."""
    run_core_tests("localize.test.mjs", 5)


@pytest.mark.browser
@pytest.mark.slow
def test_localize_replay_in_the_viewer(demo_server: tuple[Server, str]) -> None:
    ds, map_id = demo_server
    summary, steps, context = run_e2e(ds, f"{ds.base}/?token={ds.key}",
                                      ["--scenario", "localize", "--map-id", map_id, *VIEW], "localize")
    assert_page_clean(summary, context, http=True)
    missing = [s for s in ("localize panel", "localize replay", "localize scan", "localize play") if s not in steps]
    assert not missing, f"e2e steps missing: {missing}{context}"

    shown = steps["localize replay"]
    assert shown["request"] == {"seed": 2}
    # the API answers the same request with the same flight: the viewer showed what it says
    api = ds.post(f"/api/maps/{map_id}/localize/replay", {"seed": 2})
    assert shown["scans"] == len(api["times_s"]) and shown["lengthM"] == pytest.approx(api["length_m"])
    by_method = {t["method"]: t for t in api["tracks"]}
    assert [t["method"] for t in shown["tracks"]] == ["ours", "icp", "gps"]
    for t in shown["tracks"]:
        a = by_method[t["method"]]
        assert t["mean_m"] == pytest.approx(a["mean_m"], abs=1e-9) and t["max_m"] == pytest.approx(a["max_m"], abs=1e-9)
        row = shown["table"][t["method"]]
        assert row["mean"] == _metres(a["mean_m"]) and row["max"] == _metres(a["max_m"])
        assert row["available"] == f"{round(100 * a['available'])} %"
        assert row["now"] == _metres(a["errors_m"][0])
    # ours is the best of the three down the demo street, GPS metres off
    assert by_method["ours"]["mean_m"] < 0.15 and by_method["gps"]["mean_m"] > 1.0
    # one chart line per method; the tracks (and the matched planes' outlines) are on the canvas
    assert sorted(p["method"] for p in shown["chartPaths"]) == ["gps", "icp", "ours"]
    for p in shown["chartPaths"]:  # a vertex per scan with a position
        assert p["moves"] == sum(e is not None for e in by_method[p["method"]]["errors_m"]), p
    assert shown["markers"] == 4 and shown["planeRings"] >= len(api["matched"][0]) >= 3
    px = shown["pixels"]
    assert px["ours"] > 100 and px["ours"] > 3 * px["oursBefore"] and px["gps"] > 50 and px["matched"] > 50, px

    scan = steps["localize scan"]
    k = scan["scan"]
    assert scan["matched"] == api["matched"][k] and scan["planeRings"] >= len(api["matched"][k])
    assert scan["table"]["ours"]["now"] == _metres(by_method["ours"]["errors_m"][k])
    assert f"scan {k + 1} of {len(api['times_s'])}" in scan["info"]
    assert f"{len(api['matched'][k])} matched" in scan["info"]
    planes = {p["id"] for p in ds.get(f"/api/maps/{map_id}/planes")["planes"]}
    assert all(set(m) <= planes for m in api["matched"])
    assert steps["localize play"]["reached"] >= 3
