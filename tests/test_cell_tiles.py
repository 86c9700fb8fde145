"""Cell and delta GLBs (tiles/cells.py), path splitting and stream plans (workers/stream.py), coding
negotiation (server/navcontent.py): on small synthetic inputs, no map build."""

from __future__ import annotations

import gzip
import json
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.errors import InputError, UnprocessableError
from server.conditional import etag_matches as _matches
from server.conditional import negotiate
from tiles.cells import (
    LEVELS,
    SetEncoder,
    content_name,
    covers,
    delta_set,
    load_cell_content,
    missing_set,
    upgrade_set,
    write_cell_content,
)
from tiles.compress import ENCODERS, decode, gzip_bytes
from tiles.glb import local_to_gltf
from tiles.meshes import decode_meshes
from tiles.validate import validate_glb
from workers.stream import EncodedSizes, IndexSizes, plan_stream, split_path


def _store(n_features: int, seed: int = 0) -> dict:
    """A mesh store of ``n_features`` planar quads (fine: 8 triangles, medium: 4, coarse: 2) and two
    non-planar tetrahedra (features -1, -2), 1-3 km from the origin."""
    rng = np.random.default_rng(seed)
    store: dict = {lod: {} for lod in LEVELS}
    for f in range(n_features):
        origin = rng.uniform(1000, 3000, 3)
        u, v = rng.normal(size=3), rng.normal(size=3)
        for lod, k in zip(LEVELS, (4, 2, 1), strict=True):
            s = np.linspace(0, 1, k + 1)
            grid = np.array([origin + a * 10 * u + b * 5 * v for a in s for b in (0.0, 1.0)])
            faces = []
            for i in range(k):
                a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
                faces += [[a, c, b], [b, c, d]]
            store[lod][f] = (grid.astype(np.float32), np.array(faces, np.int32))
    for f in (-1, -2):
        base = rng.uniform(1000, 3000, 3)
        tet = (base + np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 2]])).astype(np.float32)
        faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
        for lod in LEVELS:
            store[lod][f] = (tet, faces)
    return store


def _decoded(data: bytes) -> dict[tuple[int, str], tuple[np.ndarray, np.ndarray]]:
    out = {}
    for extras, v, f in decode_meshes(data):
        key = (int(extras["feature"]), extras["lod"])
        assert key not in out, f"{key} twice in one GLB"
        out[key] = (v, f)
    return out


def _keys(items) -> set[tuple[int, str]]:
    return {(int(f), LEVELS[int(lev)]) for f, lev in zip(*items, strict=True)}


def _check_geometry(decoded: dict, store: dict) -> None:
    for (f, lod), (v, faces) in decoded.items():
        want_v, want_f = store[lod][f]
        assert np.array_equal(faces, want_f)
        assert np.allclose(v, want_v, rtol=0, atol=5e-4), np.abs(v - want_v).max()


STORE = _store(12)
ENCODER = SetEncoder(STORE)
FEATURES = sorted(STORE["fine"])


def _set(draw_features: list[int], draw_levels: list[int]):
    order = np.argsort(draw_features)
    return (np.array(draw_features, np.int32)[order], np.array(draw_levels, np.uint8)[order])


cell_sets = st.lists(st.tuples(st.sampled_from(FEATURES), st.integers(0, 2)), max_size=len(FEATURES),
                     unique_by=lambda x: x[0]).map(lambda xs: _set([x[0] for x in xs], [x[1] for x in xs]))


@settings(max_examples=60, deadline=None)
@given(a=cell_sets, b=cell_sets)
def test_a_delta_completes_its_target(a, b):
    """set(a) ∪ delta(a → b) ⊇ set(b), the delta holds nothing a already has, and every mesh decodes
    to the store's geometry (at any distance from the origin)."""
    cell_a, delta = _decoded(ENCODER.glb(a)), _decoded(ENCODER.glb(delta_set(a, b)))
    assert set(cell_a) == _keys(a)
    assert set(delta) == _keys(b) - _keys(a)
    assert _keys(b) <= set(cell_a) | set(delta)
    _check_geometry(cell_a, STORE)
    _check_geometry(delta, STORE)


def _finest(keys: set[tuple[int, str]]) -> dict[int, int]:
    """Per feature, the finest level index among the items."""
    out: dict[int, int] = {}
    for f, lod in keys:
        out[f] = min(out.get(f, 9), LEVELS.index(lod))
    return out


def _covered(held: set[tuple[int, str]], want: set[tuple[int, str]]) -> bool:
    finest = _finest(held)
    return all(f in finest and finest[f] <= LEVELS.index(lod) for f, lod in want)


