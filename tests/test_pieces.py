"""Features cut into pieces at a fixed grid (tiles/pieces.py) and a map whose cell content holds pieces."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from schemas.errors import InputError
from server.app import create_app
from server.settings import Settings
from tests.conftest import BOOTSTRAP, FAST_NAV_PARAMS, build_city_map
from tiles.cells import SetEncoder, load_cell_content
from tiles.compress import gzip_bytes
from tiles.meshes import decode_meshes
from tiles.pieces import (
    PIECE_BASE,
    cut_mesh,
    cut_store,
    cut_triangles,
    is_piece,
    piece_extras,
    piece_id,
    plane_of,
    square_of,
)
from tiles.validate import validate_glb
from workers.navmap import NavParams

SIZE = 10.0


def _area2(tri: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def _normal(tri: np.ndarray) -> np.ndarray:
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_piece_ids_round_trip_and_stay_exact_in_javascript():
    rng = np.random.default_rng(3)
    plane = rng.integers(0, PIECE_BASE, 1000)
    i, j = rng.integers(-8192, 8192, 1000), rng.integers(-8192, 8192, 1000)
    ids = piece_id(plane, i, j)
    assert (ids >= PIECE_BASE).all() and (ids < 2**53).all() and is_piece(ids).all()
    assert np.array_equal(plane_of(ids), plane) and all(np.array_equal(a, b) for a, b in zip(square_of(ids), (i, j), strict=True))
    assert np.array_equal(plane_of(np.array([0, 5, -1, -7])), [0, 5, -1, -7]) and not is_piece(PIECE_BASE - 1)
    assert len(set(ids.tolist())) == len(set(zip(plane.tolist(), i.tolist(), j.tolist(), strict=True)))
    assert piece_extras(5) == {} and piece_extras(int(piece_id(5, -2, 3))) == {"plane": 5, "piece": [-2, 3]}
    with pytest.raises(InputError) as e:
        piece_id(1, 8192, 0)
    assert e.value.code == "invalid_nav_params"
    for bad in (0.5, -1.0, float("nan"), "25", True):
        with pytest.raises(InputError):
            NavParams.from_json({"content": {"piece_m": bad}})
    assert NavParams.from_json({"content": {"piece_m": 25}}).content.piece_m == 25


def test_cut_triangles_keep_the_surface_and_its_orientation_and_each_part_is_in_one_square():
    rng = np.random.default_rng(11)
    for _ in range(20):
        tri = rng.uniform(-35, 35, (40, 3, 3))
        tri[rng.random(40) < 0.3, :, 2] = 0.0  # some horizontal, some vertical or tilted
        parts, src = cut_triangles(tri, SIZE)
        area = np.bincount(src, _area2(parts), minlength=len(tri))
        assert np.allclose(area, _area2(tri), rtol=1e-9, atol=1e-9)
        # same plane, same side: every part's normal is its source's
        assert np.allclose(_normal(parts), _normal(tri)[src], atol=1e-6)
        # within one grid square (up to rounding on the lines)
        sq = np.floor(parts.mean(axis=1)[:, :2] / SIZE)
        lo, hi = parts[:, :, :2].min(axis=1), parts[:, :, :2].max(axis=1)
        assert (lo >= sq * SIZE - 1e-9).all() and (hi <= (sq + 1) * SIZE + 1e-9).all()
        # every corner of a part lies on its source triangle's plane
        n = _normal(tri)[src]
        d = np.einsum("tkc,tc->tk", parts - tri[src][:, :1], n)
        assert np.abs(d).max() < 1e-9


def _grid_mesh(nx: int, ny: int, step: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """A jittered triangulated grid in z = 0.5 x (a tilted roof), counter-clockwise from above."""
    xs, ys = np.meshgrid(np.arange(nx + 1) * step, np.arange(ny + 1) * step, indexing="ij")
    v = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    inner = (xs.ravel() > 0) & (xs.ravel() < nx * step) & (ys.ravel() > 0) & (ys.ravel() < ny * step)
    v[inner, :2] += rng.uniform(-0.3, 0.3, (inner.sum(), 2)) * step
    v[:, 2] = 0.5 * v[:, 0]
    idx = lambda a, b: a * (ny + 1) + b  # noqa: E731
    faces = []
    for a in range(nx):
        for b in range(ny):
            faces += [[idx(a, b), idx(a + 1, b), idx(a + 1, b + 1)], [idx(a, b), idx(a + 1, b + 1), idx(a, b + 1)]]
    return v, np.array(faces)


def _edges(tri: np.ndarray) -> dict[tuple, int]:
    out: dict[tuple, int] = {}
    for t in tri.astype(np.float32):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            e = tuple(sorted((tuple(t[a].tolist()), tuple(t[b].tolist()))))
            out[e] = out.get(e, 0) + 1
    return out


def test_the_pieces_of_a_mesh_meet_without_cracks():
    """Merged, the pieces of a conforming mesh are a conforming mesh: an interior edge is shared by two
    faces, and the edges used once are the original outline, just as long."""
    v, f = _grid_mesh(7, 5, 6.3, np.random.default_rng(2))
    pieces = cut_mesh(v, f, SIZE, plane=4)
    assert len(pieces) == 5 * 4 and all(is_piece(k) and plane_of(k) == 4 for k in pieces)
    tri = np.concatenate([pv[pf] for pv, pf in pieces.values()]).astype(np.float64)
    once = [e for e, n in _edges(tri).items() if n == 1]
    assert all(n <= 2 for n in _edges(tri).values())
    length = sum(np.linalg.norm(np.subtract(a, b)) for a, b in once)
    w, h = 7 * 6.3, 5 * 6.3
    outline = 2 * h + 2 * np.hypot(w, 0.5 * w)
    assert length == pytest.approx(outline, rel=1e-5)
    assert _area2(tri).sum() == pytest.approx(_area2(v[f]).sum(), rel=1e-6)


def test_cut_store_cuts_only_wide_planes_and_fills_a_level_a_piece_lacks():
    rng = np.random.default_rng(5)
    big_v, big_f = _grid_mesh(6, 2, 6.0, rng)  # 36 m x 12 m
    small_v, small_f = _grid_mesh(1, 1, 4.0, rng)
    coarse = (np.array([[0, 0, 0], [36, 0, 18], [36, 12, 18], [0, 12, 0]], np.float32)[[0, 1, 2, 0, 2, 3]], np.arange(6).reshape(2, 3))
    res_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    res_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    meshes = {"fine": {3: (big_v, big_f), 8: (small_v, small_f), -1: (res_v, res_f)},
              "medium": {3: (big_v, big_f), 8: (small_v, small_f), -1: (res_v, res_f)},
              "coarse": {3: coarse, 8: (small_v, small_f), -1: (res_v, res_f)}}
    sources: dict = {}
    store = cut_store(meshes, SIZE, sources)
    for lod in ("fine", "medium", "coarse"):
        assert store[lod][8] is meshes[lod][8] and store[lod][-1] is meshes[lod][-1]
        assert 3 not in store[lod] and list(store[lod]) == sorted(store[lod])
        pieces = [k for k in store[lod] if is_piece(k)]
        assert sorted(pieces) == sorted(sources) and len(pieces) == 4 * 2  # 4 x 2 squares of 10 m
    # each fine piece's faces come from faces of the plane's fine mesh that reach its square
    for k, src in sources.items():
        i, j = square_of(k)
        t = big_v[big_f[src]]
        assert (t[:, :, 0].max(axis=1) >= i * SIZE).all() and (t[:, :, 0].min(axis=1) <= (i + 1) * SIZE).all()
        assert (t[:, :, 1].max(axis=1) >= j * SIZE).all() and (t[:, :, 1].min(axis=1) <= (j + 1) * SIZE).all()
    assert cut_store(meshes, 0.0)["fine"] == meshes["fine"]
    with pytest.raises(InputError) as e:  # a plane id a piece id could be mistaken for
        cut_store({"fine": {PIECE_BASE: (big_v, big_f)}}, SIZE)
    assert e.value.code == "invalid_nav_params"


# ----------------------------------------------------------------------------- a map with pieces

PIECE_M, RANGE_M = 20.0, 25.0
GUARD_M = 0.25  # PvsParams.guard_m: the range is measured from the cell enlarged by it
PIECED_NAV = {"cells": FAST_NAV_PARAMS["cells"], "pvs": {**FAST_NAV_PARAMS["pvs"], "range_m": RANGE_M},
              "content": {"piece_m": PIECE_M}}
H = {"Authorization": f"Bearer {BOOTSTRAP}"}


@pytest.fixture(scope="module")
def pieced(tmp_path_factory):
    """The seeded 100 m x 80 m demo city built through the API with 20 m pieces and a 25 m range."""
    tmp = tmp_path_factory.mktemp("pieced")
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=PIECED_NAV)
    with TestClient(create_app(settings)) as c:
        m = build_city_map(c, tmp)
        yield c, m, settings.data_dir / "maps" / m["id"]


def _box_gap(lo: np.ndarray, hi: np.ndarray, qlo: np.ndarray, qhi: np.ndarray) -> float:
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(qlo - hi, lo - qhi))))


def test_a_pieced_maps_cells_hold_exactly_the_pieces_they_see(pieced):
    from workers.celltiles import load_content_meshes
    from workers.navmap import load_nav
    from workers.pipeline import load_meshes

    _c, _m, map_dir = pieced
    nav = load_nav(map_dir)
    store, meshes = load_content_meshes(map_dir), load_meshes(map_dir)
    assert nav.item is not None and nav.face is not None
    assert np.array_equal(plane_of(nav.item), nav.feature)
    ground = max((f for f in meshes["fine"] if f >= 0), key=lambda f: np.ptp(meshes["fine"][f][0][:, :2], axis=0).prod())
    ground_pieces = {k for k in store["fine"] if is_piece(k) and plane_of(k) == ground}
    assert len(ground_pieces) >= 20  # 100 m x 80 m in 20 m squares
    lacks_ground = 0
    for c in nav.cells:
        f, _lm, _lev = nav.lod(c.id)
        assert np.array_equal(f, np.unique(nav.item[nav.pvs(c.id)]))  # the set is the pieces of its PVS
        pieces = f[is_piece(f)]
        i, j = square_of(pieces)
        for a, b, fid in zip(i.tolist(), j.tolist(), pieces.tolist(), strict=True):
            v = store["fine"][fid][0]  # a piece in the set comes within the range of the guarded cell
            assert _box_gap(c.min - GUARD_M, c.max + GUARD_M, v.min(axis=0), v.max(axis=0)) <= RANGE_M + 1e-3
            assert (v[:, 0] >= a * PIECE_M - 1e-3).all() and (v[:, 0] <= (a + 1) * PIECE_M + 1e-3).all()
            assert (v[:, 1] >= b * PIECE_M - 1e-3).all() and (v[:, 1] <= (b + 1) * PIECE_M + 1e-3).all()
        lacks_ground += not ground_pieces <= set(f.tolist())
    assert lacks_ground > len(nav.cells) / 2  # most cells hold only the ground they can see


def test_a_pieced_maps_cell_glbs_name_their_pieces_and_are_valid(pieced, tmp_path):
    from workers.navmap import load_nav

    client, m, map_dir = pieced
    nav = load_nav(map_dir)
    index = load_cell_content(map_dir / "navtiles")
    rng = np.random.default_rng(0)
    cells = sorted(rng.choice(len(nav.cells), 6, replace=False).tolist())
    paths = []
    for cid in cells:
        r = client.get(f"/tiles/{m['id']}/cells/{cid}.glb", headers={**H, "Accept-Encoding": "gzip"})
        assert r.status_code == 200
        data = r.content
        assert data == index.read(index.cells[cid])
        p = tmp_path / f"c{cid}.glb"
        p.write_bytes(data)
        paths.append(p)
        f, _lm, _lev = nav.lod(cid)
        nodes = decode_meshes(data)
        assert [e["feature"] for e, _v, _f in nodes] == sorted(f.tolist())
        for extras, xyz, _faces in nodes:
            fid = extras["feature"]
            if fid >= PIECE_BASE:
                i, j = square_of(fid)
                assert extras["plane"] == int(plane_of(fid)) and extras["piece"] == [int(i), int(j)]
                assert xyz[:, 0].min() >= i * PIECE_M - 0.01 and xyz[:, 0].max() <= (i + 1) * PIECE_M + 0.01
            else:
                assert "plane" not in extras and "piece" not in extras
    for path, report in validate_glb(paths).items():
        assert (report["errors"], report["warnings"]) == (0, 0), (path, report["messages"])
    lod = client.get(f"/api/maps/{m['id']}/cells/{cells[0]}/lod", headers=H).json()
    for row in lod["features"]:
        if row["feature"] >= PIECE_BASE:
            assert row["plane"] == int(plane_of(row["feature"])) and row["piece"] == list(map(int, square_of(row["feature"])))
        else:
            assert row.get("plane") is None and row.get("piece") is None
    assert any(row["feature"] >= PIECE_BASE for row in lod["features"])


def test_a_pieced_maps_pvs_names_the_tiles_faces(pieced):
    from workers.navmap import load_nav
    from workers.pipeline import load_meshes

    client, m, map_dir = pieced
    nav = load_nav(map_dir)
    fine = load_meshes(map_dir)["fine"]
    for cid in (0, len(nav.cells) // 2, len(nav.cells) - 1):
        body = client.get(f"/api/maps/{m['id']}/cells/{cid}/pvs", headers=H).json()
        pairs = list(zip(body["feature"], body["face"], strict=True))
        assert len(set(pairs)) == len(pairs)
        assert all(0 <= face < len(fine[f][1]) for f, face in pairs)
        ids = nav.pvs(cid)
        want = sorted({(int(a), int(b)) for a, b in zip(nav.feature[ids], nav.face[ids], strict=True)})
        assert sorted(pairs) == want


def test_a_pieced_maps_missing_items_and_stream_plan(pieced):
    from workers.navmap import load_nav
    from workers.pipeline import load_meshes

    client, m, map_dir = pieced
    nav = load_nav(map_dir)
    cid = int(np.argmax(np.diff(nav.lod_offsets)))
    cell = [e for e, _v, _f in decode_meshes(client.get(f"/tiles/{m['id']}/cells/{cid}.glb", headers=H).content)]
    held = [{"feature": e["feature"], "lod": e["lod"]} for e in cell[::2]]  # every other item, as the GLB names it
    assert any(is_piece(e["feature"]) for e in cell[::2]) and any(is_piece(e["feature"]) for e in cell[1::2])
    r = client.post(f"/api/maps/{m['id']}/cells/{cid}/missing", headers=H, json={"items": held})
    assert r.status_code == 200, r.text
    got = [(e["feature"], e["lod"]) for e, _v, _f in decode_meshes(r.content)]
    assert got == [(e["feature"], e["lod"]) for e in cell[1::2]]
    # the stream plan prices the whole map as one GLB of whole features, not of pieces
    lo = np.array([c.min for c in nav.cells])
    hi = np.array([c.max for c in nav.cells])
    a, b = (lo[0] + hi[0]) / 2, (lo[-1] + hi[-1]) / 2
    plan = client.post(f"/api/maps/{m['id']}/stream-plan", headers=H,
                       json={"path": [a.tolist(), b.tolist()], "speed_mps": 20}).json()
    index = load_cell_content(map_dir / "navtiles")
    meshes = load_meshes(map_dir)
    whole = SetEncoder(meshes, center=np.asarray(index.center), quantize=index.quantized)
    everything = np.array(sorted(meshes["fine"]), np.int64)
    assert plan["strategies"]["whole_map"] == len(gzip_bytes(whole.glb((everything, np.zeros(len(everything), np.uint8)))))
    assert plan["strategies"]["path_union"] <= plan["total_bytes"]


def test_a_pieces_decoded_vertices_are_its_stored_ones(pieced):
    """A piece's vertices as decoded from its GLB are its store vertices (to the quantization's step)."""
    from workers.celltiles import load_content_meshes
    from workers.navmap import load_nav

    _client, _m, map_dir = pieced
    nav, store = load_nav(map_dir), load_content_meshes(map_dir)
    index = load_cell_content(map_dir / "navtiles")
    nodes = decode_meshes(gzip.decompress(index.path(index.cells[0]).read_bytes()))
    f, _lm, lev = nav.lod(0)
    assert len(nodes) == len(f)
    for extras, xyz, _faces in nodes:
        if extras["feature"] >= PIECE_BASE and extras["lod"] == "fine":
            v = store["fine"][extras["feature"]][0]
            assert np.abs(np.sort(xyz, axis=0) - np.sort(v, axis=0)).max() < 0.01
    assert json.loads((map_dir / "nav" / "cells.json").read_text())["params"]["content"]["piece_m"] == PIECE_M
    assert Path(map_dir / "nav" / "pieces.npz").is_file()


# ----------------------------------------------------------------------------- a re-survey of a pieced map


@pytest.fixture(scope="module")
def updates(tmp_path_factory):
    """The map-update tests' city built whole and with 20 m pieces (and a 25 m range both times), then
    each updated by the same diff: a 6 m x 6 m footprint appearing in the ground."""
    import tests.test_mapupdate_build as mub
    from workers.mapupdate.build import BuildParams, build_version

    out = {}
    for name, content in (("whole", {}), ("pieces", {"piece_m": PIECE_M})):
        nav = {**mub.NAV, "pvs": {**mub.NAV["pvs"], "range_m": RANGE_M}, "content": content}
        root = mub.make_base(tmp_path_factory.mktemp(f"upd-{name}") / "map", nav)
        rep = build_version(root, 1, 2, mub._ground_hole_diff(root)[0], BuildParams(processes=2))
        out[name] = (root, rep)
    return out


@pytest.mark.slow
def test_a_re_survey_of_a_pieced_map_re_encodes_only_the_pieces_it_changed(updates):
    from workers.celltiles import load_content_meshes
    from workers.mapupdate.build import changed_items
    from workers.navmap import load_nav

    root, rep = updates["pieces"]
    v2 = root / "versions" / "2"
    base_store, store = load_content_meshes(root), load_content_meshes(v2)
    changed = {f["id"] for f in rep["features"] if f["change"] != "kept"}
    dirty = changed_items(base_store, store, changed)
    assert len(changed) == 1 and dirty and all(is_piece(i) and int(plane_of(i)) in changed for i in dirty)
    # the ground's pieces far from the footprint keep their meshes, so they are not dirty
    ground_pieces = {i for i in store["fine"] if is_piece(i) and int(plane_of(i)) in changed}
    assert len(dirty) < len(ground_pieces) / 2, (len(dirty), len(ground_pieces))
    base_nav, nav = load_nav(root), load_nav(v2)
    base_index, index = load_cell_content(root / "navtiles"), load_cell_content(v2 / "navtiles")
    for c in range(min(len(base_nav.cells), len(nav.cells))):
        f = nav.lod(c)[0]
        if c in rep["cells_changed"]:
            continue
        assert not set(f.tolist()) & dirty
        a, b = index.path(index.cells[c]), base_index.path(base_index.cells[c])
        assert a.stat().st_ino == b.stat().st_ino
    # every cell holding a dirty piece was re-encoded
    for c in range(len(nav.cells)):
        if set(nav.lod(c)[0].tolist()) & dirty:
            assert c in rep["cells_changed"]
    # a piece is dirty only where its fine part changed: its coarser parts are the base's elsewhere
    fine_dirty = {i for i in dirty if i not in base_store["fine"] or i not in store["fine"]
                  or not np.array_equal(base_store["fine"][i][0], store["fine"][i][0])
                  or not np.array_equal(base_store["fine"][i][1], store["fine"][i][1])}
    assert fine_dirty == dirty
    # against the same update of the map with whole features (the ground in every cell): more cells keep
    # their file
    _wroot, whole = updates["whole"]
    assert rep["content"]["cells_reused"] > 2 * whole["content"]["cells_reused"]
    assert rep["cells"]["changed"] < whole["cells"]["changed"]


@pytest.mark.slow
def test_with_a_range_cells_out_of_reach_of_the_change_keep_their_pvs_without_rays(updates, monkeypatch):
    """Cells that saw no removed triangle and have no new one within range are not updated by rays; the
    result is the same PVS as updating every kept cell (rays there can add nothing)."""
    import tests.test_mapupdate_build as mub
    import workers.mapupdate.build as build
    from workers.navmap import load_nav

    root, rep = updates["pieces"]
    kept = rep["cells"]["kept_boxes"]
    assert 0 < rep["cells"]["pvs_updated"] < kept - rep["cells"]["pvs_recomputed"]
    monkeypatch.setattr(build, "in_range", lambda tlo, *_a: np.ones(len(tlo), bool))
    every = build.build_version(root, 1, 3, mub._ground_hole_diff(root)[0], build.BuildParams(processes=2))
    assert every["cells"]["pvs_updated"] > rep["cells"]["pvs_updated"]
    a, b = load_nav(root / "versions" / "2"), load_nav(root / "versions" / "3")
    assert np.array_equal(a.pvs_offsets, b.pvs_offsets) and np.array_equal(a.pvs_triangles, b.pvs_triangles)
    assert np.array_equal(a.lod_feature, b.lod_feature) and np.array_equal(a.lod_level, b.lod_level)
