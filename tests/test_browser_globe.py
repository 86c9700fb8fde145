"""CesiumJS as a second 3D Tiles client: a georeferenced map's tileset on the globe page (web/globe.html).

A real server gets a real Delft AHN3 cloud (../shared/data/realworld/ahn3_cropped_2.laz, RD New
coordinates, every 4th point; the file names no CRS) uploaded with ``crs=EPSG:28992``: its ingest places
the map (the answer's ``crs``, ``origin_wgs84``, ``ecef_transform``; the tileset root's ``transform``). `web/tests/e2e.mjs --scenario globe` (steps in
`web/tests/globe.mjs`) logs in through the viewer, follows its globe link and drives CesiumJS in headless
Chromium (SwiftShader): the tileset loads (``tilesLoaded``, ``allTilesLoaded``) and draws (the last
frame's statistics select tiles and issue draw commands, no tile failed, the tileset changes the pixels of
the empty globe), and no request leaves the machine (no Cesium ion, no imagery, no terrain). This module
checks where CesiumJS put the map against pyproj: the tileset's bounding sphere centre within 2 m of
pyproj's ECEF (EPSG:4978) of the map's bounds centre in RD New, the root transform as served and as the
answer gives it, the origin it implies against pyproj's, the legend and the viewer's link. Screenshots land in artifacts/browser/ (globe*.png).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import httpx
import laspy
import numpy as np
import pyproj
import pytest

from tests.conftest import (
    ARTIFACTS,
    WEB,
    Server,
    assert_page_clean,
    assert_screenshots,
    require,
    run_core_tests,
    run_e2e,
    shared_path,
)
from workers.geo import georef_for

CRS = "EPSG:28992"
KEEP_EVERY = 4
MAP_TIMEOUT_S = 240
E2E_TIMEOUT_S = 240
VIEW = ("--width", "960", "--height", "640")
SPHERE_TOLERANCE_M = 2.0


def _delft_subset(tmp: Path) -> Path:
    """Every KEEP_EVERY-th point of the real Delft AHN3 tile, as LAS (RD New metres, no CRS in the file)."""
    las = laspy.read(shared_path("data/realworld/ahn3_cropped_2.laz"))
    out = laspy.LasData(laspy.LasHeader(point_format=las.header.point_format, version=las.header.version))
    out.header.offsets = las.header.offsets
    out.header.scales = las.header.scales
    out.points = las.points[::KEEP_EVERY].copy()
    path = tmp / "delft_ahn3_quarter.las"
    out.write(path)
    return path


def _upload(server: Server, path: Path, name: str) -> str:
    with path.open("rb") as f:
        r = httpx.post(f"{server.base}/api/maps", headers=server.auth, timeout=60,
                       files={"file": (path.name, f, "application/octet-stream")},
                       data={"name": name, "units": "m", "crs": CRS})
    assert r.status_code == 202, r.text
    return r.json()["map_id"]


def _lon_lat(lon: float, lat: float) -> str:
    return f"{abs(lon):.5f}° {'W' if lon < 0 else 'E'}, {abs(lat):.5f}° {'S' if lat < 0 else 'N'}"


def test_globe_core_units() -> None:
    """Which maps the globe page shows, its address (ids escaped and read back), the legend's text."""
    run_core_tests("globe.test.mjs", 7)


