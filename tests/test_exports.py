"""The exports of a built map: its whole mesh at every LOD as one GLB (validator-clean, in the local and
the ECEF frame) and as OBJ, its tileset as one zip another host can serve, and ``navtiles export``.

The map is the seeded 100 m × 80 m demo city, uploaded and built once per module (no navigation stages:
the exports do not need them); a second row over a copy of its directory is georeferenced in
EPSG:28992 (Delft) by writing its ``georef`` column, a third is still processing.
"""

from __future__ import annotations

import io
import json
import shutil
import sqlite3
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient
from scipy.spatial import cKDTree

from schemas.cells import LOD_LEVELS
from schemas.errors import InputError
from server import cli
from server.app import create_app
from server.db import Database
from server.settings import Settings
from tests.conftest import BOOTSTRAP, assert_error, make_key, shared_path, wait_job
from tests.test_tiles import need_gltf_validator
from tiles.export import Y_UP_TO_Z_UP, column_major, export_glb, tileset_files, zip_chunks
from tiles.glb import local_to_gltf, read_glb
from tiles.meshes import decode_meshes
from tiles.validate import validate_glb, validate_tileset
from workers.export import placement_of
from workers.geo import Georef, georef_for
from workers.io.obj import read_obj
from workers.pipeline import load_meshes

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}
#: the Delft AHN3 area in EPSG:28992 (RD New): the local origin of the georeferenced copy
DELFT_ORIGIN = (85_000.0, 446_000.0, 0.0)


@dataclass
class World:
    client: TestClient
    settings: Settings
    plain: str  # the built map, not georeferenced
    geo: str  # a copy of it, georeferenced in EPSG:28992
    busy: str  # a copy still processing
    georef: Georef
    operator: dict[str, str]

    def map_dir(self, map_id: str) -> Path:
        return self.settings.maps_dir / map_id

    def get(self, map_id: str, what: str, headers: dict[str, str] | None = None, **params: str):
        return self.client.get(f"/api/maps/{map_id}/{what}", headers={**ADMIN, **(headers or {})}, params=params)


def _copy_row(db: Database, src: str, dst: str, **changes) -> None:
    with db.transaction() as conn:
        conn.row_factory = sqlite3.Row
        row = dict(conn.execute("SELECT * FROM maps WHERE id = ?", (src,)).fetchone())
        row.update(id=dst, **changes)
        cols = ", ".join(row)
        conn.execute(f"INSERT INTO maps ({cols}) VALUES ({', '.join('?' * len(row))})", list(row.values()))


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> World:
    from workers.democity import CityParams, generate_city
    from workers.io.writers import write_point_cloud

    tmp = tmp_path_factory.mktemp("exports")
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=False)
    city = generate_city(CityParams(seed=5, points=100_000, size_m=(100.0, 80.0)))
    cloud = tmp / "city.laz"
    write_point_cloud(cloud, city.xyz, city.rgb)
    client = TestClient(create_app(settings))
    client.__enter__()
    r = client.post("/api/maps", headers=ADMIN, files={"file": (cloud.name, cloud.read_bytes())}, data={"name": "city"})
    assert r.status_code == 202, r.text
    ids = r.json()
    assert wait_job(client, ids["job_id"], ADMIN, timeout=120)["state"] == "succeeded"
    plain = ids["map_id"]
    georef = georef_for("EPSG:28992", DELFT_ORIGIN, 1.0)
    db = Database(settings.db_path)
    for copy in ("map_00000000000000e0", "map_00000000000000e1"):
        shutil.copytree(settings.maps_dir / plain, settings.maps_dir / copy)
    _copy_row(db, plain, "map_00000000000000e0", georef=json.dumps(georef.to_json()))
    _copy_row(db, plain, "map_00000000000000e1", state="processing")
    yield World(client, settings, plain, "map_00000000000000e0", "map_00000000000000e1", georef,
                make_key(settings, "operator"))
    client.__exit__(None, None, None)


@pytest.fixture(scope="module")
def glbs(world) -> dict[tuple[str, str, str], bytes]:
    """(map, lod, frame) → the route's GLB: the plain map in the local frame, the georeferenced in both."""
    out = {}
    for map_id, frames in ((world.plain, ("local",)), (world.geo, ("local", "ecef"))):
        for lod in LOD_LEVELS:
            for frame in frames:
                r = world.get(map_id, "mesh.glb", lod=lod, frame=frame)
                assert r.status_code == 200, r.text
                assert r.headers["content-type"] == "model/gltf-binary"
                out[(map_id, lod, frame)] = r.content
    return out


