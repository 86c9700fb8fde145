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
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import NAV_PARAMS, Server, assert_page_clean, assert_screenshots, run_core_tests, run_e2e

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
        return self.server.base

    def get(self, path: str) -> dict:
        return self.server.get(path)

    def get_bytes(self, path: str) -> bytes:
        return self.server.get_bytes(path)


@pytest.fixture(scope="module")
def cells_server(navtiles_server: Callable[..., Server], tmp_path_factory: pytest.TempPathFactory) -> CellsServer:
    """`navtiles serve` with the nav stages on; the small demo city uploaded and its map ready (nav may still run)."""
    from workers.democity import CityParams, generate_city
    from workers.io.writers import write_point_cloud

    server = navtiles_server("cells", health_timeout_s=60, env={
        "NAVTILES_NAV": "true", "NAVTILES_NAV_PARAMS": json.dumps(NAV_PARAMS), "NAVTILES_WORKERS": "1"})
    cloud = tmp_path_factory.mktemp("navtiles-cells-city") / "city.las"
    city = generate_city(CityParams(**CITY))
    write_point_cloud(cloud, city.xyz, city.rgb)
    map_id = server.upload(cloud, "demo city 100 x 80 m (seed 5)")
    server.wait_ready(map_id, 120)
    assert server.key is not None and server.data_dir is not None
    return CellsServer(server=server, key=server.key, map_id=map_id, data_dir=server.data_dir)


def _run_cells_e2e(cs: CellsServer, scenario: str = "cells",
                   timeout_s: float = E2E_TIMEOUT_S) -> tuple[dict, dict[str, dict], str]:
    """Run an e2e.mjs scenario against the map; (summary, steps by name, log context) once it passed."""
    summary, steps, context = run_e2e(cs.server, f"{cs.base}/?token={cs.key}",
                                      ["--scenario", scenario, "--map-id", cs.map_id, "--map-timeout-s", str(NAV_TIMEOUT_S),
                                       *VIEW], scenario, timeout_s)
    assert_page_clean(summary, context)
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

    assert_screenshots("cells.png", "cells-canvas.png", "cells-pvs.png", "cells-pvs-canvas.png", "cells-pvs-hidden.png",
                       "cells-pvs-aerial.png")
    assert time.monotonic() - t0 < E2E_TIMEOUT_S
