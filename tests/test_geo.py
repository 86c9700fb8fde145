"""workers/geo.py: CRS parsing, unit scales, local ↔ WGS 84 / ECEF, and the fitted tileset transform."""

from __future__ import annotations

import numpy as np
import pyproj
import pytest

from schemas.errors import InputError
from workers.geo import crs_fits, crs_unit_scales, georef_for, parse_crs, tileset_transform

DELFT_ORIGIN = (84904.0, 447527.0, -1.0)


def _ecef(crs: str, xyz: np.ndarray) -> np.ndarray:
    t = pyproj.Transformer.from_crs(crs, "EPSG:4978", always_xy=True)
    return np.array(t.transform(*xyz.T)).T


def test_fitted_transform_matches_pyproj_within_a_centimetre_over_a_delft_block():
    g = georef_for("EPSG:28992", DELFT_ORIGIN, 1.0)
    lo, hi = np.array([-96.0, -115.0, 0.0]), np.array([96.0, 115.0, 21.0])
    m, residual = g.ecef_transform(lo, hi)
    rng = np.random.default_rng(7)
    local = lo + rng.random((200, 3)) * (hi - lo)
    got = (m @ np.c_[local, np.ones(len(local))].T).T[:, :3]
    err = np.linalg.norm(got - _ecef("EPSG:28992", local + np.array(DELFT_ORIGIN)), axis=1)
    assert err.max() < 0.01 and residual < 0.01
    # the matrix is no rigid ENU frame: it carries RD's point scale (about 1 + 6e-5 at Delft)
    scale = np.linalg.norm(m[:3, 0])
    assert 2e-5 < abs(scale - 1.0) < 2e-4
    flat = tileset_transform(m)
    assert len(flat) == 16 and flat[12:15] == [m[0, 3], m[1, 3], m[2, 3]] and flat[15] == 1.0


def test_local_and_wgs84_round_trip_and_origin_is_in_delft():
    g = georef_for("28992", DELFT_ORIGIN, 1.0)
    assert g.crs == "EPSG:28992"
    lon, lat, h = g.origin_wgs84()
    assert 4.35 < lon < 4.38 and 52.0 < lat < 52.02 and h == pytest.approx(-1.0, abs=1e-6)
    local = np.array([[10.0, -20.0, 5.0], [-95.0, 110.0, 0.0]])
    back = g.wgs84_to_local(g.local_to_wgs84(local))
    assert np.abs(back - local).max() < 1e-3


def test_units_come_from_the_crs_including_the_vertical_part():
    assert crs_unit_scales(parse_crs("EPSG:2229")) == (pytest.approx(1200 / 3937), None)
    h, v = crs_unit_scales(parse_crs("EPSG:7415"))
    assert h == 1.0 and v == 1.0
    assert crs_unit_scales(parse_crs("EPSG:2229+6360"))[1] == pytest.approx(1200 / 3937)


@pytest.mark.parametrize(("text", "code"), [("EPSG:999999", "unknown_crs"), ("not a crs", "unknown_crs"),
                                             ("EPSG:4326", "crs_not_projected"), ("EPSG:4978", "crs_not_projected")])
def test_bad_crs_is_an_input_error_naming_the_problem(text, code):
    with pytest.raises(InputError) as e:
        parse_crs(text)
    assert e.value.code == code


def test_a_crs_without_projection_parameters_fits_nothing_and_places_nothing():
    # a WKT pyproj parses but cannot make a transformation of (its projection has no parameters)
    wkt = ('PROJCS["NAD83 / Oregon GIC Lambert (ft)",GEOGCS["NAD83",DATUM["NAD83",SPHEROID["GRS 1980",6378137,'
           '298.257222101]],UNIT["degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic_2SP"],'
           'UNIT["foot",0.3048,AUTHORITY["EPSG","9002"]]]')
    crs = parse_crs(wkt)
    assert crs_fits(crs, (0.0, 0.0), (100.0, 100.0)) is False
    with pytest.raises(InputError) as e:
        georef_for(wkt, (0.0, 0.0, 0.0), 0.3048).origin_wgs84()
    assert e.value.code == "crs_transform_failed"