@settings(max_examples=60, deadline=None)
@given(a=cell_sets, b=cell_sets)
def test_an_upgrade_covers_its_target_with_what_a_lacks(a, b):
    """set(a) ∪ upgrade(a → b) covers set(b) (every feature of b at its level or finer), the upgrade
    holds exactly the items of b that a does not cover (so nothing a holds at that level or finer, and
    only items of the exact delta), and its meshes decode to the store's geometry."""
    up = _decoded(ENCODER.glb(upgrade_set(a, b)))
    ka, kb = _keys(a), _keys(b)
    held = _finest(ka)
    assert set(up) == {(f, lod) for f, lod in kb if f not in held or held[f] > LEVELS.index(lod)}
    assert set(up) <= kb - ka  # a subset of the exact delta
    assert _covered(ka | set(up), kb) and covers((np.r_[a[0], b[0]], np.r_[a[1], b[1]]), b)
    assert all(not _covered(ka, {item}) for item in up)
    _check_geometry(up, STORE)


held_sets = st.lists(st.tuples(st.sampled_from(FEATURES), st.integers(0, 2)), max_size=3 * len(FEATURES),
                     unique=True)


@settings(max_examples=60, deadline=None)
@given(held=held_sets, b=cell_sets)
def test_the_missing_items_complete_any_held_set(held, b):
    """For a client holding any items (several levels of one feature allowed), held ∪ missing covers
    set(b), and missing holds exactly the items of b no held item covers."""
    h = (np.array([f for f, _ in held], np.int32), np.array([lev for _, lev in held], np.uint8))
    kh = {(f, LEVELS[lev]) for f, lev in held}
    miss = missing_set(h, b)
    assert _keys(miss) == {item for item in _keys(b) if not _covered(kh, {item})}
    assert _covered(kh | _keys(miss), _keys(b))
    assert covers((np.r_[h[0], miss[0]], np.r_[h[1], miss[1]]), b)
    assert covers(h, b) == (len(miss[0]) == 0)
    assert np.array_equal(miss[0], np.sort(miss[0]))


def test_canonical_levels_name_identical_meshes_by_their_finest_level():
    store = {lod: dict(STORE[lod]) for lod in LEVELS}
    store["coarse"][0] = store["medium"][0]  # feature 0: coarse is the medium mesh
    store["medium"][1] = (store["fine"][1][0].copy(), store["fine"][1][1].copy())  # 1: medium equals fine
    enc = SetEncoder(store)
    assert enc.canonical_levels(0) == (0, 1, 1) and enc.canonical_levels(1) == (0, 0, 2)
    assert enc.canonical_levels(2) == (0, 1, 2) and enc.canonical_levels(-1) == (0, 0, 0)  # tetrahedra: all one
    items = _set([-1, 0, 1, 2], [2, 2, 1, 1])
    f, lev = enc.canonical(items)
    assert f.tolist() == [-1, 0, 1, 2] and lev.tolist() == [0, 1, 0, 1]
    # the same geometry: the GLBs differ only in the node labels
    before, after = _decoded(enc.glb(items)), _decoded(enc.glb((f, lev)))
    for (fid, lod), (v, faces) in before.items():
        v2, faces2 = after[(fid, LEVELS[enc.canonical_levels(fid)[LEVELS.index(lod)]])]
        assert np.array_equal(v, v2) and np.array_equal(faces, faces2)


def test_encoded_glbs_are_valid_and_deterministic(tmp_path):
    full = _set(FEATURES, [i % 3 for i in range(len(FEATURES))])
    empty = _set([], [])
    paths = []
    for name, items in (("full", full), ("empty", empty), ("one", _set([-1], [2]))):
        data = ENCODER.glb(items)
        assert data == SetEncoder(STORE).glb(items)
        (tmp_path / f"{name}.glb").write_bytes(data)
        paths.append(tmp_path / f"{name}.glb")
    assert _decoded((tmp_path / "empty.glb").read_bytes()) == {}
    for path, report in validate_glb(paths).items():
        assert (report["errors"], report["warnings"], report["infos"], report["hints"]) == (0, 0, 0, 0), \
            (path, report["messages"])
    gltf = json.loads((tmp_path / "full.glb").read_bytes()[20:20 + int.from_bytes(
        (tmp_path / "full.glb").read_bytes()[12:16], "little")])
    extras = [n["extras"] for n in gltf["nodes"] if "mesh" in n]
    assert [e["feature"] for e in extras] == sorted(FEATURES)
    assert all(e["lod"] in LEVELS for e in extras)


