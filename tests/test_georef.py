"""Georeferenced maps: the CRS read from LAS GeoKeys and WKT or given on upload, its units, the tileset
root's ECEF transform, and the map's placement in its answer; maps without a CRS stay as they were."""

from __future__ import annotations

import json
from pathlib import Path

import laspy
import numpy as np
import pyproj
import pytest
from laspy.vlrs.known import GeoKeyDirectoryVlr, GeoKeyEntryStruct, GeoKeysHeaderStructs

from schemas.errors import InputError
from schemas.maps import UNIT_SCALES
from server import cli
from tests.conftest import shared_path, wait_job
from tests.data_gen import sample_cloud
from tiles.tileset import write_point_tileset
from tiles.validate import validate_tileset
from workers.geo import georef_for, load_georef
from workers.ingest import prepare_cloud
from workers.io import PointCloud, read_point_cloud
from workers.io.writers import write_las
from workers.pipeline import root_transform, save_cloud

US_FT = UNIT_SCALES["us-ft"]
#: Los Angeles in NAD83 / California zone 5 (ftUS), EPSG:2229
LA_FT = (6_487_000.0, 1_840_000.0, 300.0)
#: Delft in RD New (EPSG:28992), near the AHN3 tiles
DELFT_RD = (84_900.0, 447_500.0, 0.0)


def las_with_geokeys(path: Path, xyz: np.ndarray, keys: dict[int, int]) -> Path:
    """A LAS 1.2 file whose only CRS is a GeoKeyDirectory VLR holding ``keys`` (id → short value)."""
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(xyz.min(axis=0))
    vlr = GeoKeyDirectoryVlr()
    head = GeoKeysHeaderStructs()
    head.key_directory_version, head.key_revision, head.minor_revision = 1, 1, 0
    entries = []
    for key_id, value in sorted(keys.items()):
        e = GeoKeyEntryStruct()
        e.id, e.tiff_tag_location, e.count, e.value_offset = key_id, 0, 1, value
        entries.append(e)
    head.number_of_keys = len(entries)
    vlr.geo_keys_header, vlr.geo_keys = head, entries
    header.vlrs.append(vlr)
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(str(path))
    return path


def schema_dir() -> Path:
    return shared_path("spec/3d-tiles-1.1-schema")


def ecef_of(crs: str, xyz: np.ndarray) -> np.ndarray:
    t = pyproj.Transformer.from_crs(crs, "EPSG:4978", always_xy=True)
    return np.array(t.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2])).T


def through(transform: list[float], local: np.ndarray) -> np.ndarray:
    """Map-local points (N, 3) through a column-major 4 × 4 tileset transform."""
    m = np.asarray(transform, dtype=np.float64).reshape(4, 4).T
    return local @ m[:3, :3].T + m[:3, 3]


# ------------------------------------------------------------------ reading the CRS and its units


def test_state_plane_code_alone_gives_us_feet_and_the_crs(tmp_path: Path) -> None:
    """ProjectedCSTypeGeoKey 2229 and VerticalUnitsGeoKey 9003, no ProjLinearUnitsGeoKey: US survey
    feet on every axis (read as metres, the map came out 3.28 times too large)."""
    xyz, _ = sample_cloud(400, seed=3, rgb=False, origin=LA_FT, size=(300.0, 200.0, 60.0))
    path = las_with_geokeys(tmp_path / "ca.las", xyz, {1024: 1, 1025: 1, 3072: 2229, 4099: 9003})
    cloud = read_point_cloud(path)
    assert (cloud.units, cloud.vertical_units, cloud.crs) == ("us-ft", "us-ft", "EPSG:2229")
    local = prepare_cloud(cloud)
    assert local.units == "us-ft" and local.unit_scale == US_FT and local.vertical_unit_scale is None
    extent = np.array(local.bounds_max) - np.array(local.bounds_min)
    np.testing.assert_allclose(extent, (xyz.max(axis=0) - xyz.min(axis=0)) * US_FT, atol=1e-3)
    assert local.georef is not None and local.georef.crs == "EPSG:2229"
    assert local.georef.unit_scale == local.georef.vertical_unit_scale == US_FT
    lon, lat, h = local.georef.origin_wgs84()
    assert -118.4 < lon < -118.1 and 33.9 < lat < 34.2
    # a 2D CRS: the height is the input's z in metres (PROJ takes a 2D CRS's heights as metres)
    assert h == pytest.approx(local.origin[2], abs=1e-6)
    m, residual = local.georef.ecef_transform(local.bounds_min, local.bounds_max)
    got = through(list(m.T.reshape(16)), local.xyz.astype(np.float64))
    want = ecef_of("EPSG:2229", np.c_[xyz[:, :2], xyz[:, 2] * US_FT])
    assert np.linalg.norm(got - want, axis=1).max() < 0.01 and residual < 0.01


