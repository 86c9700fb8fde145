"""Mesh GLBs (tiles/meshes.py) and the map tileset of planar meshes + points (tiles/mesh_tileset.py)."""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from schemas.errors import ConflictError, InputError
from tiles.glb import read_glb
from tiles.mesh_tileset import MeshTilingParams, write_map_tileset
from tiles.meshes import decode_meshes, mesh_glb
from tiles.tileset import write_point_tileset
from tiles.validate import validate_glb, validate_tileset
from workers.democity import CityParams, generate_city
from workers.meshes import LODS, FeatureMesh, plane_meshes, residual_meshes, truth_planes

ROOT = Path(__file__).resolve().parent.parent
SCHEMA_DIR = ROOT.parent / "shared" / "spec" / "3d-tiles-1.1-schema"


def schema_dir() -> Path:
    if not SCHEMA_DIR.is_dir():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{SCHEMA_DIR} is missing: CI needs ../shared beside the checkout")
        pytest.skip(f"{SCHEMA_DIR} is not here (../shared beside the checkout holds the 3D Tiles schemas)")
    return SCHEMA_DIR


@lru_cache(maxsize=1)
def city():
    """The demo city (300 k points, local frame), its noisy raster plane outlines and residual pieces."""
    from test_meshes import raster_plane

    c = generate_city(CityParams(points=300_000))
    xyz = c.xyz - np.asarray(c.truth["frame_origin"])
    rng = np.random.default_rng(21)
    planes = [raster_plane(p, 0.2 if p.area < 5000 else 0.5, rng) for p in truth_planes(c.truth)]
    meshes = plane_meshes(planes)
    residual = residual_meshes(xyz[c.labels < 0])
    return xyz, c.rgb, meshes, residual


def assert_clean(reports: dict) -> None:
    for path, r in reports.items():
        assert r["errors"] == 0 and r["warnings"] == 0, (path, r["messages"][:5])


# ----------------------------------------------------------------------------------------------
# GLB


def test_glb_round_trip_and_khronos_validator(tmp_path):
    _, _, meshes, residual = city()
    items = [m[lod] for m in list(meshes.values())[:40] for lod in LODS] + [p["coarse"] for p in residual.pieces[:10]]
    far = np.array([5000.0, -4000.0, 80.0])
    shifted = [FeatureMesh(m.feature, m.lod, m.vertices + far, m.faces, m.hausdorff_m, m.outline_error_m)
               for m in items[:12]]
    for name, group in (("near", items), ("far", shifted)):
        data = mesh_glb(group)
        decoded = decode_meshes(data)
        assert len(decoded) == len(group)
        for (extras, v, f), m in zip(decoded, group, strict=True):
            assert extras == {"feature": m.feature, "lod": m.lod}
            assert np.array_equal(f, m.faces)
            assert np.abs(v - m.vertices).max() < 1e-4
        (tmp_path / f"{name}.glb").write_bytes(data)
    gltf, _ = read_glb((tmp_path / "near.glb").read_bytes())
    prims = [mesh["primitives"][0] for mesh in gltf["meshes"]]
    assert all(p["mode"] == 4 for p in prims)
    planar = [p for p, m in zip(prims, items, strict=True) if m.feature >= 0]
    assert all("NORMAL" in p["attributes"] for p in planar)
    assert all(gltf["materials"][p["material"]]["doubleSided"] is False for p in prims)
    reports = validate_glb(sorted(tmp_path.glob("*.glb")))
    assert_clean(reports)
    assert all(r["infos"] == 0 and r["hints"] == 0 for r in reports.values())


def test_normals_match_the_faces():
    _, _, meshes, _ = city()
    m = next(iter(meshes.values()))["medium"]
    gltf, binary = read_glb(mesh_glb([m]))
    acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["NORMAL"]]
    view = gltf["bufferViews"][acc["bufferView"]]
    n_gltf = np.frombuffer(binary, "<f4", 3 * acc["count"], view.get("byteOffset", 0) + acc.get("byteOffset", 0))
    n_local = np.array([n_gltf[0], -n_gltf[2], n_gltf[1]], dtype=np.float64)  # glTF y-up -> z-up
    a, b, c = (m.vertices[m.faces[:, k]] for k in range(3))
    face_n = np.cross(b - a, c - a)
    face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
    assert (face_n @ n_local).min() > 1 - 1e-6