def test_write_cell_content_layout(tmp_path):
    rng = np.random.default_rng(1)
    sets = [_set(sorted(rng.choice(FEATURES, 6, replace=False).tolist()), rng.integers(0, 3, 6).tolist())
            for _ in range(5)]
    sets.append(_set([], []))
    neighbors = [[1], [0, 2], [1, 3], [2, 4, 5], [3], [3]]
    seen = []
    totals = write_cell_content(tmp_path / "navtiles", ENCODER, sets, neighbors, progress=seen.append)
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)
    assert not (tmp_path / "navtiles.partial").exists()
    index = load_cell_content(tmp_path / "navtiles")
    assert totals["cells"] == 6 and totals["deltas"] == 10 == len(index.deltas)
    assert set(index.deltas) == {(a, b) for a, nb in enumerate(neighbors) for b in nb}
    names = {e.file for e in index.cells} | {e.file for e in index.deltas.values()}
    for (a, b), e in index.deltas.items():
        data = index.read(e)
        assert data == ENCODER.glb(delta_set(sets[a], sets[b])) and len(data) == e.bytes
        gz = index.read(e, "gzip")
        assert gz == gzip_bytes(data) and len(gz) == e.gzip_bytes and index.read(e, "gzip") == gz
        assert not index.path(e, "identity").exists()  # only the gzip coding is stored
        link = tmp_path / "navtiles" / "cells" / str(a) / "to" / f"{b}.glb.gz"
        assert link.is_symlink() and link.read_bytes() == gz and not link.with_suffix("").exists()
    for c in range(len(index.cells)):
        assert gzip.decompress((tmp_path / "navtiles" / "cells" / f"{c}.glb.gz").read_bytes()) == ENCODER.glb(sets[c])
    assert index.deltas[(5, 3)].features == len(sets[3][0]) and index.deltas[(3, 5)].features == 0
    assert totals["upgrades"] == 10 and set(index.upgrades) == set(index.deltas)
    for (a, b), e in index.upgrades.items():
        data = index.read(e)
        assert data == ENCODER.glb(upgrade_set(sets[a], sets[b])) and len(data) == e.bytes
        link = tmp_path / "navtiles" / "cells" / str(a) / "upgrade" / f"{b}.glb.gz"
        assert link.is_symlink() and link.read_bytes() == index.read(e, "gzip")
        assert len(gzip_bytes(data)) == e.gzip_bytes and e.features <= index.deltas[(a, b)].features
    assert totals["empty_upgrades"] == sum(e.features == 0 for e in index.upgrades.values())
    names |= {e.file for e in index.upgrades.values()}
    assert totals["files"] == len(names) == len(list((tmp_path / "navtiles" / "content").glob("*.glb.gz")))
    # rewriting replaces the directory as a whole
    write_cell_content(tmp_path / "navtiles", ENCODER, sets[:2], [[1], [0]])
    assert len(load_cell_content(tmp_path / "navtiles").cells) == 2
    with pytest.raises(InputError):
        write_cell_content(tmp_path / "bad", ENCODER, sets[:2], [[1], [5]])


def test_the_chunks_cells_are_encoded_in_do_not_change_the_content(tmp_path):
    """Chunks of any sizes (a shrinking plan, and one that covers too few cells: the rest is one more
    chunk) write the same index and files as the default chunks; progress still rises to 1."""
    rng = np.random.default_rng(4)
    sets = [_set(sorted(rng.choice(FEATURES, 5, replace=False).tolist()), rng.integers(0, 3, 5).tolist())
            for _ in range(9)]
    neighbors = [[j for j in (c - 1, c + 1) if 0 <= j < 9] for c in range(9)]

    def files(root):
        return {p.relative_to(root).as_posix(): (os.readlink(p) if p.is_symlink() else p.read_bytes())
                for p in sorted(root.rglob("*")) if p.is_file() or p.is_symlink()}

    write_cell_content(tmp_path / "a", ENCODER, sets, neighbors, chunk_cells=4)
    plans = {"b": lambda n: [4, 2, 1, 1, 1], "c": lambda n: [2]}
    for name, plan in plans.items():
        seen = []
        write_cell_content(tmp_path / name, ENCODER, sets, neighbors, chunk_cells=4, chunk_sizes=plan,
                           progress=seen.append)
        assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)
        assert files(tmp_path / name) == files(tmp_path / "a")
    assert len(files(tmp_path / "a")) > 9