def test_vertical_units_of_their_own_scale_z_alone(tmp_path: Path) -> None:
    """US feet across, metres up (VerticalUnitsGeoKey 9001): z keeps its metres in the local frame."""
    xyz, _ = sample_cloud(300, seed=4, rgb=False, origin=LA_FT, size=(300.0, 200.0, 20.0))
    path = las_with_geokeys(tmp_path / "ca_m.las", xyz, {1024: 1, 3072: 2229, 4099: 9001})
    cloud = read_point_cloud(path)
    assert (cloud.units, cloud.vertical_units) == ("us-ft", "m")
    local = prepare_cloud(cloud)
    assert local.unit_scale == US_FT and local.vertical_unit_scale == 1.0
    assert local.georef is not None and local.georef.vertical_unit_scale == 1.0
    assert local.origin[2] == np.floor(xyz[:, 2].min())
    np.testing.assert_allclose(local.xyz[:, 2], xyz[:, 2] - local.origin[2], atol=1e-4)
    np.testing.assert_allclose(local.xyz[:, 0], xyz[:, 0] * US_FT - local.origin[0], atol=1e-3)


def test_geographic_or_misplaced_crs_does_not_georeference(tmp_path: Path) -> None:
    """A file saying EPSG:4326 over projected-looking numbers (as laspy's simple1_4.las does), or a
    projected CRS its coordinates lie far outside of, is read as before: no placement."""
    xyz, _ = sample_cloud(200, seed=5, rgb=False, origin=(637_000.0, 849_000.0, 400.0))
    geographic = read_point_cloud(las_with_geokeys(tmp_path / "g.las", xyz, {1024: 2, 2048: 4326}))
    assert geographic.crs == "EPSG:4326" and geographic.units is None
    local = prepare_cloud(geographic)
    assert local.georef is None and local.units == "m" and local.unit_scale == 1.0
    small, _ = sample_cloud(200, seed=5, rgb=False, origin=(10.0, 20.0, 0.0))  # a local frame stamped RD New
    misplaced = read_point_cloud(las_with_geokeys(tmp_path / "rd.las", small, {1024: 1, 3072: 28992}))
    assert misplaced.crs == "EPSG:28992" and misplaced.units == "m"
    assert prepare_cloud(misplaced).georef is None
    plain = prepare_cloud(read_point_cloud(las_with_geokeys(tmp_path / "p.las", small, {1024: 1, 3076: 9001})))
    assert plain.georef is None
    np.testing.assert_array_equal(prepare_cloud(misplaced).xyz, plain.xyz)


def test_autzen_wkt_is_oregon_in_international_feet() -> None:
    cloud = read_point_cloud(shared_path("data/realworld/autzen_trim.las"))
    assert cloud.units == cloud.vertical_units == "ft" and cloud.crs is not None
    assert "Lambert" in pyproj.CRS.from_user_input(cloud.crs).name
    local = prepare_cloud(cloud)
    assert local.georef is not None and local.georef.unit_scale == 0.3048
    lon, lat, _h = local.georef.origin_wgs84()
    assert lon == pytest.approx(-123.07, abs=0.01) and lat == pytest.approx(44.05, abs=0.01)


# ------------------------------------------------------------------ a CRS given with the upload


def cloud_of(xyz: np.ndarray, units: str | None = None, crs: str | None = None) -> PointCloud:
    return PointCloud(xyz=xyz, rgb=None, units=units, source_format="las", crs=crs)


def test_given_crs_wins_and_brings_its_units() -> None:
    xyz, _ = sample_cloud(300, seed=6, rgb=False, origin=DELFT_RD)
    local = prepare_cloud(cloud_of(xyz, units="us-ft", crs="EPSG:2229"), crs="EPSG:28992")
    assert local.georef is not None and local.georef.crs == "EPSG:28992" and local.units == "m"
    compound = prepare_cloud(cloud_of(xyz), crs="EPSG:28992+5709")
    assert compound.georef is not None and "NAP" in compound.georef.name
    assert prepare_cloud(cloud_of(xyz), "m", crs="EPSG:7415").georef.crs == "EPSG:7415"  # type: ignore[union-attr]
    feet = prepare_cloud(cloud_of(xyz / US_FT), crs="EPSG:2229")
    assert feet.units == "us-ft" and feet.georef.crs == "EPSG:2229"  # type: ignore[union-attr]
    assert prepare_cloud(cloud_of(xyz)).georef is None


