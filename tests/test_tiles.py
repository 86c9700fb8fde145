"""The point-cloud 3D Tiles writer (tiles/): GLB encoding, octree tiling and the validators.

Each point carries its index in its colour (24 bits), so decoding every GLB back tells exactly
which tile holds which input point.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas.errors import ConflictError, InputError
from tests.conftest import shared_path
from tiles.glb import (
    CHUNK_BIN,
    CHUNK_JSON,
    assemble_glb,
    decode_points,
    glb_points_local,
    gltf_to_local,
    local_to_gltf,
    points_glb,
    read_glb,
)
from tiles.octree import MORTON_BITS, plan_tiles
from tiles.tileset import BOX_PAD_M, TilesetInfo, write_point_tileset
from tiles.validate import VALIDATE_GLTF_SCRIPT, semantic_problems, validate_glb, validate_tileset

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="module")
def schema_dir() -> Path:
    return shared_path("spec/3d-tiles-1.1-schema")


def need_gltf_validator() -> None:
    ok = shutil.which("node") and (ROOT / "web/node_modules/gltf-validator").is_dir() and VALIDATE_GLTF_SCRIPT.is_file()
    if not ok:
        if os.environ.get("CI") == "true":
            pytest.fail("node and web/node_modules/gltf-validator are required under CI")
        pytest.skip("node or web/node_modules/gltf-validator missing (run npm ci in web/)")


def id_colours(n: int) -> np.ndarray:
    """(n,3) uint8: point i's index in 24 bits (r = low byte)."""
    i = np.arange(n, dtype=np.uint32)
    return np.stack([i & 255, (i >> 8) & 255, (i >> 16) & 255], axis=1).astype(np.uint8)


def colour_ids(rgb: np.ndarray) -> np.ndarray:
    c = rgb.astype(np.int64)
    return c[:, 0] | (c[:, 1] << 8) | (c[:, 2] << 16)


# ----------------------------------------------------------------------------- clouds


def uniform_box(rng: np.random.Generator) -> np.ndarray:
    return (rng.uniform(0, 1, (20_000, 3)) * [100.0, 80.0, 30.0] + [-40.0, 10.0, -5.0]).astype(np.float32)


def flat_plane(rng: np.random.Generator) -> np.ndarray:
    xy = rng.uniform(-200.0, 200.0, (15_000, 2))
    return np.column_stack([xy, np.full(15_000, 2.5)]).astype(np.float32)


def clustered(rng: np.random.Generator) -> np.ndarray:
    """Gaussian clusters of very different spreads, one of them 5 km from the origin."""
    centres = np.array([[0, 0, 0], [30, -20, 5], [4000, 3000, 12], [-60, 40, 80], [4990, 10, 1]], float)
    sigmas = np.array([0.05, 2.0, 0.5, 15.0, 0.01])
    sizes = np.array([4000, 3000, 3000, 2000, 1500])
    parts = [c + s * rng.standard_normal((k, 3)) for c, s, k in zip(centres, sigmas, sizes, strict=True)]
    return np.concatenate(parts).astype(np.float32)


CLOUDS = {
    # name: (points, max_points_per_tile)
    "uniform": (uniform_box, 1500),
    "plane": (flat_plane, 1200),
    "clustered": (clustered, 800),
    "single": (lambda rng: rng.uniform(-3, 3, (500, 3)).astype(np.float32), 60_000),
    "just_above": (lambda rng: rng.uniform(0, 50, (1001, 3)).astype(np.float32), 1000),
    "duplicates": (
        lambda rng: np.concatenate([np.tile([[7.0, -3.0, 1.25]], (2600, 1)), rng.uniform(0, 1, (50, 3))]).astype(
            np.float32
        ),
        100,
    ),
}


class Built:
    def __init__(self, name: str, xyz: np.ndarray, max_points: int, info: TilesetInfo, progress: list[float]):
        self.name = name
        self.xyz = xyz
        self.max_points = max_points
        self.info = info
        self.progress = progress
        self.doc = json.loads(info.tileset_path.read_text())
        self.dir = info.tileset_path.parent

    def tiles(self) -> list[tuple[dict, dict | None, int]]:
        """(tile, parent, depth) for every tile, parents first."""
        out = []
        stack = [(self.doc["root"], None, 0)]
        while stack:
            tile, parent, depth = stack.pop()
            out.append((tile, parent, depth))
            stack.extend((c, tile, depth + 1) for c in tile.get("children", []))
        return out

    def glbs(self) -> list[Path]:
        return sorted(self.dir.rglob("*.glb"))


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Built]:
    out = {}
    for i, (name, (make, max_points)) in enumerate(CLOUDS.items()):
        xyz = make(np.random.default_rng(100 + i))
        progress: list[float] = []
        info = write_point_tileset(
            xyz, id_colours(len(xyz)), tmp_path_factory.mktemp(name) / "ts",
            max_points_per_tile=max_points, progress=progress.append,
        )
        out[name] = Built(name, xyz, max_points, info, progress)
    return out