def _stored_triangles(map_dir: Path, lod: str) -> dict[int, np.ndarray]:
    """feature → (F, 3, 3) float64 triangles of the map's stored mesh at ``lod``."""
    return {fid: np.asarray(v, np.float64)[np.asarray(f)] for fid, (v, f) in load_meshes(map_dir)[lod].items()}


# ----------------------------------------------------------------------------- GLB


def test_every_glb_passes_the_gltf_validator(world, glbs, tmp_path):
    need_gltf_validator()
    paths = []
    for (map_id, lod, frame), data in glbs.items():
        p = tmp_path / f"{map_id}-{lod}-{frame}.glb"
        p.write_bytes(data)
        paths.append(p)
    # a map without meshes at a LOD still gives a valid GLB: a scene without nodes, its placement in extras
    bounds = json.loads((world.map_dir(world.geo) / "cloud" / "meta.json").read_text())
    placement = placement_of(world.georef, bounds["bounds_min"], bounds["bounds_max"])
    for frame in ("local", "ecef"):
        p = tmp_path / f"empty-{frame}.glb"
        p.write_bytes(export_glb([], frame=frame, placement=placement))
        paths.append(p)
        assert read_glb(p.read_bytes())[0]["asset"]["extras"]["crs"] == "EPSG:28992"
    reports = validate_glb(paths)
    assert len(reports) == 11
    for p, rep in reports.items():
        assert rep["errors"] == 0 and rep["warnings"] == 0, (p.name, rep["messages"][:5])


@pytest.mark.parametrize("lod", LOD_LEVELS)
def test_the_glb_holds_exactly_the_maps_mesh_at_the_lod(world, glbs, lod):
    stored = _stored_triangles(world.map_dir(world.plain), lod)
    got: dict[int, np.ndarray] = {}
    for extras, v, f in decode_meshes(glbs[(world.plain, lod, "local")]):
        assert set(extras) == {"feature", "lod"} and extras["lod"] == lod
        assert extras["feature"] not in got
        got[extras["feature"]] = v[f]
    assert set(got) == set(stored) and min(got) < 0 < max(got)  # planar features and residual pieces
    for fid, tri in stored.items():
        assert got[fid].shape == tri.shape, fid
        assert np.abs(got[fid] - tri).max() < 1e-5, fid  # float32 relative to the centre: micrometres
    # the same faces as the map's storage report counts for the LOD (planes and residual pieces)
    storage = world.client.get(f"/api/maps/{world.plain}", headers=ADMIN).json()["report"]["storage"]["lods"][lod]
    assert sum(len(t) for t in got.values()) == storage["faces"]
    # the vertex sets agree both ways (each vertex within micrometres of one of the other set)
    verts = np.unique(np.concatenate([t.reshape(-1, 3) for t in got.values()]), axis=0)
    ref = np.unique(np.concatenate([t.reshape(-1, 3) for t in stored.values()]), axis=0)
    assert cKDTree(ref).query(verts)[0].max() < 1e-5 and cKDTree(verts).query(ref)[0].max() < 1e-5
    assert len(ref) >= storage["vertices"] * 0.5
    gltf, _ = read_glb(glbs[(world.plain, lod, "local")])
    assert gltf["asset"]["extras"] == {"map": world.plain, "lod": lod, "frame": "local", "up": "y", "units": "m"}