@pytest.mark.parametrize(("units", "crs", "code"), [
    (None, "EPSG:999999", "unknown_crs"), (None, "RD New", "unknown_crs"), (None, "EPSG:4326", "crs_not_projected"),
    ("ft", "EPSG:28992", "units_contradict_crs"), ("m", "EPSG:2229", "units_contradict_crs"),
])
def test_bad_or_contradicted_crs_is_refused(units, crs, code) -> None:
    xyz, _ = sample_cloud(100, seed=7, rgb=False, origin=DELFT_RD)
    with pytest.raises(InputError) as e:
        prepare_cloud(cloud_of(xyz), units, crs=crs)
    assert (e.value.status, e.value.code) == (400, code)


def test_units_that_contradict_the_files_crs_override_it_and_drop_the_placement() -> None:
    """The upload's units win over the file's header (the contract); the file's CRS, which they
    contradict, then places nothing."""
    xyz, _ = sample_cloud(100, seed=8, rgb=False, origin=LA_FT)
    stated = cloud_of(xyz, units="us-ft", crs="EPSG:2229")
    assert prepare_cloud(stated).georef is not None
    assert prepare_cloud(stated, "us-ft").georef is not None
    metres = prepare_cloud(stated, "m")
    assert metres.georef is None and metres.unit_scale == 1.0


# ------------------------------------------------------------------ the tileset


def test_cli_build_with_crs_places_the_root_and_changes_nothing_else(tmp_path: Path) -> None:
    """``navtiles build --crs``: the root gets the fitted transform; without it the tileset is byte for
    byte the same, less that one member (and every content file is identical)."""
    xyz, rgb = sample_cloud(3000, seed=9, origin=DELFT_RD, size=(40.0, 30.0, 12.0))
    src = tmp_path / "delft.las"
    write_las(src, xyz, rgb)
    for name, extra in (("geo", ["--crs", "EPSG:28992"]), ("plain", [])):
        assert cli.main(["build", str(src), "--out", str(tmp_path / name), "--no-cells", "--json", *extra]) == 0
    geo, plain = tmp_path / "geo" / "tiles", tmp_path / "plain" / "tiles"
    doc = json.loads((geo / "tileset.json").read_bytes())
    transform = doc["root"].pop("transform")
    assert (plain / "tileset.json").read_bytes() == json.dumps(doc, separators=(",", ":")).encode()
    assert "transform" not in json.loads((geo / "points" / "tileset.json").read_text())["root"]
    files = sorted(p.relative_to(geo) for p in geo.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(plain) for p in plain.rglob("*") if p.is_file())
    for rel in files:
        if rel.name != "tileset.json" or rel.parent != Path("."):
            assert (geo / rel).read_bytes() == (plain / rel).read_bytes(), rel
    assert validate_tileset(geo / "tileset.json", schema_dir()) == []
    georef = load_georef(tmp_path / "geo")
    assert georef is not None and georef.crs == "EPSG:28992" and load_georef(tmp_path / "plain") is None
    local = np.load(tmp_path / "geo" / "cloud" / "xyz.npy").astype(np.float64)
    err = np.linalg.norm(through(transform, local) - ecef_of("EPSG:28992", xyz), axis=1)
    assert err.max() < 0.01


def test_autzen_tileset_lands_in_oregon_within_a_centimetre(tmp_path: Path) -> None:
    """Autzen's WKT (Oregon Lambert, international feet): its point tileset under the root transform
    the tiles stage writes (:func:`workers.pipeline.root_transform`) puts real points where pyproj does."""
    cloud = read_point_cloud(shared_path("data/realworld/autzen_trim.las"))
    meta = save_cloud(prepare_cloud(cloud), tmp_path / "m")
    transform = root_transform(meta)
    assert transform is not None
    info = write_point_tileset(np.load(tmp_path / "m" / "cloud" / "xyz.npy"), None, tmp_path / "t",
                               georef_transform=transform)
    assert validate_tileset(info.tileset_path, schema_dir()) == []
    assert json.loads(info.tileset_path.read_text())["root"]["transform"] == transform
    stored = np.load(tmp_path / "m" / "cloud" / "xyz.npy").astype(np.float64)
    # PROJ takes a 2D CRS's heights in metres: the file's feet become metres before pyproj sees them
    want = ecef_of(cloud.crs, np.c_[cloud.xyz[:, :2], cloud.xyz[:, 2] * 0.3048])  # type: ignore[arg-type]
    err = np.linalg.norm(through(transform, stored) - want, axis=1)
    assert err.max() < 0.01, err.max()
    lon, lat, _ = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(
        *through(transform, np.zeros((1, 3)))[0])
    assert lon == pytest.approx(-123.07, abs=0.01) and lat == pytest.approx(44.05, abs=0.01)