def test_codings_round_trip():
    data = ENCODER.glb(_set(FEATURES, [0] * len(FEATURES)))
    assert "gzip" in ENCODERS
    for name, enc in ENCODERS.items():
        coded = enc(data)
        assert decode(coded, name) == data and len(coded) < len(data)
    assert gzip_bytes(data) == gzip_bytes(data)


def test_negotiate():
    have_zstd = "zstd" in ENCODERS
    assert negotiate(None) == "identity" and negotiate("") == "identity"
    assert negotiate("gzip") == "gzip" and negotiate("deflate, gzip") == "gzip"
    assert negotiate("gzip, zstd") == ("zstd" if have_zstd else "gzip")
    assert negotiate("gzip;q=0.5, zstd;q=0.4") == "gzip"
    assert negotiate("gzip;q=0") == "identity" and negotiate("identity") == "identity"
    assert negotiate("*;q=0") == "identity" and negotiate("compress") == "identity"
    assert negotiate("zstd;q=0, *") == "gzip"
    assert _matches('"abc"', '"abc"') and _matches('W/"abc", "x"', '"abc"') and _matches("*", '"abc"')
    assert not _matches('"abd"', '"abc"')


# --------------------------------------------------------------------------- paths


def _row_of_boxes(n: int) -> tuple[np.ndarray, np.ndarray]:
    """n unit-width boxes along x: [i, i+1] x [0, 1] x [0, 1], plus one box on top of box 0."""
    lo = np.array([[i, 0.0, 0.0] for i in range(n)] + [[0.0, 0.0, 1.0]])
    hi = np.array([[i + 1.0, 1.0, 1.0] for i in range(n)] + [[1.0, 1.0, 2.0]])
    return lo, hi


def test_split_path_is_exact():
    lo, hi = _row_of_boxes(5)
    split = split_path(lo, hi, np.array([[0.5, 0.5, 0.5], [4.5, 0.5, 0.5]]))
    assert [v.cell for v in split.visits] == [0, 1, 2, 3, 4]
    assert [round(v.s_in, 9) for v in split.visits] == [0.0, 0.5, 1.5, 2.5, 3.5]
    assert split.length_m == 4.0 and split.outside_m == pytest.approx(0.0) and split.skipped_points == 0
    # up into the box above, back down, then out of every box and back in
    path = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 1.5], [0.5, 0.5, 0.5], [2.5, 0.5, 0.5], [2.5, 3.0, 0.5],
                     [2.5, 0.5, 0.5], [2.5, 0.5, 0.7]])
    split = split_path(lo, hi, path)
    assert [v.cell for v in split.visits] == [0, 5, 0, 1, 2]  # 2 is still held after the stretch outside
    assert split.outside_m == pytest.approx(2 * 2.0) and split.skipped_points == 1
    # a path along a shared face belongs to the box above it (half-open boxes)
    split = split_path(lo, hi, np.array([[0.2, 0.5, 1.0], [0.8, 0.5, 1.0]]))
    assert [v.cell for v in split.visits] == [5]
    with pytest.raises(UnprocessableError) as e:
        split_path(lo, hi, np.array([[10.0, 10, 10], [11, 10, 10]]))
    assert e.value.code == "path_outside_cells"
    with pytest.raises(UnprocessableError):
        split_path(lo, hi, np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]]))


