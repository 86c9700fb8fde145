"""The viewer end to end: the real server with the demo city, driven in headless Chromium.

`web/tests/e2e.mjs` does the browser work (login, map list, tiles, canvas pixels, upload error,
logout) and prints a JSON summary; this module starts `navtiles serve --demo`, runs it and checks
the summary. Screenshots land in artifacts/browser/.
"""

from __future__ import annotations

from collections.abc import Callable

import httpx
import pytest

from tests.conftest import (
    DEMO_POINTS,
    Server,
    assert_page_clean,
    assert_screenshots,
    run_core_tests,
    run_e2e,
    shared_path,
)


@pytest.fixture(scope="module")
def demo_server(navtiles_server: Callable[..., Server]) -> Server:
    """`navtiles serve --demo` with its own bootstrap key (the one in the login URL it prints)."""
    return navtiles_server("demo", demo=True, key="", env={"NAVTILES_DEMO_POINTS": str(DEMO_POINTS)})


def test_viewer_core_units() -> None:
    """The viewer's core (API client, token, polling, state, colours, framing) under node --test."""
    run_core_tests("core.test.mjs", 30)


@pytest.mark.browser
@pytest.mark.slow
def test_viewer_shows_demo_city(demo_server: Server) -> None:
    """Log in with the printed link, watch the demo map build, and see its point cloud drawn."""
    assert demo_server.login_url is not None
    summary, steps, context = run_e2e(demo_server, demo_server.login_url, [], "viewer")

    expected = ["wrong key refused", "form login", "token login", "demo map ready", "tiles drawn",
                "tiles settled", "canvas pixels", "orbit", "reload keeps login", "logout"]
    missing = [s for s in expected if s not in steps]
    assert not missing, f"e2e steps missing from the summary: {missing}{context}"
    assert "Login failed" in steps["wrong key refused"]["message"]
    assert steps["token login"]["role"] == "admin", "the demo login link should carry an admin key"
    assert "bad upload refused" in steps, "the admin's bad upload was not checked"
    assert steps["bad upload refused"]["code"], steps["bad upload refused"]

    settled = steps["tiles settled"]
    assert settled["tilesLoaded"] > 0 and settled["pointsDrawn"] > 0
    assert settled["render"]["points"] > 0
    map_points = httpx.get(
        f"{demo_server.base}/api/maps/{steps['demo map ready']['mapId']}",
        headers={"Authorization": f"Bearer {demo_server.login_url.split('token=', 1)[1]}"},
        timeout=10,
    ).json()["points"]
    assert 0 < settled["pointsDrawn"] <= map_points

    px = steps["canvas pixels"]
    assert px["foregroundFraction"] >= 0.02 and px["distinctColors"] >= 20, px
    assert px["background"] == [0x1B, 0x1F, 0x24], f"the canvas background is not the viewer's: {px['background']}"
    assert steps["orbit"]["changedFraction"] >= 0.01
    assert_screenshots("login-error.png", "canvas.png", "viewer.png", "canvas-orbited.png", "upload-error.png")
    assert_page_clean(summary)


UPLOAD_FILE = "data/realworld/autzen_trim.las"  # 110,000 points with RGB, stored in feet


@pytest.mark.browser
@pytest.mark.slow
def test_viewer_uploads_views_and_deletes_real_cloud(demo_server: Server) -> None:
    """Upload Autzen (feet, RGB) through the form, follow its build, view it, recolour it, delete it."""
    cloud = shared_path(UPLOAD_FILE)
    assert demo_server.login_url is not None
    summary, steps, context = run_e2e(demo_server, demo_server.login_url,
                                      ["--scenario", "upload", "--upload", str(cloud), "--units", "ft"], "viewer upload")

    built = steps["upload built"]
    assert built["points"] == 110_000, built
    assert built["units"] == "ft", built
    # README of the data: 358.9 x 171.5 x 34.8 m once the feet are converted.
    for got, want in zip(built["size_m"], (358.9, 171.5, 34.8), strict=True):
        assert abs(got - want) < 0.2, f"uploaded map size {built['size_m']} m, expected about 358.9 x 171.5 x 34.8"
    assert any(s.startswith("form: Building") for s in built["seen"]), f"the form never showed the build: {built['seen']}"

    viewed = steps["upload viewed"]
    assert viewed["sizeShown"] == "358.9 m × 171.5 m × 34.8 m", viewed["sizeShown"]
    assert viewed["pointsDrawn"] == 110_000, f"a map this small should be drawn whole: {viewed}"
    assert viewed["canvas"]["foregroundFraction"] >= 0.02 and viewed["canvas"]["distinctColors"] >= 20
    # Autzen has RGB: switching to the height ramp recolours many pixels.
    assert steps["height colours"]["changedFraction"] >= 0.02, steps["height colours"]
    assert steps["upload deleted"]["selected"] != built["mapId"]
    assert_page_clean(summary)
