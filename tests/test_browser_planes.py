"""The viewer's planes end to end: feature colours, the LOD switch, plane picking and the storage panel.

A real server (`navtiles serve --demo`, the seeded demo city at 100,000 points) also gets one of the
Delft AHN3 tiles uploaded through the API; `web/tests/e2e.mjs --scenario planes` and
`--scenario planes-real` (steps in `web/tests/planes.mjs`) drive headless Chromium over both maps.
This module checks their summaries against the API. Screenshots land in artifacts/browser/
(planes*.png).
"""

from __future__ import annotations

import os
import re
import secrets
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest

from tests.conftest import shared_path
from tests.test_browser import (
    ARTIFACTS,
    CHROMIUM,
    ROOT,
    WEB,
    Server,
    _free_port,
    _navtiles,
    _pump,
    _require,
    run_core_tests,
    run_e2e,
)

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
    def base(self) -> str:
        return f"http://127.0.0.1:{self.server.port}"

    @property
    def login_url(self) -> str:
        return f"{self.base}/?token={self.key}"

    def get(self, path: str) -> dict:
        r = httpx.get(f"{self.base}{path}", headers={"Authorization": f"Bearer {self.key}"}, timeout=30)
        assert r.status_code == 200, f"GET {path}: {r.status_code} {r.text[:300]}"
        return r.json()


def _wait_ready(base: str, headers: dict[str, str], map_id: str, server: Server, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    m: dict = {}
    while time.monotonic() < deadline:
        if server.proc.poll() is not None:
            pytest.fail(f"navtiles serve exited with {server.proc.returncode}:\n{server.log_tail()}")
        m = httpx.get(f"{base}/api/maps/{map_id}", headers=headers, timeout=10).json()
        if m.get("state") == "ready":
            return m
        if m.get("state") == "failed":
            pytest.fail(f"map {map_id} failed to build: {m.get('job')}\n{server.log_tail()}")
        time.sleep(0.25)
    pytest.fail(f"map {map_id} was not ready within {timeout} s: {m.get('job')}\n{server.log_tail()}")


@pytest.fixture(scope="module")
def planes_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PlanesServer]:
    """`navtiles serve --demo` (seeded demo city) plus the Delft tile uploaded; both maps ready."""
    _require(CHROMIUM.exists(), f"{CHROMIUM} is missing (apt-get install chromium)")
    _require((WEB / "dist" / "index.html").exists(), "web/dist is missing: run `npm run build` in web/")
    _require((WEB / "node_modules" / "playwright-core").exists(), "web/node_modules is missing: run `npm ci` in web/")
    cloud = shared_path(REAL_CLOUD)
    exe = _navtiles()
    port = _free_port()
    key = f"nt_planes_e2e_{secrets.token_hex(16)}"
    env = {**os.environ, "NAVTILES_DEMO_POINTS": str(DEMO_POINTS), "NAVTILES_DEMO_SEED": str(DEMO_SEED),
           "NAVTILES_BOOTSTRAP_KEY": key, "NAVTILES_WORKERS": "2", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [exe, "serve", "--demo", "--host", "127.0.0.1", "--port", str(port),
         "--data-dir", str(tmp_path_factory.mktemp("navtiles-planes-e2e"))],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, env=env, cwd=ROOT,
    )
    server = Server(proc=proc, port=port)
    threading.Thread(target=_pump, args=(server,), daemon=True).start()
    base = f"http://127.0.0.1:{port}"
    headers = {"Authorization": f"Bearer {key}"}
    try:
        deadline = time.monotonic() + 120
        demo_id = None
        while time.monotonic() < deadline and demo_id is None:
            if proc.poll() is not None:
                pytest.fail(f"navtiles serve exited with {proc.returncode}:\n{server.log_tail()}")
            try:
                r = httpx.get(f"{base}/api/maps", headers=headers, timeout=2)
                maps = r.json()["maps"] if r.status_code == 200 else []
                demo_id = maps[0]["id"] if maps else None
            except httpx.HTTPError:
                pass
            time.sleep(0.25)
        if demo_id is None:
            pytest.fail(f"the demo map did not appear within 120 s:\n{server.log_tail()}")
        with cloud.open("rb") as f:
            r = httpx.post(f"{base}/api/maps", headers=headers, timeout=60,
                           files={"file": (cloud.name, f, "application/octet-stream")},
                           data={"name": "Delft AHN3 tile 2", "units": "m"})
        assert r.status_code == 202, f"uploading {cloud.name}: {r.status_code} {r.text[:300]}"
        real_id = r.json()["map_id"]
        _wait_ready(base, headers, demo_id, server, 180)
        _wait_ready(base, headers, real_id, server, 180)
        yield PlanesServer(server=server, key=key, demo_id=demo_id, real_id=real_id)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _run_e2e(ps: PlanesServer, scenario: str, map_id: str) -> tuple[dict, dict[str, dict], str]:
    """Run one e2e.mjs scenario; returns its summary, its steps by name and a context for messages."""
    summary, steps, context = run_e2e(ps.server, ps.login_url, ["--scenario", scenario, "--map-id", map_id, *VIEW], scenario)
    assert summary["pageErrors"] == [] and summary["consoleErrors"] == [], context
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
    for name in ["planes.png", "planes-storage.png", "planes-natural.png", "planes-close-auto.png",
                 *(f"planes-lod-{lod}.png" for lod in LEVELS), "planes-picked-coarse.png", "planes-picked-fine.png"]:
        path = ARTIFACTS / name
        assert path.exists() and path.stat().st_size > 1000, f"screenshot {path} is missing or empty"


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
    for name in ("planes-real.png", "planes-real-meshes.png"):
        path = ARTIFACTS / name
        assert path.exists() and path.stat().st_size > 1000, f"screenshot {path} is missing or empty"
    assert summary["ok"]