def test_a_georeferenced_glb_is_placed_within_a_centimetre(world, glbs):
    g = world.georef
    bounds = json.loads((world.map_dir(world.geo) / "cloud" / "meta.json").read_text())
    placement = placement_of(g, bounds["bounds_min"], bounds["bounds_max"])
    for lod in LOD_LEVELS:
        local, _ = read_glb(glbs[(world.geo, lod, "local")])
        ecef, _ = read_glb(glbs[(world.geo, lod, "ecef")])
        info = local["asset"]["extras"]
        assert info["crs"] == "EPSG:28992" and info["crs_name"] == "Amersfoort / RD New"
        assert np.allclose(info["origin_wgs84"], g.origin_wgs84(), atol=1e-9, rtol=0)
        assert 4.3 < info["origin_wgs84"][0] < 4.4 and 51.9 < info["origin_wgs84"][1] < 52.1  # Delft
        assert info["origin_crs"] == list(DELFT_ORIGIN)
        assert info["ecef_from_local"] == column_major(placement.ecef_from_local)
        assert local["scenes"][0]["extras"] == info and ecef["asset"]["extras"] == {**info, "frame": "ecef"}
        # the local frame's scene root has no matrix; the ECEF one's root is a matrix over the local root
        assert "matrix" not in local["nodes"][local["scenes"][0]["nodes"][0]]
        root = ecef["nodes"][ecef["scenes"][0]["nodes"][0]]
        assert root["children"] == local["scenes"][0]["nodes"]
        m = np.asarray(root["matrix"]).reshape(4, 4).T
        assert np.allclose(m, np.asarray(info["ecef_from_local"]).reshape(4, 4).T @ Y_UP_TO_Z_UP, atol=1e-9)
        # a local point through the glTF frame and the root matrix lands where pyproj puts it
        rng = np.random.default_rng(3)
        pts = rng.uniform(bounds["bounds_min"], bounds["bounds_max"], (200, 3))
        via_matrix = local_to_gltf(pts) @ m[:3, :3].T + m[:3, 3]
        assert np.linalg.norm(via_matrix - g.local_to_ecef(pts), axis=1).max() < 0.01
        # every vertex of the file, through the node tree, within 1 cm of pyproj's ECEF of the stored vertex
        stored = _stored_triangles(world.map_dir(world.geo), lod)
        for extras, v, f in decode_meshes(glbs[(world.geo, lod, "ecef")]):
            world_xyz = local_to_gltf(v)  # decode_meshes turns glTF into z-up; the world is ECEF here
            truth = g.local_to_ecef(stored[extras["feature"]].reshape(-1, 3))
            assert np.linalg.norm(world_xyz[f].reshape(-1, 3) - truth, axis=1).max() < 0.01


def test_the_frame_and_the_lod_are_checked(world):
    assert_error(world.get(world.plain, "mesh.glb", frame="ecef"), 409, "map_not_georeferenced")
    assert_error(world.get(world.plain, "mesh.glb", lod="ultra"), 422, "validation_error")
    assert_error(world.get(world.plain, "mesh.obj", lod="ultra"), 422, "validation_error")
    assert_error(world.get(world.geo, "mesh.glb", frame="wgs84"), 422, "validation_error")
    for what in ("mesh.glb", "mesh.obj", "tileset.zip"):
        assert_error(world.get(world.busy, what), 409, "map_not_ready")
        assert_error(world.get("map_0123456789abcdef", what), 404, "map_not_found")


def test_exports_revalidate_with_their_etag(world):
    for what, params in (("mesh.glb", {"lod": "medium"}), ("mesh.obj", {}), ("tileset.zip", {}),
                         ("mesh.glb", {"lod": "coarse", "frame": "ecef"})):
        map_id = world.geo
        first = world.get(map_id, what, **params)
        assert first.status_code == 200 and first.headers["content-disposition"].startswith("attachment")
        tag = first.headers["etag"]
        again = world.get(map_id, what, {"If-None-Match": tag}, **params)
        assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == tag
        assert world.get(map_id, what, {"If-None-Match": '"other"'}, **params).content == first.content
        assert world.get(world.plain, what, **{k: v for k, v in params.items() if k != "frame"}).headers["etag"] != tag
    tags = {world.get(world.geo, "mesh.glb", lod=lod, frame=f).headers["etag"] for lod in LOD_LEVELS
            for f in ("local", "ecef")}
    assert len(tags) == 6


def test_an_operator_may_export(world):
    for what in ("mesh.glb", "mesh.obj", "tileset.zip"):
        assert world.client.get(f"/api/maps/{world.plain}/{what}", headers=world.operator).status_code == 200


# ----------------------------------------------------------------------------- OBJ