def test_plan_prices_deltas_and_falls_back_to_cells(tmp_path):
    lo, hi = _row_of_boxes(3)
    sets = [_set([0, 1], [0, 0]), _set([1, 2], [1, 0]), _set([2, 3], [2, 2]), _set([3, 4], [0, 1])]
    neighbors = [[1, 3], [0, 2], [1], [0]]
    write_cell_content(tmp_path / "c", ENCODER, sets, neighbors)
    index = load_cell_content(tmp_path / "c")
    split = split_path(lo, hi, np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 1.5], [0.5, 0.5, 0.5], [2.5, 0.5, 0.5]]))
    # cells 0 → 3 (neighbours) → 0 → 1 → 2; 3 is the box above 0
    plan = plan_stream(split, IndexSizes(index), 2.0)
    assert plan["cells"] == [0, 3, 0, 1, 2]
    assert plan["initial_bytes"] == index.cells[0].gzip_bytes
    want = [index.deltas[(0, 3)], index.deltas[(3, 0)], index.deltas[(0, 1)], index.deltas[(1, 2)]]
    assert [t["bytes"] for t in plan["transitions"]] == [e.gzip_bytes for e in want]
    assert [t["t_s"] for t in plan["transitions"]] == [0.25, 0.75, 1.25, 1.75]
    assert plan["total_bytes"] == index.cells[0].gzip_bytes + sum(e.gzip_bytes for e in want)
    assert plan["duration_s"] == 2.0 and plan["mean_bandwidth_bps"] == pytest.approx(plan["total_bytes"] / 2.0)
    # without the (0, 3) pair, entering 3 costs its whole cell GLB
    sizes = EncodedSizes(ENCODER, sets, [[1], [0, 2], [1], []])
    plan = plan_stream(split, sizes, 2.0)
    assert plan["transitions"][0]["kind"] == "cell" and plan["transitions"][0]["bytes"] == index.cells[3].gzip_bytes
    assert plan["transitions"][2]["bytes"] == index.deltas[(0, 1)].gzip_bytes
    full = plan_stream(split, IndexSizes(index), 2.0, full_cells=True)
    assert [t["bytes"] for t in full["transitions"]] == [index.cells[c].gzip_bytes for c in (3, 0, 1, 2)]
    # upgrades: the served upgrade GLBs, the same fallback
    up = plan_stream(split, IndexSizes(index), 2.0, deltas="upgrade")
    pairs = [(0, 3), (3, 0), (0, 1), (1, 2)]
    assert [t["bytes"] for t in up["transitions"]] == [index.upgrades[p].gzip_bytes for p in pairs]
    assert [t["kind"] for t in up["transitions"]] == ["upgrade"] * 4 and up["deltas"] == "upgrade"
    up = plan_stream(split, sizes, 2.0, deltas="upgrade")
    assert up["transitions"][0]["kind"] == "cell"
    assert [t["bytes"] for t in up["transitions"][1:]] == [index.upgrades[p].gzip_bytes for p in pairs[1:]]
    # 0 → 1: feature 1 is held at fine, cell 1 wants it at medium: only feature 2 is sent
    assert _keys(upgrade_set(sets[0], sets[1])) == {(2, "fine")}
    # cached: whatever was received is kept, so coming back to 0 costs nothing
    cached = plan_stream(split, EncodedSizes(ENCODER, sets, neighbors), 2.0, deltas="cached")
    held = sets[0]
    want = []
    for c in (3, 0, 1, 2):
        need = missing_set(held, sets[c])
        want.append(len(gzip_bytes(ENCODER.glb(need))))
        held = (np.r_[held[0], need[0]], np.r_[held[1], need[1]])
    assert [t["bytes"] for t in cached["transitions"]] == want and cached["deltas"] == "cached"
    assert [t["kind"] for t in cached["transitions"]] == ["missing"] * 4
    assert cached["transitions"][1]["bytes"] == len(gzip_bytes(ENCODER.glb(_set([], []))))  # back in 0
    with pytest.raises(TypeError):
        plan_stream(split, IndexSizes(index), 2.0, deltas="cached")
    with pytest.raises(UnprocessableError):
        plan_stream(split, IndexSizes(index), 2.0, deltas="sometimes")


def _town() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """2 m columns over 40 m x 20 m: a street along x (y 7-13 m: ground cells z 1-3, aerial above),
    a parked vehicle at x 10-14, y 7-10 (only air from z 4), buildings elsewhere (air from z 12)."""
    lo, hi, kinds = [], [], []
    for x in range(0, 40, 2):
        for y in range(0, 20, 2):
            street = 7 <= y + 1 < 13
            vehicle = street and 10 <= x < 14 and y + 1 < 10
            if street and not vehicle:
                lo.append([x, y, 1.0]), hi.append([x + 2, y + 2, 3.0]), kinds.append("ground")
            bottom = 3.0 if street and not vehicle else 4.0 if vehicle else 12.0
            lo.append([x, y, bottom]), hi.append([x + 2, y + 2, 20.0]), kinds.append("aerial")
    return np.array(lo, float), np.array(hi, float), kinds