def test_large_meshes_use_32_bit_indices(tmp_path):
    k = 300  # a 300 x 300 vertex grid on the plane z = 2
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    v = np.column_stack([i.ravel() * 0.1, j.ravel() * 0.1, np.full(k * k, 2.0)])
    q = (i[:-1, :-1] * k + j[:-1, :-1]).ravel()
    f = np.concatenate([np.column_stack([q, q + k, q + 1]), np.column_stack([q + 1, q + k, q + k + 1])]).astype(np.int32)
    m = FeatureMesh(7, "fine", v, f, 0.0, 0.0)
    data = mesh_glb([m])
    gltf, _ = read_glb(data)
    assert gltf["accessors"][gltf["meshes"][0]["primitives"][0]["indices"]]["componentType"] == 5125
    (extras, dv, df), = decode_meshes(data)
    assert np.array_equal(df, f) and np.abs(dv - v).max() < 1e-4
    (tmp_path / "big.glb").write_bytes(data)
    assert_clean(validate_glb([tmp_path / "big.glb"]))


def test_glb_rejects_bad_meshes():
    v = np.zeros((3, 3))
    with pytest.raises(InputError):
        mesh_glb([])
    with pytest.raises(InputError):
        mesh_glb([FeatureMesh(1, "fine", v, np.array([[0, 1, 3]], np.int32), 0.0, 0.0)])
    with pytest.raises(InputError):
        mesh_glb([FeatureMesh(1, "fine", np.full((3, 3), np.nan), np.array([[0, 1, 2]], np.int32), 0.0, 0.0)])


# ----------------------------------------------------------------------------------------------
# tileset


def tiles_of(tile: dict, depth: int = 0):
    yield tile, depth
    for c in tile.get("children", []):
        yield from tiles_of(c, depth + 1)


def box_bounds(box: list[float]) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(box)
    reach = np.abs(b[3:].reshape(3, 3)).sum(axis=0)
    return b[:3] - reach, b[:3] + reach


@pytest.fixture(scope="module")
def map_tileset(tmp_path_factory):
    xyz, rgb, meshes, residual = city()
    out = tmp_path_factory.mktemp("map")
    write_point_tileset(xyz.astype(np.float32), rgb, out / "points")
    fractions = []
    info = write_map_tileset(out, meshes, point_tileset_dir=out / "points", residual=residual.pieces,
                             progress=fractions.append, params=MeshTilingParams(max_side_m=(120.0, 60.0, 20.0)))
    return out, info, fractions, meshes, residual


def test_map_tileset_is_valid(map_tileset):
    out, info, fractions, _, _ = map_tileset
    assert validate_tileset(info.tileset_path, schema_dir()) == []
    reports = validate_glb(sorted((out / "mesh").rglob("*.glb")))
    assert len(reports) == info.tiles == sum(info.lod_tiles.values())
    assert_clean(reports)
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert info.bytes == info.tileset_path.stat().st_size + sum(p.stat().st_size for p in (out / "mesh").rglob("*.glb"))


def recorded_error(extras: dict, v: np.ndarray, meshes: dict, residual) -> float:
    """The Hausdorff error recorded for a decoded mesh (residual pieces are found by their vertices)."""
    if extras["feature"] >= 0:
        return meshes[extras["feature"]][extras["lod"]].hausdorff_m
    for p in residual.pieces:
        m = p[extras["lod"]]
        if len(m.vertices) == len(v) and np.abs(m.vertices - v).max() < 1e-4:
            return m.hausdorff_m
    raise AssertionError("a residual mesh in the tileset matches no piece")