@pytest.mark.parametrize("lod", LOD_LEVELS)
def test_the_obj_holds_the_same_triangles(world, lod, tmp_path):
    r = world.get(world.geo, "mesh.obj", lod=lod)
    assert r.status_code == 200 and r.headers["content-type"].startswith("model/obj")
    path = tmp_path / "m.obj"
    path.write_bytes(r.content)
    stored = _stored_triangles(world.map_dir(world.geo), lod)
    ours = read_obj(path)
    # each feature is an object (o) and a group (g) of its name: the reader starts an object at each
    assert ours.names == [n for fid in stored for n in (f"feature_{fid}",) * 2]
    for i, (fid, tri) in enumerate(stored.items()):
        got = ours.triangles[ours.objects == 2 * i + 1]
        # each coordinate is written as the shortest decimal of the stored float32: it reads back exactly
        assert got.shape == tri.shape and np.array_equal(got.astype(np.float32), tri.astype(np.float32)), fid
    mesh = trimesh.load(io.BytesIO(r.content), file_type="obj", force="mesh", process=False, maintain_order=True)
    every = np.concatenate(list(stored.values()))
    assert len(mesh.faces) == len(every)
    assert np.array_equal(np.asarray(mesh.triangles).astype(np.float32), every.astype(np.float32))
    header = [line for line in r.text.splitlines() if line.startswith("#")]
    assert "# crs: EPSG:28992" in header and "# frame: map-local, z up, metres" in header
    assert any(line.startswith("# origin_wgs84 (lon lat height): 4.") for line in header)
    plain = world.get(world.plain, "mesh.obj", lod=lod).text
    assert "# not georeferenced" in plain and "# crs:" not in plain


# ----------------------------------------------------------------------------- the tileset zip


def _content_uris(tile: dict) -> list[str]:
    out = [c["uri"] for c in ([tile["content"]] if "content" in tile else []) + tile.get("contents", [])]
    for child in tile.get("children", []):
        out += _content_uris(child)
    return out


def test_the_tileset_zip_is_a_servable_tileset(world, tmp_path):
    schema_dir = shared_path("spec/3d-tiles-1.1-schema")
    # the tile route leaves a gzip copy beside what it served: the zip holds only the tileset's files
    assert world.client.get(f"/tiles/{world.plain}/tileset.json",
                            headers={**ADMIN, "Accept-Encoding": "gzip"}).status_code == 200
    tiles_dir = world.map_dir(world.plain) / "tiles"
    assert (tiles_dir / "tileset.json.gz").is_file()
    r = world.get(world.plain, "tileset.zip")
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    assert "content-length" not in r.headers  # streamed
    zf = zipfile.ZipFile(io.BytesIO(r.content))
    assert zf.testzip() is None
    names = zf.namelist()
    assert names[0] == "tileset.json" and len(names) == len(set(names))
    expected = sorted(p.relative_to(tiles_dir).as_posix() for p in tiles_dir.rglob("*")
                      if p.is_file() and p.suffix in (".json", ".glb", ".subtree"))
    assert sorted(names) == expected and not any(n.endswith((".gz", ".part")) for n in names)
    out = tmp_path / "unzipped"
    zf.extractall(out)
    for name in names:
        assert (out / name).read_bytes() == (tiles_dir / name).read_bytes(), name
        info = zf.getinfo(name)
        assert info.compress_type == (zipfile.ZIP_DEFLATED if name.endswith(".json") else zipfile.ZIP_STORED)
    # every content URI of the tileset and of its external tilesets is relative and is a file of the zip
    unread, seen = ["tileset.json"], set()
    while unread:
        rel = unread.pop()
        seen.add(rel)
        doc = json.loads((out / rel).read_text())
        assert validate_tileset(out / rel, schema_dir) == [], rel
        for uri in _content_uris(doc["root"]):
            assert "://" not in uri and not uri.startswith("/"), uri
            target = (out / rel).parent / uri
            assert target.resolve().is_relative_to(out.resolve()) and target.is_file(), uri
            resolved = target.resolve().relative_to(out.resolve()).as_posix()
            assert resolved in names
            if uri.endswith(".json"):
                unread.append(resolved)
    assert "points/tileset.json" in seen
    n_glb = sum(n.endswith(".glb") for n in names)
    assert n_glb >= 4 and len(seen) == 2


def test_the_zip_is_written_a_megabyte_at_a_time(tmp_path):
    rng = np.random.default_rng(7)
    tiles = tmp_path / "tiles"
    (tiles / "mesh").mkdir(parents=True)
    (tiles / "tileset.json").write_text(json.dumps({"asset": {"version": "1.1"}}))
    big = rng.integers(0, 256, 3_500_000, dtype=np.uint8).tobytes()
    (tiles / "mesh" / "0.glb").write_bytes(big)
    (tiles / "mesh" / "0.glb.gz").write_bytes(b"not part of the tileset")
    (tiles / "tileset.json.part").write_text("{}")
    files = tileset_files(tiles)
    assert [name for _, name in files] == ["tileset.json", "mesh/0.glb"]
    chunks = list(zip_chunks(files))
    assert len(chunks) >= 4 and max(len(c) for c in chunks) <= (1 << 20) + 4096
    zf = zipfile.ZipFile(io.BytesIO(b"".join(chunks)))
    assert zf.read("mesh/0.glb") == big and zf.testzip() is None
    with pytest.raises(InputError) as e:
        tileset_files(tmp_path / "nothing")
    assert e.value.code == "no_tileset"