def test_reference_paths_follow_the_street_and_clear_the_roofs():
    from workers.stream import ground_path, roof_path

    lo, hi, kinds = _town()
    path = ground_path(lo, hi, kinds)
    split = split_path(lo, hi, path)
    assert split.outside_m == pytest.approx(0.0, abs=1e-9)
    assert all(kinds[v.cell] == "ground" for v in split.visits)
    assert path[:, 0].min() < 0.5 and path[:, 0].max() > 39.5  # the whole street
    assert (path[:, 1] > 6).all() and (path[:, 1] < 14).all() and (path[:, 2] == 2.0).all()
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    dense = np.column_stack([np.interp(np.arange(0, s[-1], 0.05), s, path[:, k]) for k in range(3)])
    beside = (dense[:, 0] > 9.9) & (dense[:, 0] < 14.1)
    assert beside.any() and (dense[beside, 1] > 10).all()  # around the vehicle
    roof = roof_path(lo, hi, kinds)
    assert roof[0, 2] == roof[1, 2] == 12.25  # the lowest altitude tried above the roofs (12 m)
    split = split_path(lo, hi, roof)
    assert split.outside_m == pytest.approx(0.0, abs=1e-9) and all(kinds[v.cell] == "aerial" for v in split.visits)
    assert np.linalg.norm(roof[1] - roof[0]) == pytest.approx(0.9 * np.hypot(40, 20))


QUANTIZED = SetEncoder(STORE, quantize=True)


def _check_quantized(decoded: dict, store: dict) -> None:
    """Every vertex within half a grid step (plus float32 rounding) of the store's, faces unchanged and
    facing the same way."""
    for (f, lod), (v, faces) in decoded.items():
        want_v, want_f = np.asarray(store[lod][f][0], np.float64), np.asarray(store[lod][f][1])
        assert np.array_equal(faces, want_f)
        step = (want_v.max(axis=0) - want_v.min(axis=0)).max() / 65535
        assert np.abs(v - want_v).max() <= 0.5 * step + 1e-3 * step + 2e-4, (f, lod, np.abs(v - want_v).max(), step)
        a, b, c = (v[faces[:, i]] for i in range(3))
        a0, b0, c0 = (want_v[want_f[:, i]] for i in range(3))
        assert np.all(np.einsum("ij,ij->i", np.cross(b - a, c - a), np.cross(b0 - a0, c0 - a0)) > 0)


@settings(max_examples=40, deadline=None)
@given(a=cell_sets, b=cell_sets)
def test_quantized_deltas_complete_their_targets_with_the_same_meshes(a, b):
    """With KHR_mesh_quantization: the same items as float32, each mesh identical in every file it is
    in (so a client can merge them), and within half a grid step of the store."""
    cell_a, delta = _decoded(QUANTIZED.glb(a)), _decoded(QUANTIZED.glb(delta_set(a, b)))
    cell_b = _decoded(QUANTIZED.glb(b))
    assert set(cell_a) == _keys(a) and set(delta) == _keys(b) - _keys(a)
    for key, (v, faces) in cell_b.items():
        held = cell_a.get(key) or delta[key]
        assert np.array_equal(held[0], v) and np.array_equal(held[1], faces)
    _check_quantized(cell_b, STORE)
    assert _keys(delta_set(a, b)) == set(_decoded(ENCODER.glb(delta_set(a, b))))