@pytest.fixture(scope="module")
def gltf_reports(built) -> dict[Path, dict]:
    need_gltf_validator()
    paths = [p for b in built.values() for p in b.glbs()]
    return validate_glb(paths)


# ----------------------------------------------------------------------------- GLB


def test_frames_follow_the_3d_tiles_convention():
    local = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    gl = local_to_gltf(local)
    # gltf = (x, z, -y): local up (z) is glTF up (y); local north (y) is glTF -z
    assert gl.tolist() == [[1.0, 3.0, -2.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]
    assert np.array_equal(gltf_to_local(gl), local)
    # it is a proper rotation (det +1), i.e. no mirror
    m = local_to_gltf(np.eye(3))
    assert np.isclose(np.linalg.det(m), 1.0)


def test_points_glb_layout_is_aligned_and_padded():
    rng = np.random.default_rng(1)
    pos = rng.uniform(-5, 5, (7, 3)).astype(np.float32)  # 7 points: 21 colour bytes unpadded
    rgb = rng.integers(0, 256, (7, 3), dtype=np.uint8)
    data = points_glb(pos, rgb, extras={"tile": "x"})
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(data)) and len(data) % 4 == 0
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == CHUNK_JSON and json_len % 4 == 0
    raw_json = data[20 : 20 + json_len]
    assert raw_json == raw_json.rstrip(b" ") + b" " * (len(raw_json) - len(raw_json.rstrip(b" ")))
    bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
    assert bin_type == CHUNK_BIN and bin_len % 4 == 0
    gltf, binary = read_glb(data)
    assert len(binary) == bin_len == gltf["buffers"][0]["byteLength"] == 7 * 12 + 7 * 8
    prim = gltf["meshes"][0]["primitives"][0]
    assert prim["mode"] == 0 and set(prim["attributes"]) == {"POSITION", "COLOR_0"}
    pos_acc, col_acc = (gltf["accessors"][prim["attributes"][k]] for k in ("POSITION", "COLOR_0"))
    assert col_acc["componentType"] == 5123 and col_acc["normalized"] is True and col_acc["type"] == "VEC3"
    assert gltf["bufferViews"][col_acc["bufferView"]]["byteStride"] == 8
    # COLOR_0 is linear in glTF: sRGB bytes are stored converted (sRGB 188 is linear 0.5029)
    view = gltf["bufferViews"][col_acc["bufferView"]]
    linear = np.frombuffer(binary, dtype="<u2", offset=view["byteOffset"], count=28).reshape(7, 4)
    expect = np.where(rgb / 255 <= 0.04045, rgb / 255 / 12.92, ((rgb / 255 + 0.055) / 1.055) ** 2.4)
    assert np.abs(linear[:, :3] / 65535 - expect).max() < 1e-5 and not linear[:, 3].any()
    for view in gltf["bufferViews"]:
        assert view["byteOffset"] % 4 == 0
    node = gltf["nodes"][0]
    centre = (pos.astype(np.float64).min(0) + pos.astype(np.float64).max(0)) / 2
    assert np.allclose(node["translation"], centre, atol=0) and node["extras"] == {"tile": "x"}
    rel = np.frombuffer(binary, dtype="<f4", count=21).reshape(7, 3)
    assert pos_acc["min"] == rel.min(0).tolist() and pos_acc["max"] == rel.max(0).tolist()
    back, cols = decode_points(data)
    assert np.array_equal(cols, rgb)
    assert np.abs(local_to_gltf(back) - pos).max() < 1e-6  # decode_points returns the local frame


def test_points_glb_keeps_sub_millimetre_precision_5_km_out():
    rng = np.random.default_rng(2)
    local = np.array([5000.0, -4200.0, 35.0]) + rng.uniform(-2.0, 2.0, (1000, 3))
    data = points_glb(local_to_gltf(local), None)
    back = glb_points_local(data)
    assert np.abs(back - local).max() < 1e-6
    # plain float32 coordinates 5 km out would be off by up to ~0.24 mm
    assert np.abs(local.astype(np.float32) - local).max() > 1e-4
    assert "COLOR_0" not in read_glb(data)[0]["meshes"][0]["primitives"][0]["attributes"]