@pytest.mark.browser
@pytest.mark.slow
def test_globe_cesium_places_and_draws_a_georeferenced_map(
        navtiles_server: Callable[..., Server], tmp_path: Path) -> None:
    require((WEB / "dist" / "globe.html").exists() and (WEB / "dist" / "cesium" / "Workers").is_dir(),
            "web/dist has no globe page: run `npm run build` in web/ (it builds the viewer, then the globe page)")
    server = navtiles_server("globe", env={"NAVTILES_NAV": "false", "NAVTILES_WORKERS": "1"})
    map_id = _upload(server, _delft_subset(tmp_path), "Delft AHN3 (globe)")
    m = server.wait_ready(map_id, MAP_TIMEOUT_S)
    assert m["crs"] == CRS and m["crs_name"] == "Amersfoort / RD New", m
    assert m["unit_scale"] == 1.0
    georef = georef_for(CRS, m["origin"], m["unit_scale"])
    lon, lat, h = georef.origin_wgs84()
    assert m["origin_wgs84"] == pytest.approx([lon, lat, h], abs=1e-9)

    summary, steps, context = run_e2e(server, f"{server.base}/?token={server.key}",
                                      ["--scenario", "globe", "--map-id", map_id, "--tiles-timeout-s", "150", *VIEW],
                                      "globe", E2E_TIMEOUT_S)
    assert_page_clean(summary, context, http=True)
    for name in ("globe link", "globe tiles", "globe pixels", "globe legend", "globe requests"):
        assert name in steps, f"e2e step {name!r} missing{context}"

    # 1. Loaded and drawn: every tile the view needs, none failed, tiles selected and draw commands issued.
    tiles = steps["globe tiles"]
    assert tiles["tilesLoaded"] and tiles["allTilesLoadedCount"] >= 1 and tiles["tileErrors"] == []
    stats = tiles["stats"]
    assert stats["selected"] > 0 and stats["numberOfCommands"] > 0 and stats["numberOfTilesWithContentReady"] > 0, stats
    # the point cloud child draws too: at this view, every point of the map (its tiles refine by ADD)
    assert stats["numberOfPointsSelected"] == m["points"] == 208_432 // KEEP_EVERY, (stats, m["points"])
    assert stats["numberOfPendingRequests"] == 0 and stats["numberOfTilesProcessing"] == 0, stats

    # 2. Where CesiumJS put it: the root transform as served, the sphere where pyproj puts the bounds' centre
    # (RD New coordinates = local + origin, straight through pyproj to ECEF).
    root = json.loads(server.get_bytes(f"/tiles/{map_id}/tileset.json"))["root"]
    served = root["transform"]
    assert served == pytest.approx(m["ecef_transform"], rel=1e-12, abs=1e-9)
    assert tiles["rootTransform"] == pytest.approx(served, rel=1e-12, abs=1e-9)
    lo, hi = np.asarray(m["bounds"]["min"]), np.asarray(m["bounds"]["max"])
    to_ecef = pyproj.Transformer.from_crs(CRS, "EPSG:4978", always_xy=True)
    box_centre = np.asarray(root["boundingVolume"]["box"][:3])  # the root box: meshes and points, padded
    rd = np.array([(lo + hi) / 2, [0.0, 0.0, 0.0], box_centre]) + np.asarray(m["origin"])
    want_centre, want_origin, want_box = np.stack(to_ecef.transform(rd[:, 0], rd[:, 1], rd[:, 2]), axis=1)
    assert np.linalg.norm(georef.local_to_ecef([(lo + hi) / 2])[0] - want_centre) < 1e-3
    sphere = tiles["boundingSphere"]
    centre = np.asarray(sphere["center"])
    to_centre = float(np.linalg.norm(centre - want_centre))
    to_origin = float(np.linalg.norm(centre - want_origin))
    to_box = float(np.linalg.norm(centre - want_box))
    print(f"\nglobe: sphere centre {to_centre:.4f} m from pyproj's bounds centre ({to_box * 1000:.1f} mm from its "
          f"root box centre, {np.linalg.norm(box_centre - (lo + hi) / 2):.4f} m from the bounds centre in the local "
          f"frame), {to_origin:.2f} m from the origin; "
          f"radius {sphere['radius']:.2f} m; loaded in {tiles['load_s']:.1f} s "
          f"(allTilesLoaded at {tiles['firstAllTilesLoadedMs'] / 1000:.1f} s after the page started)")
    assert to_centre <= SPHERE_TOLERANCE_M, f"the bounding sphere centre is {to_centre:.3f} m from pyproj's"
    # and CesiumJS put the root box's centre where pyproj does, to the transform's fit (mm over the map)
    assert to_box <= 0.01 + m["ecef_residual_m"], (to_box, m["ecef_residual_m"])
    half_diagonal = float(np.linalg.norm(hi - lo)) / 2
    assert abs(to_origin - float(np.linalg.norm((lo + hi) / 2))) <= SPHERE_TOLERANCE_M
    assert half_diagonal <= sphere["radius"] <= half_diagonal + 2.0, (sphere["radius"], half_diagonal)
    # the local origin where the transform puts it (CesiumJS's geodetic conversion) is pyproj's
    tlon, tlat, th = tiles["transformOrigin"]
    assert math.isclose(tlon, lon, abs_tol=1e-7) and math.isclose(tlat, lat, abs_tol=1e-7), (tlon, tlat, lon, lat)
    assert abs(th - h) <= 0.01, (th, h)
    slon, slat, _ = sphere["lonLatHeight"]
    assert 4.3 < slon < 4.4 and 51.9 < slat < 52.1, "the Delft tile is not in Delft"

    # 3. Drawn where it should be: the tileset changes the empty globe's pixels around the view's centre.
    px = steps["globe pixels"]
    assert px["tileset"]["fraction"] >= 0.01, px
    bb = px["tileset"]["bbox"]
    assert bb["x0"] < 0.5 < bb["x1"] and bb["y0"] < 0.5 < bb["y1"], f"the tileset is not at the view's centre: {bb}"
    assert px["repeat"]["fraction"] <= 0.1 * px["tileset"]["fraction"], px

    # 4. The legend: name, CRS, origin; the viewer's link to the page.
    link = steps["globe link"]
    assert link["georeferenced"] and link["href"] == f"/globe.html?map={map_id}" and link["crs"] == CRS, link
    legend = steps["globe legend"]["legend"]
    assert legend["name"] == m["name"]
    assert legend["crs"] == CRS and legend["crs_name"] == m["crs_name"]
    assert legend["origin"] == _lon_lat(lon, lat), (legend, lon, lat)
    assert legend["height"] == f"{h:.2f} m (WGS 84 ellipsoid)"

    # 5. Nothing left the machine.
    req = steps["globe requests"]
    assert req["leaving"] == [] and req["failed"] == [] and req["local"] > 0, req
    assert_screenshots("globe-canvas.png", "globe-empty.png", "globe.png")
    assert (ARTIFACTS / "summary-globe.json").exists()