def test_quantized_glbs_are_valid_smaller_and_fall_back_to_float_for_tiny_faces(tmp_path):
    full = _set(FEATURES, [i % 3 for i in range(len(FEATURES))])
    data = QUANTIZED.glb(full)
    assert data == SetEncoder(STORE, quantize=True).glb(full)
    assert len(gzip_bytes(data)) < 0.9 * len(gzip_bytes(ENCODER.glb(full)))
    gltf = json.loads(data[20:20 + int.from_bytes(data[12:16], "little")])
    assert gltf["extensionsUsed"] == gltf["extensionsRequired"] == ["KHR_mesh_quantization"]
    nodes = [n for n in gltf["nodes"] if "mesh" in n]
    assert all(len(n["scale"]) == 3 and len(set(n["scale"])) == 1 and len(n["translation"]) == 3 for n in nodes)
    for n in nodes:
        prim = gltf["meshes"][n["mesh"]]["primitives"][0]
        pos = gltf["accessors"][prim["attributes"]["POSITION"]]
        assert pos["componentType"] == 5123 and 0 <= min(pos["min"]) and max(pos["max"]) <= 65535
        # short node numbers: whole millimetres, and a step of three significant digits at most 1 % over
        # the box's longest side / 65535 (the box measured from the floored corner)
        assert all(round(t, 3) == t for t in n["translation"]), n["translation"]
        assert float(f"{n['scale'][0]:.3g}") == n["scale"][0], n["scale"]
        v = local_to_gltf(np.asarray(STORE[n["extras"]["lod"]][n["extras"]["feature"]][0], np.float64))
        v = v - QUANTIZED.center_gltf
        nominal = (v.max(axis=0) - np.asarray(n["translation"])).max() / 65535
        assert nominal <= n["scale"][0] <= 1.01 * nominal
        if "NORMAL" in prim:
            nrm = gltf["accessors"][prim["attributes"]["NORMAL"]]
            assert nrm["componentType"] == 5120 and nrm["normalized"] is True
    _check_quantized(_decoded(data), STORE)
    # a sliver far smaller than the grid step of its 500 m mesh: quantizing would collapse it
    store = {lod: dict(STORE[lod]) for lod in LEVELS}
    sliver = np.array([[0, 0, 0], [500, 0, 0], [0, 500, 0], [250, 250, 1e-5], [250, 250.00001, 0]], np.float32)
    faces = np.array([[0, 1, 2], [3, 1, 4]], np.int32)
    for lod in LEVELS:
        store[lod][7] = (sliver + 2000, faces)
    mixed = SetEncoder(store, quantize=True).glb(_set([0, 7], [0, 0]))
    gltf = json.loads(mixed[20:20 + int.from_bytes(mixed[12:16], "little")])
    kinds = {n["extras"]["feature"]: gltf["accessors"][gltf["meshes"][n["mesh"]]["primitives"][0]["attributes"]
                                                     ["POSITION"]]["componentType"] for n in gltf["nodes"] if "mesh" in n}
    assert kinds == {0: 5123, 7: 5126}
    decoded = _decoded(mixed)
    assert np.allclose(decoded[(7, "fine")][0], store["fine"][7][0], rtol=0, atol=5e-4)
    paths = []
    for name, blob in (("full", data), ("mixed", mixed), ("empty", QUANTIZED.glb(_set([], [])))):
        (tmp_path / f"{name}.glb").write_bytes(blob)
        paths.append(tmp_path / f"{name}.glb")
    for path, report in validate_glb(paths).items():
        assert (report["errors"], report["warnings"], report["infos"], report["hints"]) == (0, 0, 0, 0), \
            (path, report["messages"])


def test_quantized_content_is_recorded_in_the_index(tmp_path):
    sets = [_set(FEATURES[:4], [0, 1, 2, 0]), _set(FEATURES[2:6], [1, 1, 0, 2])]
    write_cell_content(tmp_path / "q", QUANTIZED, sets, [[1], [0]])
    write_cell_content(tmp_path / "f", ENCODER, sets, [[1], [0]])
    q, f = load_cell_content(tmp_path / "q"), load_cell_content(tmp_path / "f")
    assert q.quantized and not f.quantized
    assert q.read(q.cells[0]) == QUANTIZED.glb(sets[0]) and f.read(f.cells[0]) == ENCODER.glb(sets[0])
    doc = json.loads((tmp_path / "f" / "index.json").read_text())
    del doc["quantized"]  # content written before the option: float32
    (tmp_path / "f" / "index.json").write_text(json.dumps(doc))
    assert load_cell_content(tmp_path / "f").quantized is False


def test_known_files_keys_every_clean_file_by_the_set_it_encodes(tmp_path):
    """known_files on random cell sets: every cell, delta and upgrade entry is keyed by set_key of the set
    the encoder writes for it (delta_set / upgrade_set), except the sets holding an excluded feature."""
    from pathlib import Path

    from tiles.cells import CellContentIndex, ContentEntry, delta_set, known_files, set_key, upgrade_set

    rng = np.random.default_rng(7)
    sets = []
    for _ in range(12):
        f = np.sort(rng.choice(np.arange(-5, 40), size=int(rng.integers(0, 25)), replace=False)).astype(np.int32)
        sets.append((f, rng.integers(0, 3, len(f)).astype(np.uint8)))
    neighbors = [[j for j in range(12) if j != c and (c + j) % 3 == 0] for c in range(12)]
    cells = [ContentEntry(f"c{c}", 1, 1, len(sets[c][0])) for c in range(12)]
    deltas = {(c, j): ContentEntry(f"d{c}-{j}", 1, 1, 0) for c in range(12) for j in neighbors[c]}
    upgrades = {(c, j): ContentEntry(f"u{c}-{j}", 1, 1, 0) for c in range(12) for j in neighbors[c]}
    index = CellContentIndex(root=Path(tmp_path), cells=cells, deltas=deltas, upgrades=upgrades)
    exclude = [3, -2]
    got = known_files(index, sets, neighbors, exclude)
    want: dict[bytes, str] = {}

    def add(items, name):
        if not np.isin(items[0], exclude).any():
            want.setdefault(set_key(items), name)

    for c in range(12):
        add(sets[c], f"c{c}")
        for j in neighbors[c]:
            add(delta_set(sets[c], sets[j]), f"d{c}-{j}")
            add(upgrade_set(sets[c], sets[j]), f"u{c}-{j}")
    assert {k: e.file for k, e in got.items()} == want
    assert len(want) > 20
    # only some cells: exactly the keys of their own sets and of their pairs, each naming such a file
    some = [4, 9]
    names: dict[bytes, set[str]] = {}
    for c in some:
        for items, name in [(sets[c], f"c{c}")] + [(f(sets[c], sets[j]), f"{t}{c}-{j}")
                                                  for j in neighbors[c]
                                                  for f, t in ((delta_set, "d"), (upgrade_set, "u"))]:
            if not np.isin(items[0], exclude).any():
                names.setdefault(set_key(items), set()).add(name)
    part = known_files(index, sets, neighbors, exclude, cells=some)
    assert set(part) == set(names) and all(e.file in names[k] for k, e in part.items()) and len(part) > 3