def test_decode_applies_node_hierarchy():
    pos = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], dtype="<f4")
    gltf = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [
            {"children": [1], "translation": [10.0, 0.0, 0.0]},
            # 90° about glTF y, then scale 2
            {"mesh": 0, "rotation": [0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)], "scale": [2.0, 2.0, 2.0]},
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "mode": 0}]}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 2, "type": "VEC3"}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 24}],
        "buffers": [{"byteLength": 24}],
    }
    xyz_gltf = local_to_gltf(glb_points_local(assemble_glb(gltf, pos.tobytes())))
    # (1,0,0) → rotated to (0,0,-1) → scaled (0,0,-2) → translated (10,0,-2)
    assert np.allclose(xyz_gltf, [[10.0, 0.0, -2.0], [10.0, 4.0, 0.0]], atol=1e-6)


@pytest.mark.parametrize(
    "mutate, fragment",
    [
        (lambda d: b"xxxx" + d[4:], "glTF"),
        (lambda d: d[:4] + struct.pack("<I", 1) + d[8:], "version 1"),
        (lambda d: d[:-4], "truncated"),
        (lambda d: d[:8], "shorter than a GLB header"),
    ],
)
def test_read_glb_rejects_broken_files(mutate, fragment):
    data = points_glb(np.zeros((3, 3), np.float32), None)
    with pytest.raises(InputError) as err:
        read_glb(mutate(data))
    assert err.value.code == "invalid_glb" and fragment in err.value.message


def test_points_glb_rejects_bad_input():
    with pytest.raises(InputError):
        points_glb(np.zeros((0, 3), np.float32), None)
    with pytest.raises(InputError):
        points_glb(np.array([[np.nan, 0, 0]], np.float32), None)
    with pytest.raises(InputError):
        points_glb(np.zeros((2, 3), np.float32), np.zeros((2, 4), np.uint8))


# ----------------------------------------------------------------------------- tilesets


@pytest.mark.parametrize("name", list(CLOUDS))
def test_tileset_passes_schema_and_semantic_validation(built, schema_dir, name):
    assert validate_tileset(built[name].info.tileset_path, schema_dir) == []


def test_every_glb_passes_the_khronos_validator_with_no_warnings(built, gltf_reports):
    assert len(gltf_reports) == sum(b.info.tiles for b in built.values())
    bad = {str(p): r for p, r in gltf_reports.items() if r["errors"] or r["warnings"]}
    assert bad == {}
    assert all("messages" in r for r in gltf_reports.values())


@pytest.mark.parametrize("name", list(CLOUDS))
def test_every_point_is_in_exactly_one_tile(built, name):
    b = built[name]
    seen = np.zeros(len(b.xyz), dtype=np.int64)
    total = 0
    for tile, _, _ in b.tiles():
        xyz, rgb = decode_points((b.dir / tile["content"]["uri"]).read_bytes())
        ids = colour_ids(rgb)
        assert 1 <= len(ids) <= b.max_points
        np.add.at(seen, ids, 1)
        assert np.abs(xyz - b.xyz[ids].astype(np.float64)).max() < 1e-3
        total += len(ids)
    assert total == len(b.xyz) == b.info.points
    assert np.array_equal(seen, np.ones(len(b.xyz), dtype=np.int64))


@pytest.mark.parametrize("name", list(CLOUDS))
def test_tileset_structure(built, name):
    b = built[name]
    doc = b.doc
    assert doc["asset"]["version"] == "1.1" and doc["asset"]["generator"].startswith("navtiles ")
    root = doc["root"]
    assert root["refine"] == "ADD" and "transform" not in root
    assert doc["geometricError"] >= root["geometricError"]
    tiles = b.tiles()
    assert b.info.tiles == len(tiles) == len(b.glbs())
    assert b.info.depth == max(d for _, _, d in tiles)
    files = [b.info.tileset_path, *b.glbs()]
    assert b.info.bytes == sum(p.stat().st_size for p in files)
    uris = [t["content"]["uri"] for t, _, _ in tiles]
    assert len(set(uris)) == len(uris) and all(u.startswith("content/") and not Path(u).is_absolute() for u in uris)
    for tile, parent, _ in tiles:
        children = tile.get("children", [])
        if children:
            assert tile["geometricError"] > 0
        else:
            assert tile["geometricError"] == 0
        if parent is not None:
            assert tile["geometricError"] <= parent["geometricError"]
            assert "refine" not in tile
        # the content box is the AABB of the tile's points grown by the pad, axis-aligned
        xyz = glb_points_local((b.dir / tile["content"]["uri"]).read_bytes())
        box = np.asarray(tile["content"]["boundingVolume"]["box"])
        assert np.count_nonzero(box[3:][[1, 2, 3, 5, 6, 7]]) == 0
        lo, hi = box[:3] - box[[3, 7, 11]], box[:3] + box[[3, 7, 11]]
        assert np.allclose(lo, xyz.min(0) - BOX_PAD_M, atol=2e-4) and np.allclose(hi, xyz.max(0) + BOX_PAD_M, atol=2e-4)
        # the tile box is exactly its content and its children's boxes, grown by the pad
        tbox = np.asarray(tile["boundingVolume"]["box"])
        want_lo, want_hi = lo.copy(), hi.copy()
        for c in children:
            cb = np.asarray(c["boundingVolume"]["box"])
            want_lo = np.minimum(want_lo, cb[:3] - cb[[3, 7, 11]] - BOX_PAD_M)
            want_hi = np.maximum(want_hi, cb[:3] + cb[[3, 7, 11]] + BOX_PAD_M)
        assert np.allclose(tbox[:3] - tbox[[3, 7, 11]], want_lo, atol=1e-9)
        assert np.allclose(tbox[:3] + tbox[[3, 7, 11]], want_hi, atol=1e-9)