# ----------------------------------------------------------------------------- navtiles export


def test_the_cli_writes_what_the_routes_answer(world, tmp_path, capsys):
    data = str(world.settings.data_dir)
    # the georeferenced copy's directory records its georeference as ingest does (cloud/meta.json)
    meta_path = world.map_dir(world.geo) / "cloud" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "georef": world.georef.to_json()}))
    try:
        runs = [(world.plain, "glb", ["--lod", "coarse"], ("mesh.glb", {"lod": "coarse"})),
                (world.geo, "glb", ["--frame", "ecef", "--lod", "medium"], ("mesh.glb", {"lod": "medium", "frame": "ecef"})),
                (world.geo, "obj", [], ("mesh.obj", {})),
                (world.plain, "zip", [], ("tileset.zip", {}))]
        for map_id, fmt, extra, (what, params) in runs:
            out = tmp_path / f"{map_id}.{fmt}"
            capsys.readouterr()
            assert cli.main(["export", map_id, "--data-dir", data, "--format", fmt, "--out", str(out), "--json",
                             *extra]) == 0
            report = json.loads(capsys.readouterr().out)
            assert report["bytes"] == out.stat().st_size and report["format"] == fmt
            assert report["crs"] == ("EPSG:28992" if map_id == world.geo else None)
            served = world.get(map_id, what, **params).content
            if fmt == "zip":  # the same files; the archive's own bytes may differ only in its timestamps
                a, b = zipfile.ZipFile(out), zipfile.ZipFile(io.BytesIO(served))
                assert a.namelist() == b.namelist()
                assert all(a.read(n) == b.read(n) for n in a.namelist())
            else:
                assert out.read_bytes() == served, (map_id, fmt)
        # a map directory given by its path works the same; errors leave no file behind
        by_dir = tmp_path / "by-dir.glb"
        assert cli.main(["export", str(world.map_dir(world.plain)), "--format", "glb", "--lod", "coarse",
                         "--out", str(by_dir), "--json"]) == 0
        assert by_dir.read_bytes() == (tmp_path / f"{world.plain}.glb").read_bytes()
        before = sorted(tmp_path.iterdir())
        capsys.readouterr()
        assert cli.main(["export", world.plain, "--data-dir", data, "--format", "glb", "--frame", "ecef",
                         "--out", str(tmp_path / "no.glb")]) == 2
        assert "map_not_georeferenced" in capsys.readouterr().err
        assert cli.main(["export", world.plain, "--data-dir", data, "--format", "obj", "--frame", "ecef",
                         "--out", str(tmp_path / "no.obj")]) == 2
        assert "unknown_frame" in capsys.readouterr().err
        assert cli.main(["export", "map_nope", "--data-dir", data, "--format", "zip",
                         "--out", str(tmp_path / "no.zip")]) == 2
        assert "map_not_found" in capsys.readouterr().err
        assert sorted(tmp_path.iterdir()) == before
    finally:
        meta_path.write_text(json.dumps(meta))


# ----------------------------------------------------------------------------- OpenAPI


def test_the_routes_are_described_with_their_media_types(world):
    doc = world.client.get("/openapi.json").json()
    paths = doc["paths"]
    for path, media in (("/api/maps/{map_id}/mesh.glb", "model/gltf-binary"),
                        ("/api/maps/{map_id}/mesh.obj", "model/obj"),
                        ("/api/maps/{map_id}/tileset.zip", "application/zip")):
        op = paths[path]["get"]
        assert set(op["responses"]["200"]["content"]) == {media}, path
        assert {"304", "401", "403", "404", "409"} <= set(op["responses"]), path
    params = {p["name"]: p for p in paths["/api/maps/{map_id}/mesh.glb"]["get"]["parameters"]}
    assert params["lod"]["schema"]["enum"] == list(LOD_LEVELS) and params["lod"]["schema"]["default"] == "fine"
    assert params["frame"]["schema"]["enum"] == ["local", "ecef"] and params["frame"]["schema"]["default"] == "local"
