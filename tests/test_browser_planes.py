"""The viewer's planes end to end: feature colours, the LOD switch, plane picking and the storage panel.

A real server (`navtiles serve --demo`, the seeded demo city at 100,000 points) also gets one of the
Delft AHN3 tiles uploaded through the API; `web/tests/e2e.mjs --scenario planes` and
`--scenario planes-real` (steps in `web/tests/planes.mjs`) drive headless Chromium over both maps.
This module checks their summaries against the API. Screenshots land in artifacts/browser/
(planes*.png).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import pytest

from tests.conftest import Server, assert_page_clean, assert_screenshots, run_core_tests, run_e2e, shared_path

DEMO_POINTS = 100_000  # the smallest demo city the server makes
DEMO_SEED = 7
REAL_CLOUD = "data/realworld/ahn3_cropped_2.laz"  # Delft, 208,432 points, metres
REAL_POINTS = 208_432
E2E_TIMEOUT_S = 240
VIEW = ("--width", "1100", "--height", "720")
LEVELS = ("coarse", "medium", "fine")


@dataclass
class PlanesServer:
    server: Server
    key: str
    demo_id: str
    real_id: str

    @property
    def login_url(self) -> str:
        return f"{self.server.base}/?token={self.key}"

    def get(self, path: str) -> dict:
        return self.server.get(path)


@pytest.fixture(scope="module")
def planes_server(navtiles_server: Callable[..., Server]) -> PlanesServer:
    """`navtiles serve --demo` (seeded demo city) plus the Delft tile uploaded; both maps ready."""
    cloud = shared_path(REAL_CLOUD)
    server = navtiles_server("planes", demo=True, env={
        "NAVTILES_DEMO_POINTS": str(DEMO_POINTS), "NAVTILES_DEMO_SEED": str(DEMO_SEED), "NAVTILES_WORKERS": "2"})
    demo_id = server.first_map(120)["id"]
    real_id = server.upload(cloud, "Delft AHN3 tile 2")
    server.wait_ready(demo_id, 180)
    server.wait_ready(real_id, 180)
    assert server.key is not None
    return PlanesServer(server=server, key=server.key, demo_id=demo_id, real_id=real_id)


def _run_e2e(ps: PlanesServer, scenario: str, map_id: str) -> tuple[dict, dict[str, dict], str]:
    """Run one e2e.mjs scenario; returns its summary, its steps by name and a context for messages."""
    summary, steps, context = run_e2e(ps.server, ps.login_url, ["--scenario", scenario, "--map-id", map_id, *VIEW], scenario)
    assert_page_clean(summary, context)
    return summary, steps, context


def _bytes_shown(text: str) -> float:
    m = re.fullmatch(r"([\d.]+) (B|KiB|MiB|GiB)", text)
    assert m, f"not a size: {text!r}"
    return float(m.group(1)) * 1024 ** ("B", "KiB", "MiB", "GiB").index(m.group(2))


def test_planes_core_units() -> None:
    """Feature colours, the forced-LOD rule against a model of REPLACE refinement, storage rows, descriptors."""
    run_core_tests("planes.test.mjs", 15)


@pytest.mark.browser
@pytest.mark.slow
def test_planes_coloured_lod_switch_pick_and_storage(planes_server: PlanesServer) -> None:
    """The demo city: storage panel = report; each forced LOD draws the report's faces; clicks show descriptors."""
    ps = planes_server
    _, steps, context = _run_e2e(ps, "planes", ps.demo_id)
    storage = ps.get(f"/api/maps/{ps.demo_id}")["report"]["storage"]
    planes = {p["id"]: p for p in ps.get(f"/api/maps/{ps.demo_id}/planes")["planes"]}

    expected = ["planes map shown", "storage panel", *(f"lod {lod}" for lod in LEVELS), "lod order", "shaded look",
                "close up", "pick coarse", "pick fine", "pick background", "lod auto", "planes fetched once"]
    missing = [s for s in expected if s not in steps]
    assert not missing, f"e2e steps missing: {missing}{context}"

    # The storage panel shows the report's numbers (Table 5.1: cloud vs each LOD).
    table = steps["storage panel"]["table"]
    assert int(table["cloud"]["elements"].replace(",", "")) == storage["cloud"]["points"] == DEMO_POINTS
    assert abs(_bytes_shown(table["cloud"]["bytes"]) - storage["cloud"]["bytes"]) <= 0.006 * storage["cloud"]["bytes"]
    for lod in LEVELS:
        row, want = table[lod], storage["lods"][lod]
        assert int(row["elements"].replace(",", "")) == want["vertices"], (lod, row, want)
        assert int(row["faces"].replace(",", "")) == want["faces"], (lod, row, want)
        assert abs(_bytes_shown(row["bytes"]) - want["bytes"]) <= 0.006 * want["bytes"], (lod, row, want)

    # Forcing each LOD draws exactly that level of the whole map: the report's faces and features.
    for lod in LEVELS:
        s, want = steps[f"lod {lod}"], storage["lods"][lod]
        assert s["faces"] == s["triangles"] == want["faces"], (lod, s, want)
        assert s["features"] == want["features"] == len(planes), (lod, s, want)
        assert s["colors"] >= min(8, s["features"]), s
        assert s["residualMeshes"] > 0 and s["hueBins"] >= 4, s
    faces = steps["lod order"]["faces"]
    assert faces["fine"] > faces["medium"] > faces["coarse"] > 0, faces
    assert steps["lod order"]["featuresSameColour"] == len(planes), "every feature keeps its colour at every LOD"
    assert steps["shaded look"]["colors"] == 1 and steps["shaded look"]["saturated"] < 0.01, steps["shaded look"]
    close = steps["close up"]
    assert close["coarse"]["coarse"] > 0 and close["coarse"]["medium"] == close["coarse"]["fine"] == 0, close
    assert close["auto"]["fine"] > 0, close

    # Clicks on known roofs show their descriptors (API numbers) and the clicked mesh's LOD.
    for lod in ("coarse", "fine"):
        s = steps[f"pick {lod}"]
        plane = planes[s["id"]]
        assert s["lod"] == lod and s["rows"]["lod"] == lod
        assert int(s["rows"]["id"]) == plane["id"] and int(s["rows"]["inliers"].replace(",", "")) == plane["inliers"]
        assert plane["normal"][2] > 0.9, "the clicked plane is a roof"
    assert steps["pick coarse"]["id"] != steps["pick fine"]["id"]
    assert steps["planes fetched once"]["requests"] == 1
    assert steps["lod auto"]["points"] > 0
    assert_screenshots("planes.png", "planes-storage.png", "planes-natural.png", "planes-close-auto.png",
                       *(f"planes-lod-{lod}.png" for lod in LEVELS), "planes-picked-coarse.png", "planes-picked-fine.png")


@pytest.mark.browser
@pytest.mark.slow
def test_planes_real_delft_tile(planes_server: PlanesServer) -> None:
    """A real aerial LiDAR tile (Delft AHN3), uploaded and shown with its planes coloured by feature."""
    ps = planes_server
    summary, steps, context = _run_e2e(ps, "planes-real", ps.real_id)
    s = steps["real map planes"]
    m = ps.get(f"/api/maps/{ps.real_id}")
    assert s["points"] == m["points"] == REAL_POINTS
    assert m["planes"] and m["planes"] >= 20, m["planes"]
    assert s["triangles"] > 0 and s["triangles"] == s["faces"], s
    assert s["features"] >= 2 and s["colors"] >= 2 and s["hueBins"] >= 3, s
    lods = m["report"]["storage"]["lods"]
    assert s["faces"] <= lods["fine"]["faces"] + lods["medium"]["faces"] + lods["coarse"]["faces"]
    assert_screenshots("planes-real.png", "planes-real-meshes.png")
    assert summary["ok"]
