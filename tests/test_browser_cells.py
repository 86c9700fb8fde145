"""The viewer's navigation cells end to end: boxes, neighbour graph, picking, PVS heat map, LOD panel.

A real server (`navtiles serve` with the navigation stages on and cheap cell/PVS parameters) gets a
seeded 100 m x 80 m demo city uploaded through the API. As soon as the map itself is ready (its
build_nav job still running), `web/tests/e2e.mjs --scenario cells` (steps in `web/tests/cells.mjs`)
drives headless Chromium: it follows the nav job in the map list, waits for the viewer to fetch the
cells, and checks the drawing, picking and PVS painting against the API. This module checks its
summary against the API again, and checks what the viewer relies on: the face order of every
plane's fine mesh in the tile GLBs is the order the PVS route's `face` indexes. Screenshots land in
artifacts/browser/ (cells*.png).
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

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

NAV_PARAMS = {"cells": {"voxel_m": 1.0, "clearance_m": 1.0, "max_aerial_cell_m": [12.0, 12.0, 12.0]},
              "pvs": {"uniform_rays": 1024, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 2,
                      "coherence_passes": 1, "sample_edge_m": 8.0}}
CITY = {"seed": 5, "points": 100_000, "size_m": (100.0, 80.0)}
E2E_TIMEOUT_S = 240
NAV_TIMEOUT_S = 200
VIEW = ("--width", "1100", "--height", "720")


@dataclass
class CellsServer:
    server: Server
    key: str
    map_id: str
    data_dir: Path

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.server.port}"

    def get(self, path: str) -> dict:
        r = httpx.get(f"{self.base}{path}", headers={"Authorization": f"Bearer {self.key}"}, timeout=30)
        assert r.status_code == 200, f"GET {path}: {r.status_code} {r.text[:300]}"
        return r.json()

    def get_bytes(self, path: str) -> bytes:
        r = httpx.get(f"{self.base}{path}", headers={"Authorization": f"Bearer {self.key}"}, timeout=30)
        assert r.status_code == 200, f"GET {path}: {r.status_code}"
        return r.content


@pytest.fixture(scope="module")
def cells_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[CellsServer]:
    """`navtiles serve` with the nav stages on; the small demo city uploaded and its map ready (nav may still run)."""
    _require(CHROMIUM.exists(), f"{CHROMIUM} is missing (apt-get install chromium)")
    _require((WEB / "dist" / "index.html").exists(), "web/dist is missing: run `npm run build` in web/")
    _require((WEB / "node_modules" / "playwright-core").exists(), "web/node_modules is missing: run `npm ci` in web/")
    from workers.democity import CityParams, generate_city
    from workers.io.writers import write_point_cloud

    tmp = tmp_path_factory.mktemp("navtiles-cells-e2e")
    city = generate_city(CityParams(**CITY))
    cloud = tmp / "city.las"
    write_point_cloud(cloud, city.xyz, city.rgb)
    exe = _navtiles()
    port = _free_port()
    key = f"nt_cells_e2e_{secrets.token_hex(16)}"
    data_dir = tmp / "data"
    env = {**os.environ, "NAVTILES_NAV": "true", "NAVTILES_NAV_PARAMS": json.dumps(NAV_PARAMS),
           "NAVTILES_BOOTSTRAP_KEY": key, "NAVTILES_WORKERS": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [exe, "serve", "--host", "127.0.0.1", "--port", str(port), "--data-dir", str(data_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, env=env, cwd=ROOT,
    )
    server = Server(proc=proc, port=port)
    threading.Thread(target=_pump, args=(server,), daemon=True).start()
    base = f"http://127.0.0.1:{port}"
    headers = {"Authorization": f"Bearer {key}"}
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"navtiles serve exited with {proc.returncode}:\n{server.log_tail()}")
            try:
                if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"the server did not answer within 60 s:\n{server.log_tail()}")
            time.sleep(0.2)
        with cloud.open("rb") as f:
            r = httpx.post(f"{base}/api/maps", headers=headers, timeout=60,
                           files={"file": (cloud.name, f, "application/octet-stream")},
                           data={"name": "demo city 100 x 80 m (seed 5)", "units": "m"})
        assert r.status_code == 202, f"uploading the city: {r.status_code} {r.text[:300]}"
        map_id = r.json()["map_id"]
        deadline = time.monotonic() + 120
        while True:
            m = httpx.get(f"{base}/api/maps/{map_id}", headers=headers, timeout=10).json()
            if m["state"] == "ready":
                break
            if m["state"] == "failed" or time.monotonic() > deadline:
                pytest.fail(f"map {map_id} did not become ready: {m.get('job')}\n{server.log_tail()}")
            time.sleep(0.25)
        yield CellsServer(server=server, key=key, map_id=map_id, data_dir=data_dir)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _run_cells_e2e(cs: CellsServer, scenario: str = "cells",
                   timeout_s: float = E2E_TIMEOUT_S) -> tuple[dict, dict[str, dict], str]:
    """Run an e2e.mjs scenario against the map; (summary, steps by name, log context) once it passed."""
    summary, steps, context = run_e2e(cs.server, f"{cs.base}/?token={cs.key}",
                                      ["--scenario", scenario, "--map-id", cs.map_id, "--map-timeout-s", str(NAV_TIMEOUT_S),
                                       *VIEW], scenario, timeout_s)
    assert summary["pageErrors"] == [] and summary["consoleErrors"] == [], context
    return summary, steps, context


def _pairs(cells: list[dict], kind: str | None = None) -> int:
    shown = {c["id"] for c in cells if kind is None or c["kind"] == kind}
    return len({(min(c["id"], n), max(c["id"], n)) for c in cells if c["id"] in shown
                for n in c["neighbors"] if n in shown and n != c["id"]})


def _fine_meshes(cs: CellsServer) -> tuple[dict[int, np.ndarray], list[np.ndarray]]:
    """Every named feature's fine mesh from the tile GLBs as (F, 3, 3) triangles in face order (planes,
    and non-planar pieces when the tiles name them ``-1 - i``), and the meshes of unnamed pieces (``-1``)."""
    from tiles.meshes import decode_meshes

    uris: list[str] = []

    def walk(tile: dict) -> None:
        if "content" in tile:
            uris.append(tile["content"]["uri"])
        for child in tile.get("children", []):
            walk(child)

    walk(cs.get(f"/tiles/{cs.map_id}/tileset.json")["root"])
    named: dict[int, np.ndarray] = {}
    residual: list[np.ndarray] = []
    for uri in (u for u in uris if u.startswith("mesh/fine/")):
        for extras, v, f in decode_meshes(cs.get_bytes(f"/tiles/{cs.map_id}/{uri}")):
            assert extras.get("lod") == "fine", (uri, extras)
            residual.append(v[f])
            feature = extras["feature"]
            if feature >= 0 or feature < -1:
                assert feature not in named, f"feature {feature} has two fine meshes"
                named[feature] = residual.pop()
    if named and min(named) < -1:  # the tiles name their pieces: the -1 meshes are piece 0
        assert len(residual) <= 1, "two fine meshes claim piece 0"
        if residual:
            named[-1] = residual.pop()
    return named, residual


def test_cells_core_units() -> None:
    """Neighbour pairs, box wireframes, ray picking, locating, LOD counts, the PVS colour map and plan."""
    run_core_tests("cells.test.mjs", 20)


@pytest.mark.browser
@pytest.mark.slow
def test_cells_boxes_graph_pick_and_pvs_heatmap(cells_server: CellsServer) -> None:
    cs = cells_server
    t0 = time.monotonic()
    _, steps, context = _run_cells_e2e(cs)
    expected = ["nav job in the list", "cells drawn", "cell picked", "rest hidden", "cell by id", "cell located", "cell cleared"]
    missing = [s for s in expected if s not in steps]
    assert not missing, f"e2e steps missing: {missing}{context}"
    m = cs.get(f"/api/maps/{cs.map_id}")
    cells = cs.get(f"/api/maps/{cs.map_id}/cells")["cells"]
    by_id = {c["id"]: c for c in cells}
    assert m["cells"] == len(cells) > 100, m["cells"]
    assert m["job"]["kind"] == "build_nav" and m["job"]["state"] == "succeeded", m["job"]

    # 4. The nav job was shown in the list while it ran, with its stage and growing progress.
    nav = steps["nav job in the list"]
    assert nav["running"] > 0, f"the list never showed the build_nav job running: {nav}"
    assert all(s.startswith("navigation · ") for s in nav["stages"]), nav
    assert nav["progress"] == sorted(nav["progress"]) and len(nav["progress"]) >= 2, nav
    assert any(r and r.startswith("building") for r in nav["cellsRows"]), nav
    assert nav["succeeded"].startswith("navigation · succeeded"), nav

    # 1-2. Boxes per kind and neighbour segments equal the API's cells and undirected pairs.
    d = steps["cells drawn"]
    kinds = {k: sum(c["kind"] == k for c in cells) for k in ("ground", "aerial")}
    assert d["cells"] == len(cells) and d["kinds"] == kinds, d
    drawn = d["drawn"]
    assert drawn["both"]["boxes"] == len(cells) and drawn["both"]["lines"] == 12 * len(cells)
    assert drawn["ground"]["boxes"] == kinds["ground"] and drawn["aerial"]["boxes"] == kinds["aerial"]
    assert drawn["ground"]["byKind"] == {"ground": kinds["ground"], "aerial": 0}
    assert drawn["graphBoth"]["segments"] == _pairs(cells) == d["pairs"]["both"]
    assert drawn["graphGround"]["segments"] == _pairs(cells, "ground")
    assert drawn["graphAerial"]["segments"] == _pairs(cells, "aerial")
    assert drawn["graphBoth"]["lines"] == 12 * len(cells) + _pairs(cells)

    # 3. The clicked cell: its PVS painted face by face on the planes' fine meshes.
    p = steps["cell picked"]
    cell = by_id[p["id"]]
    pvs = cs.get(f"/api/maps/{cs.map_id}/cells/{cell['id']}/pvs")
    lod = cs.get(f"/api/maps/{cs.map_id}/cells/{cell['id']}/lod")
    plane_faces = sum(f >= 0 for f in pvs["feature"])
    assert p["misses"] == [] and p["pvsFaces"] == cell["pvs_faces"] == len(pvs["feature"])
    named = p["painted"]["residualNamed"]
    assert p["planeFaces"] == plane_faces > 0, p
    assert p["painted"]["faces"] == p["placeable"] == (cell["pvs_faces"] if named else plane_faces), p
    assert p["painted"]["faces"] + p["painted"]["unnamedResidualFaces"] == cell["pvs_faces"], p
    assert p["painted"]["missing"] == 0 and p["painted"]["outOfRange"] == 0, p
    assert steps["rest hidden"]["triangles"] == p["placeable"], steps["rest hidden"]
    assert p["thresholds"] == lod["thresholds"] == [p["legend"]["fine"], p["legend"]["medium"]]
    assert p["lodCounts"] == {lev: sum(f["lod"] == lev for f in lod["features"]) for lev in ("fine", "medium", "coarse")}
    samples = p["samples"]
    assert len(samples) >= 5
    assert [s["l_max"] for s in samples] == sorted(s["l_max"] for s in samples)
    lum = [s["luminance"] for s in samples]
    assert lum == sorted(lum) and lum[-1] > lum[0], samples
    assert p["outside"] is None or p["outside"]["color"] == "50565e", p["outside"]
    a = steps["cell by id"]
    assert by_id[a["id"]]["kind"] == "aerial" and a["pvsFaces"] == by_id[a["id"]]["pvs_faces"]
    loc = steps["cell located"]
    assert cs.get(f"/api/maps/{cs.map_id}/cells/locate?x={loc['point'][0]}&y={loc['point'][1]}&z={loc['point'][2]}")["cell_id"] == loc["id"]
    assert steps["cell cleared"]["lodMode"] == "auto"

    # What the viewer relies on: the PVS route's (feature, face) of the picked cell name, in the tile
    # GLBs' fine meshes, exactly the triangles of the cell's PVS. Non-planar pieces that the tiles
    # mark all feature -1 cannot be placed (the viewer counts their faces as unnamed).
    from workers.navmap import load_nav

    fine, residual = _fine_meshes(cs)
    nav = load_nav(cs.data_dir / "maps" / cs.map_id)
    feature = np.asarray(nav.feature)
    tri = np.asarray(nav.tri, dtype=np.float64)
    for fid, mesh in fine.items():
        own = tri[feature == fid]
        assert own.shape == mesh.shape, f"feature {fid}: {len(mesh)} fine faces in the tiles, {len(own)} in the nav triangles"
        assert np.abs(own - mesh).max() < 1e-3, f"feature {fid}: the tiles' fine faces are not in the nav triangles' order"
    pieces = len(set(feature[feature < 0].tolist()))
    assert len(residual) + sum(f < 0 for f in fine) == pieces, "one fine mesh per non-planar piece"
    assert named == (pieces == 1 or any(f < -1 for f in fine)), (named, len(residual), pieces)
    if pieces == 1 and residual:  # a single piece is piece 0 whatever the tiles call it
        fine[-1] = residual.pop()
    ids = np.asarray(nav.pvs(cell["id"]))
    placed = np.isin(feature[ids], list(fine))
    want = tri[ids[placed]]
    got = np.array([fine[f][j] for f, j in zip(pvs["feature"], pvs["face"], strict=True) if f in fine])
    assert got.shape == want.shape and np.abs(got - want).max() < 1e-3, "the PVS faces name other triangles in the tiles"

    for name in ("cells.png", "cells-canvas.png", "cells-pvs.png", "cells-pvs-canvas.png", "cells-pvs-hidden.png", "cells-pvs-aerial.png"):
        path = ARTIFACTS / name
        assert path.exists() and path.stat().st_size > 1000, f"screenshot {path} is missing or empty"
    assert time.monotonic() - t0 < E2E_TIMEOUT_S
