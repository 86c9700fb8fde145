"""``navtiles inspect``: the viser scene of a built map, driven through its GUI handles without a browser."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from schemas.errors import InputError
from server.cli import main
from server.cli.inspector import (
    DIM_COLOR,
    KIND_COLORS,
    L_BINS,
    LEVEL_COLORS,
    MAX_POINTS,
    SELECTED_COLOR,
    Inspector,
    feature_color,
    l_bins,
    resolve_map_dir,
    serve,
    subsample,
)
from workers.democity import CityParams, generate_city
from workers.executor import default_executor
from workers.ingest import Limits, prepare_cloud
from workers.io import read_point_cloud
from workers.io.writers import write_point_cloud
from workers.lod import LEVELS, LodParams, l_max, quantize
from workers.navmap import NavParams, build_nav, load_nav, save_nav
from workers.pipeline import BuildParams, build_map, load_cloud, load_meshes, save_cloud, triangles_of

NAVTILES = str(Path(sys.executable).parent / "navtiles")
MAP_ID = "map_0123456789abcdef"
# small enough to build in seconds, with both cell kinds: a 5 m ground band holds a 2 m voxel above the
# clearance; a 24 m ceiling and coarse PVS sampling keep the cell count and the rays down
NAV_PARAMS = {"cells": {"voxel_m": 2.0, "clearance_m": 1.0, "ground_height_m": 5.0, "ceiling_m": 24.0,
                        "max_aerial_cell_m": [12.0, 12.0, 12.0]},
              "pvs": {"uniform_rays": 256, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 1,
                      "coherence_passes": 0, "sample_edge_m": 16.0}}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """A 100 m x 80 m demo city built as `navtiles build` does: its cloud, planes, meshes and tiles, then
    the navigation stages' cells, PVS and LOD in ``nav/`` (the cell content GLBs of ``navtiles/``, which
    the inspector does not read, are left out to keep the fixture fast)."""
    tmp = tmp_path_factory.mktemp("inspect")
    city = generate_city(CityParams(seed=5, points=100_000, size_m=(100.0, 80.0)))
    path = tmp / "city.laz"
    write_point_cloud(path, city.xyz, city.rgb)
    out = tmp / "map"
    save_cloud(prepare_cloud(read_point_cloud(path, max_points=Limits().max_points), None), out)
    params = BuildParams(sigma_m=city.truth["sigma_m"], nav_params=NavParams.from_json(NAV_PARAMS))
    build_map(out, params=params)
    xyz, _rgb, _meta = load_cloud(out)
    tri, feature = triangles_of(load_meshes(out)["fine"])
    with default_executor(params.processes) as ex:
        save_nav(build_nav(tri, feature, np.asarray(xyz), params.nav_params, ex), out)
    return out


@pytest.fixture(scope="module")
def doc(built) -> dict:
    return json.loads((built / "nav" / "cells.json").read_text())


@pytest.fixture
def insp(built) -> Iterator[Inspector]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield Inspector(built, server)
    finally:
        server.stop()


def _tri_set(tri: np.ndarray) -> np.ndarray:
    """Triangles (T, 3, 3) as sorted rows of 9 coordinates (order-free comparison)."""
    rows = np.asarray(tri, np.float32).reshape(-1, 9)
    return rows[np.lexsort(rows.T[::-1])]


def _colour(h) -> tuple[int, int, int]:
    return tuple(int(v) for v in h.color)


def test_scene_holds_every_layer(insp, built, doc):
    cells = doc["cells"]
    assert len(cells) >= 100 and {c["kind"] for c in cells} == {"ground", "aerial"}
    # one wireframe box per cell, where the cell is, coloured by kind (except the highlighted ones)
    assert sorted(insp.cell_boxes) == [c["id"] for c in cells]
    lit = set().union(*insp.highlighted().values())
    for c in cells:
        box = insp.cell_boxes[c["id"]]
        lo, hi = np.array(c["min"]), np.array(c["max"])
        assert box.visible and box.points.shape == (12, 2, 3)
        np.testing.assert_allclose(box.points.reshape(-1, 3).min(0), lo, atol=1e-4)
        np.testing.assert_allclose(box.points.reshape(-1, 3).max(0), hi, atol=1e-4)
        step = np.abs(box.points[:, 1] - box.points[:, 0])  # each edge runs along one axis, the box's size
        axis = np.argmax(step, axis=1)
        assert np.bincount(axis, minlength=3).tolist() == [4, 4, 4]
        np.testing.assert_allclose(step[np.arange(12), axis], (hi - lo)[axis], atol=1e-4)
        assert (box.colors == box.colors[0, 0]).all()
        if c["id"] not in lit:
            assert insp.box_color(c["id"]) == KIND_COLORS[c["kind"]]
    # the neighbour graph: one segment per neighbour pair, between the two centres
    pairs = sorted({(c["id"], j) for c in cells for j in c["neighbors"] if j > c["id"]})
    centre = {c["id"]: 0.5 * (np.array(c["min"]) + np.array(c["max"])) for c in cells}
    want = np.array([[centre[i], centre[j]] for i, j in pairs])
    np.testing.assert_allclose(insp.graph_node.points, want, atol=1e-4)
    # the cloud: every point (100 k <= 500 k), in its own colours
    xyz, rgb, _meta = load_cloud(built)
    assert insp.cloud_node.points.shape == (min(len(xyz), MAX_POINTS), 3)
    np.testing.assert_array_equal(insp.cloud_node.colors, np.asarray(rgb))
    # meshes: per LOD one node per feature holding that LOD, with its faces, coloured by feature
    with np.load(built / "meshes" / "meshes.npz") as z:
        for lod in LEVELS:
            insp.set_layer("meshes", True)
            insp.gui_lod.value = lod
            feats = z[f"{lod}_feature"]
            foff = z[f"{lod}_foff"]
            nodes = insp.mesh_nodes[lod]
            assert len(feats) > 0 and sorted(nodes) == sorted(int(f) for f in feats)
            for i, f in enumerate(feats):
                h = nodes[int(f)]
                assert len(h.faces) == foff[i + 1] - foff[i] and h.visible
                assert _colour(h) == feature_color(int(f))
            others = [h for lo, ns in insp.mesh_nodes.items() if lo != lod for h in ns.values()]
            assert not any(h.visible for h in others)


def test_cloud_is_subsampled_to_the_budget(built):
    xyz, rgb, _meta = load_cloud(built)
    idx = subsample(len(xyz), 1234)
    assert len(idx) == 1234 and len(np.unique(idx)) == 1234 and (np.diff(idx) > 0).all()
    np.testing.assert_array_equal(subsample(len(xyz), 1234), idx)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        small = Inspector(built, server, max_points=1234)
        np.testing.assert_array_equal(small.cloud_node.points, np.asarray(xyz[idx], np.float32))
        np.testing.assert_array_equal(small.cloud_node.colors, np.asarray(rgb[idx]))
    finally:
        server.stop()


def test_selected_cell_shows_its_pvs_coloured_by_l(insp, built, doc):
    nav = load_nav(built)
    lod_params = LodParams(**nav.params["lod"])
    sizes = [c["pvs_faces"] for c in doc["cells"]]
    for cell in (0, int(np.argmax(sizes)), len(sizes) - 1):
        insp.gui_cell.value = cell
        assert insp.selected == cell
        shown = insp.pvs_shown()
        assert len(shown) == sizes[cell] > 0
        pvs = nav.pvs(cell)
        np.testing.assert_array_equal(_tri_set(shown), _tri_set(nav.tri[pvs]))
        # the rest of the fine triangles, dimmed
        assert len(insp.rest_node.faces) == len(nav.tri) - sizes[cell]
        assert insp.rest_node.visible and insp.rest_node.opacity is not None and insp.rest_node.opacity < 1
        # each bin mesh holds exactly the triangles whose L over the cell falls in its bin
        c = nav.cells[cell]
        lv = l_max(nav.tri[pvs], c.min, c.max, lod_params)
        want = np.bincount(l_bins(lv, 1.0 / lod_params.d_min_m), minlength=L_BINS)
        got = np.zeros(L_BINS, np.int64)
        for h in insp.pvs_nodes:
            got[int(h.name.rsplit("/", 1)[1])] = len(h.faces)
        np.testing.assert_array_equal(got, want)
        assert len({_colour(h) for h in insp.pvs_nodes}) == len(insp.pvs_nodes)
    insp.gui_outside.value = "hidden"
    assert not insp.rest_node.visible and all(h.visible for h in insp.pvs_nodes)
    insp.gui_layers["pvs"].value = False
    assert not any(h.visible for h in insp.pvs_nodes)


def test_cell_selection_updates_highlight_and_panel(insp, doc):
    cells = doc["cells"]
    cell = next(c for c in cells if len(c["neighbors"]) >= 3 and c["id"] > 0)
    insp.gui_cell.value = cell["id"]
    lit = insp.highlighted()
    assert lit == {"selected": {cell["id"]}, "neighbors": set(cell["neighbors"])}
    np.testing.assert_allclose(insp.box_node.position, 0.5 * (np.array(cell["min"]) + np.array(cell["max"])),
                               atol=1e-5)
    text = insp.info.content
    assert f"**cell {cell['id']}** · kind {cell['kind']}" in text
    assert f"neighbours ({len(cell['neighbors'])}): " + ", ".join(map(str, cell["neighbors"])) in text
    assert f"PVS: {cell['pvs_faces']} triangles" in text
    assert "min (" + ", ".join(f"{v:.2f}" for v in cell["min"]) + ")" in text
    # the previous selection went back to its kind's colour
    insp.gui_cell.value = 0
    assert insp.highlighted() == {"selected": {0}, "neighbors": set(cells[0]["neighbors"])}
    assert insp.box_color(cell["id"]) == KIND_COLORS[cell["kind"]] or cell["id"] in cells[0]["neighbors"]
    # next / prev, then next over the shown kind only
    insp.gui_next.value = True
    assert insp.selected == 1 and "**cell 1**" in insp.info.content
    insp.gui_prev.value = True
    insp.gui_prev.value = True
    assert insp.selected == len(cells) - 1
    kinds = [c["kind"] for c in cells]
    insp.gui_cell.value = 0
    insp.gui_kinds[kinds[0]].value = False
    insp.gui_next.value = True
    assert insp.selected == kinds.index(next(k for k in kinds if k != kinds[0]))


def test_locate_selects_the_cell_holding_a_point(insp, doc):
    cells = doc["cells"]
    c = cells[len(cells) // 2]
    insp.gui_point.value = tuple(0.5 * (np.array(c["min"]) + np.array(c["max"])))
    insp.gui_locate.value = True
    assert insp.selected == c["id"] and f"is in cell {c['id']}" in insp.info.content
    lo = np.array([x["min"] for x in cells])
    far = lo.min(0) - 50.0
    got = insp.locate(far)
    gap = np.linalg.norm(np.maximum(lo - far, 0.0), axis=1)
    assert got == int(np.argmin(gap)) == insp.selected and "is in no cell" in insp.info.content


def test_kind_filter_hides_exactly_that_kind(insp, doc):
    cells = doc["cells"]
    for kind in ("ground", "aerial"):
        insp.gui_kinds[kind].value = False
        hidden = {i for i, b in insp.cell_boxes.items() if not b.visible}
        assert hidden == {c["id"] for c in cells if c["kind"] == kind} != set()
        kept = {c["id"] for c in cells if c["kind"] != kind}
        pairs = {(c["id"], j) for c in cells for j in c["neighbors"] if j > c["id"] and c["id"] in kept and j in kept}
        assert len(insp.graph_node.points) == len(pairs)
        insp.gui_kinds[kind].value = True
        assert all(b.visible for b in insp.cell_boxes.values())
    insp.gui_layers["cells"].value = False
    assert not any(b.visible for b in insp.cell_boxes.values()) and len(insp.graph_node.points) == 0


def test_threshold_sliders_recolour_features_by_lod(insp, built, doc):
    nav = load_nav(built)
    cell = int(np.argmax([c["pvs_faces"] for c in doc["cells"]]))
    insp.gui_cell.value = cell
    insp.set_layer("meshes", True)
    insp.set_lod("medium")
    feats, lv, stored = nav.lod(cell)
    # at the map's own thresholds the counts are the stored LODs
    assert insp.level_counts() == {name: int((stored == i).sum()) for i, name in enumerate(LEVELS)}
    assert insp.color_mode == "feature"
    seen_counts = set()
    for fine, medium in ((0.1, 0.025), (0.05, 0.01), (0.4, 0.2), (0.02, 0.02)):
        insp.gui_fine_l.value = 0.5
        insp.gui_medium_l.value = medium
        insp.gui_fine_l.value = fine
        assert insp.thresholds == (fine, medium) and insp.color_mode == "LOD in cell"
        levels = quantize(lv, (fine, medium))
        counts = {name: int((levels == i).sum()) for i, name in enumerate(LEVELS)}
        assert insp.level_counts() == counts and sum(counts.values()) == len(feats)
        seen_counts.add(tuple(counts.values()))
        nodes = insp.mesh_nodes["medium"]
        for i, name in enumerate(LEVELS):
            with_mesh = {int(f) for f in feats[levels == i] if int(f) in nodes}
            assert {f for f, h in nodes.items() if _colour(h) == LEVEL_COLORS[name]} == with_mesh
        unseen = set(nodes) - {int(f) for f in feats}
        assert all(_colour(nodes[f]) == DIM_COLOR and nodes[f].opacity < 1 for f in unseen)
        assert " · ".join(f"{k} {v}" for k, v in counts.items()) in insp.info.content
    assert len(seen_counts) >= 3
    # medium may not exceed fine: the other slider follows the one moved
    insp.gui_medium_l.value = 0.3
    assert insp.thresholds == (0.3, 0.3)
    insp.gui_fine_l.value = 0.05
    assert insp.thresholds == (0.05, 0.05)
    insp.set_thresholds(0.2, 0.1)
    assert insp.thresholds == (0.2, 0.1) and (insp.gui_fine_l.value, insp.gui_medium_l.value) == (0.2, 0.1)
    levels = quantize(lv, (0.2, 0.1))
    assert insp.level_counts() == {name: int((levels == i).sum()) for i, name in enumerate(LEVELS)}
    with pytest.raises(InputError):
        insp.set_thresholds(0.1, 0.2)
    insp.gui_color.value = "feature"
    assert all(_colour(h) == feature_color(f) for f, h in insp.mesh_nodes["medium"].items())


def test_layer_toggles(insp):
    insp.gui_layers["cloud"].value = False
    assert not insp.cloud_node.visible
    insp.gui_layers["graph"].value = True
    assert insp.graph_node.visible
    insp.gui_layers["selected"].value = False
    assert not insp.box_node.visible
    insp.gui_layers["selected"].value = True
    assert insp.box_node.visible and _colour(insp.box_node) == SELECTED_COLOR


def test_cli_errors_exit_2_with_what_to_do(tmp_path, built, capsys):
    assert main(["inspect", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "map_not_found" in err and "nowhere" in err and "navtiles build" in err
    (tmp_path / "empty").mkdir()
    assert main(["inspect", str(tmp_path / "empty")]) == 2
    assert "not_a_map" in capsys.readouterr().err
    no_nav = tmp_path / "no_nav"
    shutil.copytree(built, no_nav, ignore=shutil.ignore_patterns("nav", "tiles"))
    assert main(["inspect", str(no_nav)]) == 2
    err = capsys.readouterr().err
    assert "cells_not_built" in err and "has no navigation cells" in err and "without --no-cells" in err
    # a map id under --data-dir
    (tmp_path / "data" / "maps").mkdir(parents=True)
    maps = tmp_path / "data" / "maps"
    (maps / MAP_ID).symlink_to(built, target_is_directory=True)
    assert resolve_map_dir(MAP_ID, maps) == maps / MAP_ID
    assert main(["inspect", "map_fedcba9876543210", "--data-dir", str(tmp_path / "data")]) == 2
    assert "map_not_found" in capsys.readouterr().err


def test_cli_serves_until_ctrl_c(tmp_path, built):
    (tmp_path / "data" / "maps").mkdir(parents=True)
    (tmp_path / "data" / "maps" / MAP_ID).symlink_to(built, target_is_directory=True)
    proc = subprocess.Popen([NAVTILES, "inspect", MAP_ID, "--data-dir", str(tmp_path / "data"), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        t0 = time.monotonic()
        while url is None and time.monotonic() - t0 < 60:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("navtiles inspect:"):
                url = line.split(" at ")[1].split()[0]
        assert url is not None and url.startswith("http://127.0.0.1:"), proc.stderr.read() if proc.poll() else url
        assert f"({len(load_nav(built).cells)} cells)" in line
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_serve_stops_on_sigterm(built):
    lines: list[str] = []
    saved = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    timer = threading.Timer(0.2, lambda: os.kill(os.getpid(), signal.SIGTERM))

    def announce(line: str) -> None:  # serving: send the signal
        lines.append(line)
        timer.start()

    try:
        assert serve(built, "127.0.0.1", 0, announce=announce) == 0
    finally:
        timer.cancel()
        signal.signal(signal.SIGTERM, saved[0])
        signal.signal(signal.SIGINT, saved[1])
    assert len(lines) == 1 and lines[0].startswith(f"navtiles inspect: {built} (")