def test_progress_is_monotone_and_ends_at_one(built):
    for b in built.values():
        p = b.progress
        assert p and p[-1] == 1.0 and all(0.0 <= v <= 1.0 for v in p) and p == sorted(p)


def test_single_tile_and_just_above_the_limit(built):
    single = built["single"]
    assert single.info.tiles == 1 and single.info.depth == 0
    assert single.doc["root"]["geometricError"] == 0 and "children" not in single.doc["root"]
    above = built["just_above"]
    root = above.doc["root"]
    assert above.info.tiles == 2 and above.info.depth == 1 and len(root["children"]) == 1
    assert len(glb_points_local((above.dir / root["content"]["uri"]).read_bytes())) == 1000
    assert len(glb_points_local((above.dir / root["children"][0]["content"]["uri"]).read_bytes())) == 1


def test_duplicates_beyond_the_finest_cell_become_extra_leaves(built):
    b = built["duplicates"]
    depths = [d for _, _, d in b.tiles()]
    # 2600 equal points, 100 per tile: 22 octree levels hold 2200 of them at most, the rest
    # split the finest cell into extra leaves one level further down
    assert max(depths) == MORTON_BITS + 1
    assert any("-" in Path(t["content"]["uri"]).stem for t, _, _ in b.tiles())


def test_root_sample_is_evenly_spread(built):
    """The root of the flat plane shows 1200 of 15 000 points; on an 8x8 grid over the plane
    every cell gets close to its share (a Morton-order prefix or a clumped pick would not)."""
    b = built["plane"]
    pts = glb_points_local((b.dir / b.doc["root"]["content"]["uri"]).read_bytes())
    hist, _, _ = np.histogram2d(pts[:, 0], pts[:, 1], bins=8, range=[[-200, 200], [-200, 200]])
    assert hist.sum() == 1200
    assert hist.min() >= 0.6 * hist.mean() and hist.max() <= 1.4 * hist.mean()


def test_plane_boxes_are_not_degenerate(built):
    for tile, _, _ in built["plane"].tiles():
        half_z = tile["boundingVolume"]["box"][11]
        assert half_z >= BOX_PAD_M * 0.999


@pytest.mark.parametrize("dims", [2, 3])
def test_geometric_error_shrinks_by_powers_of_two_for_uniform_data(dims):
    """The error is a cell diagonal of the sampling grid: it halves (or quarters, when a child's
    sample completes two grid levels at once) from a node to each inner child."""
    rng = np.random.default_rng(5)
    xyz = rng.uniform(0, 64.0, (60_000, 3))
    if dims == 2:
        xyz[:, 2] = 0.0
    plan = plan_tiles(xyz, 400)
    inner = np.flatnonzero(plan.geometric_error > 0)
    child = inner[inner > 0]
    ratio = plan.geometric_error[child] / plan.geometric_error[plan.parent[child]]
    assert ratio.size > 50
    assert np.all(np.isclose(ratio, 0.5) | np.isclose(ratio, 0.25))
    assert np.isclose(ratio, 0.5).mean() > 0.1
    # the root's error is the diagonal of a cell of the finest grid level its 400 points
    # complete: 1+8+64 cells up to level 2 in 3D, 1+4+16+64+256 up to level 4 in 2D
    side = float((xyz.max(0) - xyz.min(0)).max())
    complete = 2 if dims == 3 else 4
    assert np.isclose(plan.geometric_error[0], np.sqrt(3.0) * side / 2**complete)