def test_a_later_version_links_the_pair_links_of_unchanged_cells_to_the_base(tmp_path):
    """Content written with a base (a later version of the map): a kept cell whose neighbours all kept
    their ids has its directory of delta and upgrade links as a relative link to the base's real
    directory (a version after that links to the first, not through the middle one); every cell's
    pairs still read their index's bytes, and a moved map directory keeps them readable."""
    import os
    import shutil

    rng = np.random.default_rng(3)
    sets = [_set(sorted(rng.choice(FEATURES, 6, replace=False).tolist()), rng.integers(0, 3, 6).tolist())
            for _ in range(6)]
    neighbors = [[1], [0, 2], [1, 3], [2, 4, 5], [3], [3]]
    root = tmp_path / "map"
    write_cell_content(root / "navtiles", ENCODER, sets, neighbors)
    base = load_cell_content(root / "navtiles")
    changed = list(sets)
    changed[0] = _set(sorted(rng.choice(FEATURES, 6, replace=False).tolist()), rng.integers(0, 3, 6).tolist())
    reuse = [None, 1, 2, 3, 4, 5]
    write_cell_content(root / "v" / "2" / "navtiles", ENCODER, changed, neighbors, base=base, reuse=reuse)
    second = load_cell_content(root / "v" / "2" / "navtiles")
    write_cell_content(root / "v" / "3" / "navtiles", ENCODER, changed, neighbors, base=second,
                       reuse=list(range(6)))
    third = root / "v" / "3" / "navtiles" / "cells"
    v2 = root / "v" / "2" / "navtiles" / "cells"
    # cells 2-5 kept theirs with all their neighbours (cell 1 neighbours the changed cell 0)
    assert [c for c in range(6) if (v2 / str(c)).is_symlink()] == [2, 3, 4, 5]
    assert all((third / str(c)).is_symlink() for c in range(6))
    for c in (2, 3, 4, 5):
        assert not os.path.isabs(os.readlink(third / str(c)))
        assert os.path.realpath(third / str(c)) == os.path.realpath(root / "navtiles" / "cells" / str(c))
    assert os.path.realpath(third / "0") == os.path.realpath(v2 / "0")
    # a later version stores only the files new to it; the others stay in the versions before it
    own = {v: {p.name.removesuffix(".glb.gz") for p in (root / v / "navtiles" / "content").iterdir()}
           for v in ("v/2", "v/3")}
    base_files = {p.name.removesuffix(".glb.gz") for p in (root / "navtiles" / "content").iterdir()}
    assert own["v/3"] == set() and own["v/2"] and not own["v/2"] & base_files
    assert len(own["v/2"]) == second.totals["files_encoded"]
    assert json.loads((root / "v" / "3" / "navtiles" / "index.json").read_text())["file_roots"] == [
        "../../2/navtiles", "../../../navtiles"]
    shutil.move(root, tmp_path / "moved")
    for version in ("v/2", "v/3"):
        at = tmp_path / "moved" / version / "navtiles"
        index = load_cell_content(at)
        for kind, pairs in (("to", index.deltas), ("upgrade", index.upgrades)):
            for (a, b), e in pairs.items():
                assert (at / "cells" / str(a) / kind / f"{b}.glb.gz").read_bytes() == index.read(e, "gzip")
        for c, e in enumerate(index.cells):
            data = index.read(e, "gzip")
            assert (at / "cells" / f"{c}.glb.gz").read_bytes() == data
            assert content_name(gzip.decompress(data)) == e.file and len(data) == e.gzip_bytes
            assert index.path(e).is_file() and index.read(e) == gzip.decompress(data)