def test_map_tileset_refines_coarse_to_fine(map_tileset):
    out, info, _, meshes, residual = map_tileset
    doc = json.loads(info.tileset_path.read_text())
    root = doc["root"]
    assert root["refine"] == "ADD" and len(root["children"]) == 2
    mesh_root, points = root["children"]
    assert points["content"]["uri"] == "points/tileset.json" == info.points_uri
    assert mesh_root["refine"] == "REPLACE" and "content" not in mesh_root
    assert doc["geometricError"] == root["geometricError"] >= max(mesh_root["geometricError"], points["geometricError"])
    n_items = len(meshes) + len(residual.pieces)
    features: dict[str, list[int]] = {lod: [] for lod in LODS}
    tiles_per_level = dict.fromkeys(LODS, 0)

    def decoded(tile: dict) -> list:
        return decode_meshes((out / tile["content"]["uri"]).read_bytes())

    for coarse in mesh_root["children"]:
        for tile, depth in tiles_of(coarse):
            lod = LODS[2 - depth]  # coarse right below the mesh root, medium below, fine in the leaves
            assert tile["content"]["uri"].startswith(f"mesh/{lod}/")
            tiles_per_level[lod] += 1
            content = decoded(tile)
            assert all(e["lod"] == lod for e, _, _ in content)
            features[lod] += [e["feature"] for e, _, _ in content]
            lo, hi = box_bounds(tile["content"]["boundingVolume"]["box"])
            for _, v, _ in content:  # the content box holds the decoded vertices
                assert np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)
            if lod == "fine":
                assert tile["geometricError"] == 0 and "children" not in tile
                continue
            own = max(recorded_error(e, v, meshes, residual) for e, v, _ in content)
            kids = tile["children"]
            assert tile["refine"] == "REPLACE"
            assert tile["geometricError"] == max([own] + [c["geometricError"] for c in kids])
            # REPLACE: the children hold exactly the tile's features, at the next finer LOD
            child_features = sorted(e["feature"] for c in kids for e, _, _ in decoded(c))
            assert child_features == sorted(e["feature"] for e, _, _ in content)
    for lod in LODS:  # every feature exactly once per level
        assert len(features[lod]) == n_items
        assert sorted(f for f in features[lod] if f >= 0) == sorted(meshes)
        assert tiles_per_level[lod] == info.lod_tiles[lod]
    assert tiles_per_level["coarse"] < tiles_per_level["medium"] < tiles_per_level["fine"]
    assert info.lod_faces["coarse"] < info.lod_faces["medium"] < info.lod_faces["fine"]
    assert info.lod_bytes["coarse"] < info.lod_bytes["medium"] < info.lod_bytes["fine"]


def test_tileset_without_points_and_with_georef(tmp_path):
    _, _, meshes, _ = city()
    small = dict(list(meshes.items())[:30])
    georef = [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 1_200_000.0, -4_700_000.0, 4_100_000.0, 1.0]
    info = write_map_tileset(tmp_path / "t", small, georef_transform=georef)
    doc = json.loads(info.tileset_path.read_text())
    assert doc["root"]["refine"] == "REPLACE" and doc["root"]["transform"] == georef
    assert info.points_uri is None and info.features == 30
    assert validate_tileset(info.tileset_path, schema_dir()) == []
    with pytest.raises(ConflictError):
        write_map_tileset(tmp_path / "t", small)


def test_tileset_rejects_bad_input(tmp_path):
    _, _, meshes, _ = city()
    one = {k: meshes[k] for k in list(meshes)[:1]}
    with pytest.raises(InputError) as e:
        write_map_tileset(tmp_path / "a", {})
    assert e.value.code == "empty_tileset"
    with pytest.raises(InputError) as e:
        write_map_tileset(tmp_path / "b", {1: {"fine": one[next(iter(one))]["fine"]}})
    assert e.value.code == "invalid_meshes"
    pts = np.random.default_rng(0).uniform(0, 10, (1000, 3)).astype(np.float32)
    write_point_tileset(pts, None, tmp_path / "p", georef_transform=[1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 5, 5, 5, 1])
    with pytest.raises(InputError) as e:
        write_map_tileset(tmp_path / "c", one, point_tileset_dir=tmp_path / "p")
    assert e.value.code == "invalid_point_tileset"
    with pytest.raises(InputError):
        write_map_tileset(tmp_path / "d", one, point_tileset_dir=tmp_path / "missing")