def _min_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a),) distance from each row of a to the nearest row of b."""
    out = np.zeros(len(a))
    for s in range(0, len(a), 512):
        d = ((a[s : s + 512, None, :] - b[None, :, :]) ** 2).sum(-1)
        out[s : s + 512] = np.sqrt(d.min(1))
    return out


@pytest.mark.parametrize("make", [uniform_box, clustered], ids=["uniform", "clustered"])
def test_geometric_error_bounds_the_distance_to_a_shown_point(make):
    """With ADD refinement, a tile drawn without its children shows its ancestors' and its own
    points; every point of its subtree not shown lies within its geometricError of a shown one."""
    xyz = make(np.random.default_rng(9))[::5].astype(np.float64)
    plan = plan_tiles(xyz, 150)
    counts = plan.counts()
    shown_by: list[np.ndarray] = []
    subtree: dict[int, list[int]] = {t: [] for t in range(plan.tiles)}
    for t in range(plan.tiles - 1, -1, -1):
        if plan.parent[t] >= 0:
            subtree[int(plan.parent[t])] += [t] + subtree[t]
    checked = 0
    for t in range(plan.tiles):
        own = plan.members[plan.offsets[t] : plan.offsets[t] + counts[t]]
        shown = own if plan.parent[t] < 0 else np.concatenate([shown_by[plan.parent[t]], own])
        shown_by.append(shown)
        hidden = [plan.members[plan.offsets[c] : plan.offsets[c + 1]] for c in subtree[t]]
        if not hidden:
            continue
        hidden_pts = xyz[np.concatenate(hidden)]
        assert _min_dist(hidden_pts, xyz[shown]).max() <= plan.geometric_error[t] * (1 + 1e-6)
        checked += 1
    assert checked >= 5


def test_same_input_gives_the_same_tileset(tmp_path):
    xyz = clustered(np.random.default_rng(3))
    a = write_point_tileset(xyz, None, tmp_path / "a", max_points_per_tile=700)
    b = write_point_tileset(xyz.copy(), None, tmp_path / "b", max_points_per_tile=700)
    assert a.tileset_path.read_bytes() == b.tileset_path.read_bytes()
    for pa in sorted((tmp_path / "a").rglob("*.glb")):
        assert pa.read_bytes() == (tmp_path / "b" / pa.relative_to(tmp_path / "a")).read_bytes()


def test_colourless_tiles_hold_the_same_points(built, tmp_path):
    b = built["clustered"]
    info = write_point_tileset(b.xyz, None, tmp_path / "nc", max_points_per_tile=b.max_points)
    assert info.tiles == b.info.tiles
    for pa in b.glbs():
        plain = (tmp_path / "nc" / pa.relative_to(b.dir)).read_bytes()
        assert "COLOR_0" not in read_glb(plain)[0]["meshes"][0]["primitives"][0]["attributes"]
        assert np.array_equal(glb_points_local(plain), glb_points_local(pa.read_bytes()))


def test_georeferenced_root_transform(tmp_path, schema_dir):
    # east-north-up at 52°N 4.36°E placed in ECEF (column-major)
    lat, lon = np.radians(52.0), np.radians(4.36)
    east = [-np.sin(lon), np.cos(lon), 0.0]
    north = [-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)]
    up = [np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)]
    origin = 6_378_137.0 * np.array(up)
    m = [*east, 0.0, *north, 0.0, *up, 0.0, *origin, 1.0]
    info = write_point_tileset(uniform_box(np.random.default_rng(4)), None, tmp_path / "g",
                               max_points_per_tile=3000, georef_transform=m)
    doc = json.loads(info.tileset_path.read_text())
    assert doc["root"]["transform"] == [float(v) for v in m]
    assert validate_tileset(info.tileset_path, schema_dir) == []


@pytest.mark.parametrize(
    "xyz, rgb, kwargs, code",
    [
        (np.zeros((0, 3), np.float32), None, {}, "empty_point_cloud"),
        (np.array([[0, 0, np.inf]], np.float32), None, {}, "invalid_points"),
        (np.zeros((4, 2), np.float32), None, {}, "invalid_points"),
        (np.zeros((4, 3), np.float32), np.zeros((3, 3), np.uint8), {}, "invalid_colors"),
        (np.zeros((4, 3), np.float32), np.zeros((4, 3), np.float32), {}, "invalid_colors"),
        (np.zeros((4, 3), np.float32), None, {"max_points_per_tile": 0}, "invalid_parameter"),
        (np.zeros((4, 3), np.float32), None, {"georef_transform": [1.0] * 15}, "invalid_parameter"),
    ],
)
def test_write_rejects_unusable_input(tmp_path, xyz, rgb, kwargs, code):
    with pytest.raises(InputError) as err:
        write_point_tileset(xyz, rgb, tmp_path / "t", **kwargs)
    assert err.value.code == code and err.value.message
    assert not (tmp_path / "t" / "tileset.json").exists()


def test_write_refuses_a_directory_with_a_tileset(tmp_path):
    write_point_tileset(np.zeros((3, 3), np.float32), None, tmp_path / "t")
    with pytest.raises(ConflictError) as err:
        write_point_tileset(np.zeros((3, 3), np.float32), None, tmp_path / "t")
    assert err.value.code == "tileset_exists"


# ----------------------------------------------------------------------------- validator negatives


@pytest.fixture
def valid_copy(built, tmp_path) -> tuple[Path, dict]:
    src = built["uniform"].dir
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    path = dst / "tileset.json"
    return path, json.loads(path.read_text())


def _first_parent_with_children(doc: dict) -> tuple[dict, dict]:
    root = doc["root"]
    return root, root["children"][0]


def _write(path: Path, doc: dict) -> None:
    path.write_text(json.dumps(doc))


def test_baseline_copy_is_valid(valid_copy, schema_dir):
    path, doc = valid_copy
    assert validate_tileset(path, schema_dir) == []


def test_validator_catches_child_box_outside_parent(valid_copy, schema_dir):
    path, doc = valid_copy
    _, child = _first_parent_with_children(doc)
    stack = [child]
    while stack:  # move the child's whole subtree, so only the child-in-root rule breaks
        tile = stack.pop()
        tile["boundingVolume"]["box"][0] += 500.0
        tile["content"]["boundingVolume"]["box"][0] += 500.0
        stack.extend(tile.get("children", []))
    _write(path, doc)
    problems = validate_tileset(path, schema_dir)
    assert problems == ["root/children/0: boundingVolume is not inside its parent's boundingVolume"]


def test_validator_catches_a_slightly_larger_child(valid_copy, schema_dir):
    path, doc = valid_copy
    root, child = _first_parent_with_children(doc)
    box = root["boundingVolume"]["box"]
    child["boundingVolume"]["box"] = box[:3] + [box[3] * 1.001] + box[4:]
    _write(path, doc)
    assert "root/children/0: boundingVolume is not inside its parent's boundingVolume" in validate_tileset(
        path, schema_dir
    )


def test_validator_catches_increasing_geometric_error(valid_copy, schema_dir):
    path, doc = valid_copy
    root, child = _first_parent_with_children(doc)
    child["geometricError"] = root["geometricError"] * 2
    _write(path, doc)
    assert validate_tileset(path, schema_dir) == [
        f"root/children/0: geometricError {root['geometricError'] * 2} is larger than its parent's "
        f"{root['geometricError']}"
    ]


def test_validator_catches_root_error_above_tileset_error(valid_copy, schema_dir):
    path, doc = valid_copy
    doc["geometricError"] = doc["root"]["geometricError"] / 2
    _write(path, doc)
    problems = validate_tileset(path, schema_dir)
    assert len(problems) == 1 and "exceeds the tileset's geometricError" in problems[0]


def test_validator_catches_missing_refine(valid_copy, schema_dir):
    path, doc = valid_copy
    del doc["root"]["refine"]
    _write(path, doc)
    assert validate_tileset(path, schema_dir) == ["root: refine must be given on the root tile (ADD or REPLACE)"]


def test_validator_catches_unknown_refine(valid_copy, schema_dir):
    path, doc = valid_copy
    doc["root"]["children"][0]["refine"] = "MERGE"
    _write(path, doc)
    assert validate_tileset(path, schema_dir) == ["root/children/0: refine 'MERGE' is neither ADD nor REPLACE"]


def test_validator_catches_missing_content_file(valid_copy, schema_dir):
    path, doc = valid_copy
    uri = doc["root"]["children"][0]["content"]["uri"]
    (path.parent / uri).unlink()
    problems = validate_tileset(path, schema_dir)
    assert len(problems) == 1 and problems[0].startswith(f"root/children/0/content: content '{uri}' does not exist")


def test_validator_catches_truncated_glb(valid_copy, schema_dir):
    path, doc = valid_copy
    glb = path.parent / doc["root"]["content"]["uri"]
    glb.write_bytes(glb.read_bytes()[:-8])
    problems = validate_tileset(path, schema_dir)
    assert len(problems) == 1 and "differs from the file size" in problems[0]


def test_validator_catches_content_box_outside_tile(valid_copy, schema_dir):
    path, doc = valid_copy
    doc["root"]["content"]["boundingVolume"]["box"][2] += 1000.0
    _write(path, doc)
    assert validate_tileset(path, schema_dir) == [
        "root/content: content boundingVolume is not inside the tile's boundingVolume"
    ]


def test_validator_catches_degenerate_box(valid_copy, schema_dir):
    path, doc = valid_copy
    leaf = doc["root"]
    while leaf.get("children"):
        leaf = leaf["children"][-1]
    leaf["boundingVolume"]["box"][11] = 0.0
    leaf["content"]["boundingVolume"]["box"][11] = 0.0
    _write(path, doc)
    problems = validate_tileset(path, schema_dir)
    assert len(problems) == 2 and all("zero-length half-axis" in p for p in problems)


def test_validator_catches_schema_violations(valid_copy, schema_dir):
    path, doc = valid_copy
    broken = copy.deepcopy(doc)
    del broken["asset"]["version"]
    _write(path, broken)
    assert validate_tileset(path, schema_dir) == ["schema: asset: 'version' is a required property"]
    broken = copy.deepcopy(doc)
    broken["root"]["children"][0]["boundingVolume"]["box"] = [0.0] * 11
    broken["root"]["geometricError"] = -1
    _write(path, broken)
    problems = validate_tileset(path, schema_dir)
    assert any(p.startswith("schema: root/children/0/boundingVolume/box:") for p in problems)
    assert any(p.startswith("schema: root/geometricError:") for p in problems)
    path.write_text("{not json")
    assert validate_tileset(path, schema_dir)[0].endswith(
        "is not valid JSON: Expecting property name enclosed in double quotes: line 1 column 2 (char 1)"
    )


def test_validator_other_rules(valid_copy, schema_dir):
    path, doc = valid_copy
    doc["extensionsRequired"] = ["EXT_example"]
    doc["extensionsUsed"] = ["EXT_other"]
    doc["root"]["children"][0]["contents"] = [{"uri": doc["root"]["children"][0]["content"]["uri"]}]
    doc["asset"]["version"] = "2.0"
    _write(path, doc)
    problems = validate_tileset(path, schema_dir)
    assert "extensionsRequired names 'EXT_example', which extensionsUsed lacks" in problems
    assert "root/children/0: a tile has either content or contents, not both" in problems
    assert "asset.version '2.0' is not a 3D Tiles version ('1.0', '1.1')" in problems


def _tile(box: list[float], error: float, **extra) -> dict:
    return {"boundingVolume": {"box": box}, "geometricError": error, **extra}


def test_containment_follows_tile_transforms(tmp_path):
    unit = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    parent_box = [0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 10.0]
    shift = lambda dx: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, dx, 0, 0, 1]  # noqa: E731
    # rotation of 90° about z then scale 3 (column-major)
    rot_scale = [0, 3, 0, 0, -3, 0, 0, 0, 0, 0, 3, 0, 0, 0, 0, 1]

    def doc(child: dict) -> dict:
        return {"asset": {"version": "1.1"}, "geometricError": 10,
                "root": _tile(parent_box, 5, refine="ADD", children=[child])}

    assert semantic_problems(doc(_tile(unit, 1, transform=shift(8.5))), tmp_path) == []
    assert semantic_problems(doc(_tile(unit, 1, transform=shift(9.5))), tmp_path) == [
        "root/children/0: boundingVolume is not inside its parent's boundingVolume"
    ]
    assert semantic_problems(doc(_tile(unit, 1, transform=rot_scale)), tmp_path) == []
    big = [0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert semantic_problems(doc(_tile(big, 1, transform=rot_scale)), tmp_path) != []
    singular = [1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    assert "root/children/0: transform is singular" in semantic_problems(
        doc(_tile(unit, 1, transform=singular)), tmp_path
    )


def test_containment_of_spheres_regions_and_rotated_boxes(tmp_path):
    def doc(parent_bv: dict, child_bv: dict) -> dict:
        return {"asset": {"version": "1.1"}, "geometricError": 10,
                "root": {"boundingVolume": parent_bv, "geometricError": 5, "refine": "REPLACE",
                         "children": [{"boundingVolume": child_bv, "geometricError": 1}]}}

    outside = ["root/children/0: boundingVolume is not inside its parent's boundingVolume"]
    sphere = {"sphere": [0.0, 0.0, 0.0, 10.0]}
    assert semantic_problems(doc(sphere, {"sphere": [5.0, 0.0, 0.0, 5.0]}), tmp_path) == []
    assert semantic_problems(doc(sphere, {"sphere": [5.0, 0.0, 0.0, 5.1]}), tmp_path) == outside
    cube = {"box": [0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 5.0]}  # corners at 8.66
    assert semantic_problems(doc(sphere, cube), tmp_path) == []
    assert semantic_problems(doc({"sphere": [0.0, 0.0, 0.0, 8.6]}, cube), tmp_path) == outside
    assert semantic_problems(doc(cube, {"sphere": [1.0, 1.0, 1.0, 4.0]}), tmp_path) == []
    assert semantic_problems(doc(cube, {"sphere": [1.5, 0.0, 0.0, 4.0]}), tmp_path) == outside
    # a box rotated 45° about z, half-extent 5/√2 along its axes, fits the cube exactly
    h = 5.0 / np.sqrt(2.0) / np.sqrt(2.0)
    diamond = {"box": [0.0, 0.0, 0.0, h, h, 0.0, -h, h, 0.0, 0.0, 0.0, 5.0]}
    assert semantic_problems(doc(cube, diamond), tmp_path) == []
    fat = {"box": [0.0, 0.0, 0.0, h * 1.01, h * 1.01, 0.0, -h, h, 0.0, 0.0, 0.0, 5.0]}
    assert semantic_problems(doc(cube, fat), tmp_path) == outside
    region = {"region": [0.07, 0.9, 0.08, 0.91, -10.0, 100.0]}
    assert semantic_problems(doc(region, {"region": [0.071, 0.901, 0.079, 0.909, 0.0, 50.0]}), tmp_path) == []
    assert semantic_problems(doc(region, {"region": [0.071, 0.901, 0.081, 0.909, 0.0, 50.0]}), tmp_path) == outside
    across = {"region": [3.1, 0.0, -3.1, 0.1, 0.0, 1.0]}  # crosses the antimeridian
    assert semantic_problems(doc(across, {"region": [3.12, 0.01, -3.13, 0.02, 0.0, 1.0]}), tmp_path) == []
    assert semantic_problems(doc(across, {"region": [3.0, 0.01, 3.05, 0.02, 0.0, 1.0]}), tmp_path) == outside


def test_gltf_validator_reports_a_broken_glb(tmp_path):
    need_gltf_validator()
    good = tmp_path / "good.glb"
    good.write_bytes(points_glb(np.array([[0, 0, 0], [1, 2, 3]], np.float32), None))
    gltf, binary = read_glb(good.read_bytes())
    gltf["accessors"][0]["max"] = [5.0, 5.0, 5.0]
    bad = tmp_path / "bad.glb"
    bad.write_bytes(assemble_glb(gltf, binary))
    reports = validate_glb([good, bad])
    assert reports[good]["errors"] == 0 and reports[good]["warnings"] == 0
    assert reports[bad]["errors"] >= 1
    assert {m["code"] for m in reports[bad]["messages"]} >= {"ACCESSOR_MAX_MISMATCH"}


# ----------------------------------------------------------------------------- property test

cloud_shapes = st.sampled_from(["uniform", "flat", "line", "clumps", "dupes"])


def random_cloud(shape: str, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if shape == "uniform":
        xyz = rng.uniform(-50, 50, (n, 3))
    elif shape == "flat":
        xyz = np.column_stack([rng.uniform(0, 300, (n, 2)), np.zeros(n)])
    elif shape == "line":
        xyz = np.outer(rng.uniform(0, 1, n), [3.0, -4.0, 0.5]) + 1000.0
    elif shape == "clumps":
        xyz = rng.choice([-1000.0, 0.0, 2000.0], (n, 3)) + rng.standard_normal((n, 3)) * 0.01
    else:
        xyz = rng.choice(np.arange(3.0), (n, 3))
    return xyz.astype(np.float32)


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(shape=cloud_shapes, n=st.integers(1, 600), max_points=st.integers(1, 80), seed=st.integers(0, 2**16))
def test_property_random_clouds(shape, n, max_points, seed):
    schema = SHARED / "spec/3d-tiles-1.1-schema"
    xyz = random_cloud(shape, n, seed)
    with tempfile.TemporaryDirectory() as tmp:
        info = write_point_tileset(xyz, id_colours(n), Path(tmp) / "t", max_points_per_tile=max_points)
        if schema.is_dir():
            assert validate_tileset(info.tileset_path, schema) == []
        doc = json.loads(info.tileset_path.read_text())
        seen = np.zeros(n, dtype=np.int64)
        stack = [(doc["root"], np.inf)]
        tiles = 0
        while stack:
            tile, parent_error = stack.pop()
            tiles += 1
            assert tile["geometricError"] <= parent_error
            pts, rgb = decode_points((info.tileset_path.parent / tile["content"]["uri"]).read_bytes())
            ids = colour_ids(rgb)
            assert 1 <= len(ids) <= max_points
            assert np.abs(pts - xyz[ids]).max() < 1e-3
            np.add.at(seen, ids, 1)
            stack.extend((c, tile["geometricError"]) for c in tile.get("children", []))
        assert tiles == info.tiles and np.array_equal(seen, np.ones(n, dtype=np.int64))


# ----------------------------------------------------------------------------- real data


def test_real_aerial_lidar_tiles_validate(tmp_path, schema_dir):
    laspy = pytest.importorskip("laspy")
    las = laspy.read(shared_path("data/realworld/ahn3_cropped_1.laz"))
    xyz = np.column_stack([las.x, las.y, las.z])
    local = (xyz - xyz.min(0)).astype(np.float32)
    info = write_point_tileset(local, None, tmp_path / "ahn", max_points_per_tile=60_000)
    assert info.points == 640_510 and info.tiles >= 11
    assert validate_tileset(info.tileset_path, schema_dir) == []
    need_gltf_validator()
    reports = validate_glb(sorted((tmp_path / "ahn").rglob("*.glb")))
    assert len(reports) == info.tiles
    assert all(r["errors"] == 0 and r["warnings"] == 0 for r in reports.values())
    total = sum(len(glb_points_local(p.read_bytes())) for p in reports)
    assert total == 640_510
