"""workers.ingest: units, the map-local frame, validation limits, and every bad input's code and status."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from schemas.errors import InputError, NavtilesError, TooLargeError
from schemas.maps import UNIT_SCALES
from tests.conftest import shared_path
from tests.data_gen import BAD_INPUT_FORM, BAD_INPUTS, TOO_MANY_POINTS_LIMIT, make_bad_file, sample_cloud
from workers.ingest import Limits, LocalCloud, load_cloud, prepare_cloud, resolve_units
from workers.io import PointCloud, read_point_cloud, write_point_cloud


def cloud_of(xyz: np.ndarray, rgb: np.ndarray | None = None, units: str | None = None) -> PointCloud:
    return PointCloud(xyz=np.asarray(xyz, dtype=np.float64), rgb=rgb, units=units, source_format="npy")


# ------------------------------------------------------------------ units


def test_resolve_units() -> None:
    assert resolve_units(None, None) == ("m", 1.0)
    assert resolve_units(None, "ft") == ("ft", 0.3048)
    assert resolve_units("m", "ft") == ("m", 1.0)
    assert resolve_units("us-ft", None) == ("us-ft", 1200.0 / 3937.0)
    assert resolve_units(" FT ", "m") == ("ft", 0.3048)
    assert resolve_units("", "us-ft") == ("us-ft", UNIT_SCALES["us-ft"])
    for bad in ("furlong", "meters", "feet"):
        with pytest.raises(InputError) as e:
            resolve_units(bad, "m")
        assert (e.value.status, e.value.code) == (400, "unknown_units")
        assert e.value.details["allowed"] == ["m", "ft", "us-ft"]


# ------------------------------------------------------------------ local frame


def test_origin_and_local_frame() -> None:
    xyz, rgb = sample_cloud(500, seed=1, origin=(85000.25, 447412.8, -0.57))
    local = prepare_cloud(cloud_of(xyz, rgb))
    assert isinstance(local, LocalCloud)
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    assert local.origin == (math.floor((lo[0] + hi[0]) / 2), math.floor((lo[1] + hi[1]) / 2), math.floor(lo[2]))
    assert local.units == "m" and local.unit_scale == 1.0
    assert local.xyz.dtype == np.float32 and local.xyz.shape == (500, 3)
    expected = xyz - np.array(local.origin)
    np.testing.assert_allclose(local.xyz, expected, rtol=0, atol=1e-5)
    assert local.bounds_min == tuple(float(v) for v in local.xyz.min(axis=0))
    assert local.bounds_max == tuple(float(v) for v in local.xyz.max(axis=0))
    assert 0.0 <= local.bounds_min[2] < 1.0
    np.testing.assert_array_equal(local.rgb, rgb)
    assert local.source_format == "npy" and local.dropped == 0


def test_precision_is_kept_far_from_zero() -> None:
    # millimetre steps 5,000 km from zero: float32 of the input alone resolves only 0.5 m there
    base = np.array([4_999_000.0, 5_000_000.0, 100.0])
    steps = np.arange(20, dtype=np.float64)[:, None] * np.array([0.001, 0.002, 0.003])
    local = prepare_cloud(cloud_of(base + steps))
    np.testing.assert_allclose(local.xyz, base + steps - np.array(local.origin), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.diff(local.xyz.astype(np.float64), axis=0), np.diff(steps, axis=0), atol=1e-6)


def test_unit_scaling_applies_before_origin() -> None:
    xyz, _ = sample_cloud(100, seed=2, origin=(636000.0, 848900.0, 406.0))
    feet = prepare_cloud(cloud_of(xyz, units="ft"))
    assert feet.units == "ft" and feet.unit_scale == 0.3048
    metres = xyz * 0.3048
    lo, hi = metres.min(axis=0), metres.max(axis=0)
    assert feet.origin == (math.floor((lo[0] + hi[0]) / 2), math.floor((lo[1] + hi[1]) / 2), math.floor(lo[2]))
    np.testing.assert_allclose(feet.xyz, metres - np.array(feet.origin), rtol=0, atol=1e-5)
    overridden = prepare_cloud(cloud_of(xyz, units="ft"), "us-ft")
    assert overridden.units == "us-ft"
    np.testing.assert_allclose(overridden.xyz, xyz * (1200 / 3937) - np.array(overridden.origin), atol=1e-5)


def test_autzen_in_feet_becomes_metres() -> None:
    local = load_cloud(shared_path("data/realworld/autzen_trim.las"))
    assert len(local) == 110_000 and local.units == "ft" and local.unit_scale == 0.3048
    extent = np.array(local.bounds_max) - np.array(local.bounds_min)
    np.testing.assert_allclose(extent, [358.9, 171.5, 34.8], atol=0.1)
    assert local.rgb is not None and local.rgb.max() == 236
    metres = load_cloud(shared_path("data/realworld/autzen_trim.las"), "m")
    np.testing.assert_allclose(np.array(metres.bounds_max) - np.array(metres.bounds_min),
                               [1177.46, 562.70, 114.25], atol=0.02)


def test_office_pcd_keeps_its_dropped_count() -> None:
    local = load_cloud(shared_path("data/realworld/office1.pcd"))
    assert len(local) == 254_456 and local.dropped == 52_744 and local.source_format == "pcd"
    np.testing.assert_allclose(np.array(local.bounds_max) - np.array(local.bounds_min),
                               [4.15, 3.78, 3.53], atol=0.01)


# ------------------------------------------------------------------ validation


def test_point_count_limits() -> None:
    xyz, _ = sample_cloud(20, seed=3, rgb=False)
    limits = Limits(min_points=20, max_points=20)
    assert len(prepare_cloud(cloud_of(xyz), limits=limits)) == 20
    with pytest.raises(InputError) as e:
        prepare_cloud(cloud_of(xyz[:19]), limits=limits)
    assert (e.value.status, e.value.code) == (400, "too_few_points")
    with pytest.raises(TooLargeError) as e:
        prepare_cloud(cloud_of(xyz), limits=Limits(max_points=19))
    assert (e.value.status, e.value.code) == (413, "too_many_points")
    assert e.value.details == {"points": 20, "limit": 19}


def test_non_finite_reports_count_and_first_index() -> None:
    xyz, _ = sample_cloud(50, seed=4, rgb=False)
    xyz[[7, 9, 30], [0, 2, 1]] = [np.nan, np.inf, -np.inf]
    with pytest.raises(InputError) as e:
        prepare_cloud(cloud_of(xyz))
    assert e.value.code == "non_finite_coordinates"
    assert e.value.details == {"count": 3, "first_index": 7}


def test_coordinate_and_extent_limits_apply_in_metres() -> None:
    xyz, _ = sample_cloud(50, seed=5, rgb=False, origin=(0.0, 0.0, 0.0), size=(10.0, 10.0, 10.0))
    near = xyz + np.array([9.9e7, 0.0, 0.0])
    assert prepare_cloud(cloud_of(near)).origin[0] > 9.9e7
    with pytest.raises(InputError) as e:
        prepare_cloud(cloud_of(near), "ft", limits=Limits(max_abs_coordinate_m=3e7))
    assert e.value.code == "coordinates_out_of_range" and e.value.details["axes"] == ["x"]
    wide = xyz * np.array([1.0, 9_000.0, 1.0])  # about 90 km in y: within the 100 km extent
    spread = prepare_cloud(cloud_of(wide))
    assert 80_000 < spread.bounds_max[1] - spread.bounds_min[1] < 90_000
    too_wide = xyz * np.array([1.0, 1.0, 12_000.0])
    with pytest.raises(InputError) as e:
        prepare_cloud(cloud_of(too_wide))
    assert e.value.code == "coordinates_out_of_range" and e.value.details["axes"] == ["z"]
    assert prepare_cloud(cloud_of(too_wide), "ft").bounds_max[2] < 100_000


def test_degenerate_only_when_every_axis_is_tiny() -> None:
    rng = np.random.default_rng(6)
    blob = np.array([5.0, 6.0, 7.0]) + rng.uniform(0, 0.009, (30, 3))
    with pytest.raises(InputError) as e:
        prepare_cloud(cloud_of(blob))
    assert e.value.code == "degenerate_cloud"
    line = blob.copy()
    line[:, 0] = np.linspace(0, 2.0, 30)
    assert len(prepare_cloud(cloud_of(line))) == 30
    flat = rng.uniform(0, 5, (30, 3))
    flat[:, 2] = 1.0
    assert prepare_cloud(cloud_of(flat)).bounds_max[2] == prepare_cloud(cloud_of(flat)).bounds_min[2]


# ------------------------------------------------------------------ every bad input


@pytest.mark.parametrize("kind", sorted(BAD_INPUTS))
def test_bad_input_gives_its_code_and_status(tmp_path: Path, kind: str) -> None:
    status, code = BAD_INPUTS[kind]
    path = make_bad_file(kind, tmp_path)
    units = BAD_INPUT_FORM.get(kind, {}).get("units")
    with pytest.raises(NavtilesError) as e:
        load_cloud(path, units, limits=Limits(max_points=TOO_MANY_POINTS_LIMIT))
    assert (e.value.status, e.value.code) == (status, code), e.value.message
    assert e.value.message and e.value.body().error.code == code


def test_bad_inputs_fail_only_for_their_reason(tmp_path: Path) -> None:
    """The limit-based cases pass with a larger limit, and the units case with valid units."""
    big = make_bad_file("too_many_points", tmp_path / "a", limit=50)
    assert len(load_cloud(big, limits=Limits(max_points=51))) == 51
    xyz_big = make_bad_file("too_many_points_xyz", tmp_path / "b", limit=50)
    assert len(load_cloud(xyz_big, limits=Limits(max_points=51))) == 51
    units = make_bad_file("unknown_units", tmp_path / "c")
    assert load_cloud(units, "ft").units == "ft"


def test_units_are_checked_before_reading(tmp_path: Path) -> None:
    path = make_bad_file("empty_file", tmp_path)
    with pytest.raises(InputError) as e:
        load_cloud(path, "furlong")
    assert e.value.code == "unknown_units"


def test_load_cloud_round_trip_all_writers(tmp_path: Path) -> None:
    xyz, rgb = sample_cloud(400, seed=8, origin=(300000.0, 5000000.0, 50.0))
    for fmt in ("las", "ply", "pcd", "csv", "npy"):
        path = tmp_path / f"c.{fmt}"
        write_point_cloud(path, xyz, rgb, units="us-ft")
        local = load_cloud(path, None if fmt in ("las", "laz") else "us-ft")
        assert local.units == "us-ft"
        np.testing.assert_allclose(local.xyz, xyz * UNIT_SCALES["us-ft"] - np.array(local.origin), atol=2e-3)
        assert read_point_cloud(path).units == ("us-ft" if fmt == "las" else None)