# ------------------------------------------------------------------ through the HTTP API


def upload(client, headers, path: Path, **data):
    with open(path, "rb") as f:
        return client.post("/api/maps", headers=headers, files={"file": (path.name, f)}, data=data)


@pytest.mark.parametrize(("data", "code"), [
    ({"crs": "EPSG:999999"}, "unknown_crs"), ({"crs": "EPSG:4326"}, "crs_not_projected"),
    ({"crs": "EPSG:28992", "units": "ft"}, "units_contradict_crs"),
])
def test_upload_with_a_bad_crs_is_400_and_stores_nothing(client, admin, settings, tmp_path, data, code):
    xyz, _ = sample_cloud(500, seed=10, origin=DELFT_RD)
    write_las(tmp_path / "c.las", xyz)
    r = upload(client, admin, tmp_path / "c.las", **data)
    assert r.status_code == 400 and r.json()["error"]["code"] == code, r.text
    assert client.get("/api/maps", headers=admin).json()["maps"] == []
    assert not settings.maps_dir.exists() or not any(settings.maps_dir.iterdir())


def test_map_answer_names_its_place_and_a_plain_map_has_none(client, admin, tmp_path):
    xyz, _ = sample_cloud(2000, seed=12, origin=DELFT_RD)
    write_las(tmp_path / "c.las", xyz)
    geo = upload(client, admin, tmp_path / "c.las", crs="EPSG:28992").json()
    plain = upload(client, admin, tmp_path / "c.las").json()
    for ids in (geo, plain):
        assert wait_job(client, ids["job_id"], admin)["state"] == "succeeded"
    m = client.get(f"/api/maps/{geo['map_id']}", headers=admin).json()
    assert m["crs"] == "EPSG:28992" and m["crs_name"] == "Amersfoort / RD New"
    want = georef_for("EPSG:28992", m["origin"], 1.0).origin_wgs84()
    np.testing.assert_allclose(m["origin_wgs84"], want, atol=1e-9)
    assert 4.3 < m["origin_wgs84"][0] < 4.4 and 51.9 < m["origin_wgs84"][1] < 52.1
    assert m["vertical_unit_scale"] is None and m["ecef_residual_m"] < 0.001
    root = client.get(m["tileset_url"], headers=admin).json()["root"]
    assert root["transform"] == m["ecef_transform"]
    p = client.get(f"/api/maps/{plain['map_id']}", headers=admin).json()
    assert all(p[k] is None for k in ("crs", "crs_name", "origin_wgs84", "ecef_transform", "ecef_residual_m"))
    assert "transform" not in client.get(p["tileset_url"], headers=admin).json()["root"]


@pytest.mark.slow
def test_delft_uploaded_with_its_crs_round_trips_through_the_tileset_within_a_centimetre(client, admin):
    """AHN3 stores no CRS; given EPSG:28992 on upload, real points of the file, moved into the map's
    frame as the contract says and through the tileset root's transform, land where pyproj puts them."""
    path = shared_path("data/realworld/ahn3_cropped_1.laz")
    r = upload(client, admin, path, crs="EPSG:28992")
    assert r.status_code == 202, r.text
    assert wait_job(client, r.json()["job_id"], admin, timeout=600)["state"] == "succeeded"
    m = client.get(f"/api/maps/{r.json()['map_id']}", headers=admin).json()
    assert m["crs"] == "EPSG:28992" and m["units"] == "m"
    transform = client.get(m["tileset_url"], headers=admin).json()["root"]["transform"]
    las = laspy.read(str(path))
    file_xyz = np.c_[las.x, las.y, las.z][np.random.default_rng(13).choice(len(las.x), 20_000, replace=False)]
    local = (file_xyz * m["unit_scale"] - np.array(m["origin"])).astype(np.float32).astype(np.float64)
    err = np.linalg.norm(through(transform, local) - ecef_of("EPSG:28992", file_xyz), axis=1)
    assert err.max() < 0.01, err.max()
    assert m["ecef_residual_m"] < 0.01
