"""Readers and writers of workers.io: round trips, format variants, unit detection, real files, errors."""

from __future__ import annotations

import struct
from pathlib import Path

import laspy
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from laspy.vlrs.known import WktCoordinateSystemVlr

from schemas.errors import InputError, TooLargeError
from tests.conftest import shared_path
from tests.data_gen import minimal_png, sample_cloud, write_sample
from workers.geo import crs_units
from workers.io import SUPPORTED_FORMATS, WRITER_FORMATS, PointCloud, detect_format, read_point_cloud
from workers.io import text as text_reader
from workers.io.las import crs_from_wkt
from workers.io.writers import write_las, write_pcd, write_ply, write_point_cloud, write_text

EXT = {"ply-ascii": "ply", "ply-be": "ply", "pcd-ascii": "pcd", "pcd-compressed": "pcd"}
BASE = {"ply-ascii": "ply", "ply-be": "ply", "pcd-ascii": "pcd", "pcd-compressed": "pcd"}


def error_of(excinfo: pytest.ExceptionInfo) -> tuple[int, str]:
    return excinfo.value.status, excinfo.value.code


# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("fmt", WRITER_FORMATS)
@pytest.mark.parametrize("with_rgb", [True, False])
def test_round_trip_every_format(tmp_path: Path, fmt: str, with_rgb: bool) -> None:
    xyz, rgb = sample_cloud(777, seed=11, rgb=with_rgb, origin=(85000.0, 447500.0, -3.0))
    path = tmp_path / f"cloud.{EXT.get(fmt, fmt)}"
    write_point_cloud(path, xyz, rgb, fmt=fmt)
    cloud = read_point_cloud(path)
    assert isinstance(cloud, PointCloud)
    assert cloud.source_format == BASE.get(fmt, fmt)
    assert cloud.xyz.dtype == np.float64 and cloud.xyz.shape == (777, 3)
    assert cloud.dropped == 0
    if fmt in ("las", "laz"):
        # millimetre input on a 0.001 grid is stored exactly up to float rounding
        np.testing.assert_allclose(cloud.xyz, xyz, rtol=0, atol=1e-6)
    else:
        np.testing.assert_array_equal(cloud.xyz, xyz)
    if with_rgb:
        assert cloud.rgb is not None and cloud.rgb.dtype == np.uint8
        np.testing.assert_array_equal(cloud.rgb, rgb)
    else:
        assert cloud.rgb is None


coordinates = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=25, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    fmt=st.sampled_from(WRITER_FORMATS),
    n=st.integers(min_value=1, max_value=60),
    seed=st.integers(min_value=0, max_value=2**31),
    scale=st.sampled_from([1e-3, 1.0, 1e3]),
    with_rgb=st.booleans(),
    shift=st.tuples(coordinates, coordinates, coordinates),
)
def test_round_trip_property(tmp_path: Path, fmt, n, seed, scale, with_rgb, shift) -> None:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, 3)) * scale + np.array(shift)
    rgb = rng.integers(0, 256, (n, 3)).astype(np.uint8) if with_rgb else None
    path = tmp_path / f"p{seed}_{n}.{EXT.get(fmt, fmt)}"
    write_point_cloud(path, xyz, rgb, fmt=fmt)
    cloud = read_point_cloud(path)
    if fmt in ("las", "laz"):
        np.testing.assert_allclose(cloud.xyz, xyz, rtol=0, atol=0.0005 + 1e-9)
    else:
        np.testing.assert_array_equal(cloud.xyz, xyz)
    if with_rgb:
        np.testing.assert_array_equal(cloud.rgb, rgb)
    else:
        assert cloud.rgb is None


def test_float32_ply_and_pcd_keep_float32_values(tmp_path: Path) -> None:
    xyz, rgb = sample_cloud(300, seed=2)
    write_ply(tmp_path / "f.ply", xyz, rgb, coord_dtype=np.float32, encoding="binary_big_endian")
    write_pcd(tmp_path / "f.pcd", xyz, rgb, coord_dtype=np.float32, data="binary_compressed")
    expected = xyz.astype(np.float32).astype(np.float64)
    for name in ("f.ply", "f.pcd"):
        cloud = read_point_cloud(tmp_path / name)
        np.testing.assert_array_equal(cloud.xyz, expected)
        np.testing.assert_array_equal(cloud.rgb, rgb)


def test_las_offsets_and_scale(tmp_path: Path) -> None:
    xyz, _ = sample_cloud(100, seed=5, origin=(636001.76, 848935.2, 406.26))
    write_las(tmp_path / "o.las", xyz)
    with laspy.open(tmp_path / "o.las") as r:
        np.testing.assert_array_equal(r.header.offsets, np.floor(xyz.min(axis=0)))
        np.testing.assert_array_equal(r.header.scales, [0.001, 0.001, 0.001])
        assert r.header.point_format.id == 0
    write_las(tmp_path / "c.las", xyz, np.zeros((100, 3), np.uint8))
    with laspy.open(tmp_path / "c.las") as r:
        assert r.header.point_format.id == 2


def test_las_scale_coarsens_for_huge_extent(tmp_path: Path) -> None:
    xyz = np.array([[0.0, 0.0, 0.0], [5e6, 1.0, 2.0], [1.0, 2e6, 3.0]])
    write_las(tmp_path / "wide.las", xyz)
    cloud = read_point_cloud(tmp_path / "wide.las")
    np.testing.assert_allclose(cloud.xyz, xyz, atol=0.005)


# ------------------------------------------------------------------ colours


def test_16bit_las_colours_scale_down(tmp_path: Path) -> None:
    xyz, _ = sample_cloud(50, seed=1)
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.001] * 3)
    header.offsets = np.floor(xyz.min(axis=0))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    wide = np.random.default_rng(3).integers(0, 65536, (50, 3)).astype(np.uint16)
    wide[0] = 65535
    las.red, las.green, las.blue = wide[:, 0], wide[:, 1], wide[:, 2]
    las.write(str(tmp_path / "wide.las"))
    cloud = read_point_cloud(tmp_path / "wide.las")
    np.testing.assert_array_equal(cloud.rgb, (wide >> 8).astype(np.uint8))


def test_8bit_values_in_16bit_las_fields_are_kept(tmp_path: Path) -> None:
    xyz, _ = sample_cloud(40, seed=1)
    header = laspy.LasHeader(point_format=2, version="1.2")
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    small = np.random.default_rng(4).integers(0, 240, (40, 3)).astype(np.uint16)
    las.red, las.green, las.blue = small[:, 0], small[:, 1], small[:, 2]
    las.write(str(tmp_path / "small.las"))
    cloud = read_point_cloud(tmp_path / "small.las")
    np.testing.assert_array_equal(cloud.rgb, small.astype(np.uint8))


def test_npy_float_colours_and_structured_arrays(tmp_path: Path) -> None:
    xyz, rgb = sample_cloud(64, seed=9)
    unit = rgb / 255.0
    np.save(tmp_path / "o3d.npy", np.column_stack([xyz, unit, np.ones(64)]))
    cloud = read_point_cloud(tmp_path / "o3d.npy")
    np.testing.assert_array_equal(cloud.xyz, xyz)
    np.testing.assert_array_equal(cloud.rgb, rgb)

    rec = np.zeros(64, dtype=[("intensity", "u2"), ("z", "f4"), ("x", "f8"), ("y", "f8"),
                              ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    np.save(tmp_path / "rec.npy", rec)
    cloud = read_point_cloud(tmp_path / "rec.npy")
    np.testing.assert_array_equal(cloud.xyz[:, :2], xyz[:, :2])
    np.testing.assert_array_equal(cloud.xyz[:, 2], xyz[:, 2].astype(np.float32))
    np.testing.assert_array_equal(cloud.rgb, rgb)

    np.save(tmp_path / "fortran.npy", np.asfortranarray(xyz))
    np.testing.assert_array_equal(read_point_cloud(tmp_path / "fortran.npy").xyz, xyz)

    np.save(tmp_path / "four.npy", np.column_stack([xyz, np.ones(64)]))
    with pytest.raises(InputError) as e:
        read_point_cloud(tmp_path / "four.npy")
    assert e.value.code == "malformed_file"


# ------------------------------------------------------------------ PLY variants


def _ply(path: Path, header_lines: list[str], body: bytes, encoding: str = "ascii") -> Path:
    head = "\n".join(["ply", f"format {encoding} 1.0", *header_lines, "end_header"]) + "\n"
    path.write_bytes(head.encode("ascii") + body)
    return path


def test_ply_ascii_any_property_order_int_types_and_other_elements(tmp_path: Path) -> None:
    header = [
        "comment made by hand", "obj_info test",
        "element camera 1", "property float view_px", "property float view_py",
        "element vertex 3",
        "property int z", "property uchar blue", "property double x", "property float y",
        "property uchar green", "property uchar red", "property list uchar int extra",
        "element face 1", "property list uchar int vertex_indices",
    ]
    body = (b"0.5 0.25\n"
            b"10 3 1.5 -2.25 2 1 2 7 8\n"
            b"11 6 2.5 -3.25 5 4 0\n"
            b"12 9 3.5 -4.25 8 7 1 9\n"
            b"3 0 1 2\n")
    cloud = read_point_cloud(_ply(tmp_path / "odd.ply", header, body))
    np.testing.assert_array_equal(cloud.xyz, [[1.5, -2.25, 10], [2.5, -3.25, 11], [3.5, -4.25, 12]])
    np.testing.assert_array_equal(cloud.rgb, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])


@pytest.mark.parametrize("order,encoding", [("<", "binary_little_endian"), (">", "binary_big_endian")])
def test_ply_binary_elements_before_and_after_vertex(tmp_path: Path, order: str, encoding: str) -> None:
    xyz, rgb = sample_cloud(20, seed=8)
    header = [
        "element material 2", "property list uchar float params", "property short id",
        "element vertex 20",
        "property uchar red", "property float z", "property int x", "property double y",
        "property uchar green", "property ushort intensity", "property uchar blue",
        "element face 2", "property list uchar int vertex_indices",
    ]
    material = b""
    for i in range(2):
        material += struct.pack(order + "B", 3) + struct.pack(order + "3f", 1, 2, 3) + struct.pack(order + "h", i)
    rows = np.zeros(20, dtype=[("red", "u1"), ("z", order + "f4"), ("x", order + "i4"), ("y", order + "f8"),
                               ("green", "u1"), ("intensity", order + "u2"), ("blue", "u1")])
    ints = np.round(xyz[:, 0]).astype(np.int32)
    rows["x"], rows["y"], rows["z"] = ints, xyz[:, 1], xyz[:, 2]
    rows["red"], rows["green"], rows["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    faces = b"".join(struct.pack(order + "B3i", 3, 0, 1, 2) for _ in range(2))
    cloud = read_point_cloud(_ply(tmp_path / "bin.ply", header, material + rows.tobytes() + faces, encoding))
    np.testing.assert_array_equal(cloud.xyz[:, 0], ints)
    np.testing.assert_array_equal(cloud.xyz[:, 1], xyz[:, 1])
    np.testing.assert_array_equal(cloud.xyz[:, 2], xyz[:, 2].astype(np.float32))
    np.testing.assert_array_equal(cloud.rgb, rgb)


def test_ply_binary_vertex_with_list_property(tmp_path: Path) -> None:
    header = ["element vertex 2", "property float x", "property list uchar short ids", "property float y",
              "property float z"]
    body = struct.pack("<fB2hff", 1, 2, 5, 6, 2, 3) + struct.pack("<fBff", 4, 0, 5, 6)
    cloud = read_point_cloud(_ply(tmp_path / "list.ply", header, body, "binary_little_endian"))
    np.testing.assert_array_equal(cloud.xyz, [[1, 2, 3], [4, 5, 6]])
    assert cloud.rgb is None


def test_ply_errors(tmp_path: Path) -> None:
    no_z = _ply(tmp_path / "noz.ply", ["element vertex 1", "property float x", "property float y"], b"1 2\n")
    with pytest.raises(InputError) as e:
        read_point_cloud(no_z)
    assert e.value.code == "malformed_file" and "z" in e.value.message
    short = _ply(tmp_path / "short.ply", ["element vertex 3", "property float x", "property float y",
                                          "property float z"], b"1 2 3\n4 5 6\n")
    with pytest.raises(InputError) as e:
        read_point_cloud(short)
    assert error_of(e) == (400, "truncated_file")
    cut_line = _ply(tmp_path / "cut.ply", ["element vertex 2", "property float x", "property float y",
                                           "property float z"], b"1 2 3\n4 5")
    with pytest.raises(InputError) as e:
        read_point_cloud(cut_line)
    assert e.value.code == "truncated_file"
    no_end = tmp_path / "noend.ply"
    no_end.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\n")
    with pytest.raises(InputError) as e:
        read_point_cloud(no_end)
    assert e.value.code == "truncated_file"
    bad_type = _ply(tmp_path / "type.ply", ["element vertex 1", "property quad x"], b"")
    with pytest.raises(InputError) as e:
        read_point_cloud(bad_type)
    assert e.value.code == "malformed_file"
    zero = _ply(tmp_path / "zero.ply", ["element vertex 0", "property float x", "property float y",
                                        "property float z"], b"")
    with pytest.raises(InputError) as e:
        read_point_cloud(zero)
    assert e.value.code == "empty_file"


# ------------------------------------------------------------------ PCD variants


def _pcd(path: Path, fields: str, size: str, typ: str, count: str, width: int, height: int, data: str,
         body: bytes) -> Path:
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {typ}\nCOUNT {count}\n"
            f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width * height}\nDATA {data}\n")
    path.write_bytes(head.encode("ascii") + body)
    return path


def test_pcd_organised_drops_nan_rows_in_order(tmp_path: Path) -> None:
    xyz, rgb = sample_cloud(48, seed=12)
    holes = np.zeros(48, dtype=bool)
    holes[[0, 5, 6, 30, 47]] = True
    xyz[holes] = np.nan
    for data in ("ascii", "binary", "binary_compressed"):
        path = tmp_path / f"org_{data}.pcd"
        write_pcd(path, xyz, rgb, data=data, coord_dtype=np.float32, width=8, height=6)
        cloud = read_point_cloud(path)
        assert cloud.dropped == 5
        np.testing.assert_array_equal(cloud.xyz, xyz[~holes].astype(np.float32))
        np.testing.assert_array_equal(cloud.rgb, rgb[~holes])


def test_pcd_unorganised_keeps_non_finite(tmp_path: Path) -> None:
    xyz, _ = sample_cloud(20, seed=13)
    xyz[3, 1] = np.nan
    write_pcd(tmp_path / "flat.pcd", xyz, None)
    cloud = read_point_cloud(tmp_path / "flat.pcd")
    assert cloud.dropped == 0 and cloud.xyz.shape == (20, 3)
    assert np.isnan(cloud.xyz[3, 1]) and np.isfinite(np.delete(cloud.xyz, 3, axis=0)).all()


def test_pcd_extra_fields_counts_and_separate_colours(tmp_path: Path) -> None:
    n = 10
    rng = np.random.default_rng(14)
    rows = np.zeros(n, dtype=[("normal", "<f4", (3,)), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                              ("pad", "u1", (2,)), ("r", "u1"), ("g", "u1"), ("b", "u1"), ("label", "<u4")])
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    rows["x"], rows["y"], rows["z"] = xyz.T
    rows["r"], rows["g"], rows["b"] = rgb.T
    args = ("normal x y z _ r g b label", "4 4 4 4 1 1 1 1 4", "F F F F U U U U U", "3 1 1 1 2 1 1 1 1")
    cloud = read_point_cloud(_pcd(tmp_path / "extra.pcd", *args, n, 1, "binary", rows.tobytes()))
    np.testing.assert_array_equal(cloud.xyz, xyz)
    np.testing.assert_array_equal(cloud.rgb, rgb)
    import lzf

    raw = b"".join(np.ascontiguousarray(rows[name]).tobytes() for name in rows.dtype.names)
    packed = lzf.compress(raw)
    body = struct.pack("<II", len(packed), len(raw)) + packed
    cloud = read_point_cloud(_pcd(tmp_path / "extra_c.pcd", *args, n, 1, "binary_compressed", body))
    np.testing.assert_array_equal(cloud.xyz, xyz)
    np.testing.assert_array_equal(cloud.rgb, rgb)


def test_pcd_ascii_packed_uint_rgba(tmp_path: Path) -> None:
    body = b"1 2 3 4278255360\n4 5 6 16711935\n"  # 0xFF00FF00, 0x00FF00FF
    cloud = read_point_cloud(_pcd(tmp_path / "u.pcd", "x y z rgba", "4 4 4 4", "F F F U", "1 1 1 1", 2, 1,
                                  "ascii", body))
    np.testing.assert_array_equal(cloud.xyz, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(cloud.rgb, [[0, 255, 0], [255, 0, 255]])


def test_pcd_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError) as e:
        read_point_cloud(_pcd(tmp_path / "nox.pcd", "y z", "4 4", "F F", "1 1", 1, 1, "ascii", b"1 2\n"))
    assert e.value.code == "malformed_file"
    with pytest.raises(InputError) as e:
        read_point_cloud(_pcd(tmp_path / "short.pcd", "x y z", "4 4 4", "F F F", "1 1 1", 3, 1, "ascii",
                              b"1 2 3\n"))
    assert error_of(e) == (400, "truncated_file")
    with pytest.raises(InputError) as e:
        read_point_cloud(_pcd(tmp_path / "enc.pcd", "x y z", "4 4 4", "F F F", "1 1 1", 1, 1, "gzip", b""))
    assert e.value.code == "malformed_file"
    body = struct.pack("<II", 20, 36) + b"\x00" * 20
    with pytest.raises(InputError) as e:
        read_point_cloud(_pcd(tmp_path / "lzf.pcd", "x y z", "4 4 4", "F F F", "1 1 1", 3, 1,
                              "binary_compressed", body))
    assert e.value.code == "malformed_file"
    with pytest.raises(InputError) as e:
        read_point_cloud(_pcd(tmp_path / "zero.pcd", "x y z", "4 4 4", "F F F", "1 1 1", 0, 1, "binary", b""))
    assert e.value.code == "empty_file"


# ------------------------------------------------------------------ XYZ / CSV variants


def test_text_header_names_pick_columns(tmp_path: Path) -> None:
    path = tmp_path / "named.csv"
    path.write_text("//Z,intensity,X,Y,Blue,Green,Red\n1,9,2,3,30,20,10\n4,9,5,6,60,50,40\n")
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.xyz, [[2, 3, 1], [5, 6, 4]])
    np.testing.assert_array_equal(cloud.rgb, [[10, 20, 30], [40, 50, 60]])


def test_text_delimiters_comments_crlf_and_decimal_commas(tmp_path: Path) -> None:
    cases = {
        "a.csv": "x,y,z\r\n1,2,3\r\n4,5,6.5\r\n",
        "b.csv": "1;2,5;3\n4;5;6,5\n",
        "c.txt": "# exported\n# by hand\n1\t2\t3\t9\n4 5  6 9\n",
        "d.xyz": "\ufeff1 2 3\n4 5 6.5\n\n",
    }
    expected = {
        "a.csv": [[1, 2, 3], [4, 5, 6.5]], "b.csv": [[1, 2.5, 3], [4, 5, 6.5]],
        "c.txt": [[1, 2, 3], [4, 5, 6]], "d.xyz": [[1, 2, 3], [4, 5, 6.5]],
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content.encode("utf-8"))
        cloud = read_point_cloud(tmp_path / name)
        np.testing.assert_array_equal(cloud.xyz, expected[name], err_msg=name)
        assert cloud.rgb is None
        assert cloud.source_format == ("csv" if name.endswith(".csv") else "xyz")


def test_text_non_colour_columns_are_not_colours(tmp_path: Path) -> None:
    xyz, _ = sample_cloud(30, seed=3)
    extra = np.column_stack([xyz, np.full(30, -1.0), np.full(30, 1e6), np.zeros(30)])
    np.savetxt(tmp_path / "attrs.xyz", extra)
    cloud = read_point_cloud(tmp_path / "attrs.xyz")
    np.testing.assert_allclose(cloud.xyz, xyz, rtol=1e-15)
    assert cloud.rgb is None


def test_text_many_blocks_and_point_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    xyz, rgb = sample_cloud(5000, seed=21)
    write_text(tmp_path / "many.xyz", xyz, rgb)
    monkeypatch.setattr(text_reader, "BLOCK_BYTES", 4096)
    seen: list[float] = []
    cloud = read_point_cloud(tmp_path / "many.xyz", progress=seen.append)
    np.testing.assert_array_equal(cloud.xyz, xyz)
    np.testing.assert_array_equal(cloud.rgb, rgb)
    assert len(seen) > 10 and seen == sorted(seen) and seen[-1] == 1.0
    with pytest.raises(TooLargeError) as e:
        read_point_cloud(tmp_path / "many.xyz", max_points=4999)
    assert error_of(e) == (413, "too_many_points")
    assert e.value.details["limit"] == 4999 and e.value.details["points"] > 4999
    assert len(read_point_cloud(tmp_path / "many.xyz", max_points=5000)) == 5000


def test_text_capacity_grows_when_lines_get_shorter(tmp_path: Path) -> None:
    rng = np.random.default_rng(22)
    long_rows = rng.uniform(-1e5, 1e5, (2000, 3))
    short_rows = rng.integers(0, 10, (60_000, 3)).astype(np.float64)
    path = tmp_path / "uneven.xyz"
    with open(path, "wb") as f:
        np.savetxt(f, long_rows, fmt="%.17g")
        np.savetxt(f, short_rows, fmt="%d")
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.xyz, np.vstack([long_rows, short_rows]))


def test_text_errors(tmp_path: Path) -> None:
    bad = {
        "two.xyz": ("1 2\n3 4\n", "malformed_file"),
        "ragged.xyz": ("1 2 3\n4 5 6 7\n", "malformed_file"),
        "word.csv": ("x,y,z\n1,2,3\n4,five,6\n", "malformed_file"),
        "prose.txt": ("hello world\nthis is not a cloud\n", "malformed_file"),
        "only_comments.xyz": ("# nothing here\n", "empty_file"),
        "blank.xyz": ("\n\n\n", "empty_file"),
    }
    for name, (content, code) in bad.items():
        (tmp_path / name).write_text(content)
        with pytest.raises(InputError) as e:
            read_point_cloud(tmp_path / name)
        assert error_of(e) == (400, code), name
    (tmp_path / "img.xyz").write_bytes(minimal_png())
    with pytest.raises(InputError) as e:
        read_point_cloud(tmp_path / "img.xyz")
    assert e.value.code == "malformed_file" and e.value.details["detected"] == "png"


# ------------------------------------------------------------------ limits, progress, formats


@pytest.mark.parametrize("fmt", ["las", "laz", "ply", "ply-ascii", "pcd", "pcd-compressed", "npy"])
def test_point_limit_is_checked_before_the_body(tmp_path: Path, fmt: str) -> None:
    path = write_sample(tmp_path, fmt, 1001)
    data = path.read_bytes()
    # keep the header but cut most of the body: only a header check can answer too_many_points
    keep = {"las": 400, "laz": 400, "npy": 200}.get(fmt, data.find(b"\n", data.find(b"DATA") + 1) + 1
                                                   if fmt.startswith("pcd") else data.find(b"end_header") + 12)
    path.write_bytes(data[:keep])
    with pytest.raises(TooLargeError) as e:
        read_point_cloud(path, max_points=1000)
    assert error_of(e) == (413, "too_many_points")
    assert e.value.details == {"points": 1001, "limit": 1000}
    with pytest.raises(InputError) as e:
        read_point_cloud(path, max_points=1001)
    assert e.value.code == "truncated_file"


@pytest.mark.parametrize("fmt", WRITER_FORMATS)
def test_progress_is_monotonic_and_ends_at_one(tmp_path: Path, fmt: str) -> None:
    path = write_sample(tmp_path, fmt, 300)
    seen: list[float] = []
    read_point_cloud(path, progress=seen.append)
    assert seen and seen == sorted(seen) and seen[-1] == 1.0 and seen[0] > 0.0


def test_detect_format() -> None:
    assert SUPPORTED_FORMATS == ("las", "laz", "ply", "pcd", "xyz", "csv", "npy")
    cases = {"a.LAS": "las", "b.laz": "laz", "c.Ply": "ply", "d.pcd": "pcd", "e.xyz": "xyz", "f.txt": "xyz",
             "g.csv": "csv", "h.npy": "npy", "dir.v2/x.las": "las"}
    for name, fmt in cases.items():
        assert detect_format(name) == fmt
    for name in ("image.png", "noext", "cloud.las.gz", "mesh.obj"):
        with pytest.raises(InputError) as e:
            detect_format(name)
        assert error_of(e) == (400, "unsupported_format")
        assert e.value.details["supported"] == list(SUPPORTED_FORMATS)


def test_explicit_format_overrides_extension(tmp_path: Path) -> None:
    path = write_sample(tmp_path, "ply", 50, name="upload.bin")
    assert read_point_cloud(path, fmt="ply").source_format == "ply"
    with pytest.raises(InputError) as e:
        read_point_cloud(path, fmt="obj")
    assert e.value.code == "unsupported_format"


def test_messages_use_the_given_name(tmp_path: Path) -> None:
    path = write_sample(tmp_path, "laz", 300, name="upload_0123abcd.tmp")
    path.write_bytes(path.read_bytes()[:900])
    with pytest.raises(InputError) as e:
        read_point_cloud(path, fmt="laz", name="survey.laz")
    assert e.value.code == "truncated_file" and "'survey.laz'" in e.value.message
    assert "upload_0123abcd" not in e.value.message and "LAZ" in e.value.message


def test_mislabelled_files_name_what_they_are(tmp_path: Path) -> None:
    las = write_sample(tmp_path, "las", 50)
    for ext, fmt in (("ply", "ply"), ("pcd", "pcd"), ("npy", "npy"), ("xyz", "xyz")):
        target = tmp_path / f"las_inside.{ext}"
        target.write_bytes(las.read_bytes())
        with pytest.raises(InputError) as e:
            read_point_cloud(target)
        assert e.value.code == "malformed_file"
        assert e.value.details["expected"] == fmt and e.value.details["detected"] == "las"
    ply = write_sample(tmp_path, "ply", 50)
    (tmp_path / "ply_inside.las").write_bytes(ply.read_bytes())
    with pytest.raises(InputError) as e:
        read_point_cloud(tmp_path / "ply_inside.las")
    assert e.value.details["detected"] == "ply"


# ------------------------------------------------------------------ units


@pytest.mark.parametrize("ext", ["las", "laz"])
@pytest.mark.parametrize("units", ["ft", "us-ft"])
def test_las_units_round_trip(tmp_path: Path, ext: str, units: str) -> None:
    xyz, _ = sample_cloud(40, seed=6)
    write_point_cloud(tmp_path / f"u.{ext}", xyz, units=units)
    assert read_point_cloud(tmp_path / f"u.{ext}").units == units


def test_las_metres_stated_or_not(tmp_path: Path) -> None:
    xyz, _ = sample_cloud(40, seed=6)
    write_las(tmp_path / "plain.las", xyz)
    assert read_point_cloud(tmp_path / "plain.las").units is None
    write_las(tmp_path / "stated.las", xyz, units="m", state_units=True)
    assert read_point_cloud(tmp_path / "stated.las").units == "m"


WKT1_FT = ('PROJCS["NAD_1983_HARN_Lambert_Conformal_Conic",GEOGCS["GCS_North_American_1983_HARN",'
           'DATUM["NAD83",SPHEROID["GRS_1980",6378137,298.257222101]],PRIMEM["Greenwich",0],'
           'UNIT["degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic_2SP"],'
           'PARAMETER["false_easting",1312335.958005249],UNIT["foot",0.3048,AUTHORITY["EPSG","9002"]]]')
WKT2_USFT = ('PROJCRS["NAD83 / Oregon North (ftUS)",BASEGEOGCRS["NAD83",DATUM["North American Datum 1983",'
             'ELLIPSOID["GRS 1980",6378137,298.257222101,LENGTHUNIT["metre",1]]],'
             'PRIMEM["Greenwich",0,ANGLEUNIT["degree",0.0174532925199433]]],'
             'CONVERSION["SPCS83 Oregon North zone (US Survey feet)",METHOD["Lambert Conic Conformal (2SP)"],'
             'PARAMETER["False easting",8202083.333,LENGTHUNIT["US survey foot",0.304800609601219]]],'
             'CS[Cartesian,2],AXIS["easting (X)",east,ORDER[1],LENGTHUNIT["US survey foot",0.304800609601219]],'
             'AXIS["northing (Y)",north,ORDER[2],LENGTHUNIT["US survey foot",0.304800609601219]]]')
WKT_COMPOUND_M = ('COMPD_CS["RD New + NAP",PROJCS["Amersfoort / RD New",GEOGCS["Amersfoort",'
                  'DATUM["Amersfoort",SPHEROID["Bessel 1841",6377397.155,299.1528128]],'
                  'PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],'
                  'PROJECTION["Oblique_Stereographic"],PARAMETER["latitude_of_origin",52.1561605555556],'
                  'PARAMETER["central_meridian",5.38763888888889],PARAMETER["scale_factor",0.9999079],'
                  'PARAMETER["false_easting",155000],PARAMETER["false_northing",463000],UNIT["metre",1]],'
                  'VERT_CS["NAP",VERT_DATUM["Normaal Amsterdams Peil",2005],UNIT["metre",1]]]')
WKT_GEOGRAPHIC = ('GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563]],PRIMEM["Greenwich",0],'
                  'UNIT["degree",0.0174532925199433]]')
WKT_LINKS = ('PROJCS["odd",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563]],'
             'PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],'
             'PARAMETER["latitude_of_origin",0],PARAMETER["central_meridian",0],PARAMETER["scale_factor",1],'
             'PARAMETER["false_easting",0],PARAMETER["false_northing",0],UNIT["link",0.201168]]')


def test_units_from_wkt() -> None:
    """pyproj reads the CRS; only the projected CRS's axis unit counts (not an ellipsoid's or a datum's)."""
    assert crs_units(crs_from_wkt(WKT1_FT)) == ("ft", None)
    assert crs_units(crs_from_wkt(WKT2_USFT)) == ("us-ft", None)
    assert crs_units(crs_from_wkt(WKT_COMPOUND_M)) == ("m", "m")
    assert crs_units(crs_from_wkt(WKT_GEOGRAPHIC)) == (None, None)
    assert crs_units(crs_from_wkt(WKT_LINKS)) == (None, None)  # a unit without a name here: none stated
    assert crs_from_wkt("not wkt at all") is None
    assert crs_from_wkt('PROJCS["odd",UNIT["link",0.201168]]') is None  # a CRS pyproj cannot build


def test_las_units_from_wkt_vlr_only(tmp_path: Path) -> None:
    xyz, _ = sample_cloud(30, seed=7)
    header = laspy.LasHeader(point_format=0, version="1.4")
    header.vlrs.append(WktCoordinateSystemVlr(WKT2_USFT))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(str(tmp_path / "wkt.las"))
    assert read_point_cloud(tmp_path / "wkt.las").units == "us-ft"


# ------------------------------------------------------------------ real files


def test_autzen_feet_and_colours() -> None:
    cloud = read_point_cloud(shared_path("data/realworld/autzen_trim.las"))
    assert len(cloud) == 110_000 and cloud.source_format == "las"
    assert cloud.units == "ft"
    np.testing.assert_allclose(cloud.xyz.min(axis=0), [636001.76, 848935.20, 406.26], atol=0.01)
    np.testing.assert_allclose(cloud.xyz.max(axis=0), [637179.22, 849497.90, 520.51], atol=0.01)
    assert cloud.rgb is not None
    np.testing.assert_array_equal(cloud.rgb.max(axis=0), [236, 228, 219])


@pytest.mark.parametrize("name,points,lo,hi", [
    ("ahn3_cropped_1.laz", 640_510, (84808.30, 447412.80, -0.57), (85000.00, 447641.30, 19.40)),
    ("ahn3_cropped_2.laz", 208_432, (85000.00, 447412.80, -0.61), (85072.30, 447641.30, 26.33)),
])
def test_ahn3_tiles(name: str, points: int, lo: tuple, hi: tuple) -> None:
    cloud = read_point_cloud(shared_path(f"data/realworld/{name}"))
    assert len(cloud) == points and cloud.source_format == "laz"
    assert cloud.units is None and cloud.rgb is None
    np.testing.assert_allclose(cloud.xyz.min(axis=0), lo, atol=0.01)
    np.testing.assert_allclose(cloud.xyz.max(axis=0), hi, atol=0.01)


def test_office_pcd_and_its_finite_ply() -> None:
    pcd = read_point_cloud(shared_path("data/realworld/office1.pcd"))
    ply = read_point_cloud(shared_path("data/realworld/office1_finite.ply"))
    assert len(pcd) == 254_456 and pcd.dropped == 52_744 and len(pcd) + pcd.dropped == 307_200
    assert np.isfinite(pcd.xyz).all()
    np.testing.assert_allclose(pcd.xyz.min(axis=0), [-2.645, -2.196, 1.833], atol=0.001)
    np.testing.assert_allclose(pcd.xyz.max(axis=0), [1.504, 1.581, 5.364], atol=0.001)
    assert len(ply) == 254_456 and ply.dropped == 0
    np.testing.assert_array_equal(ply.xyz, pcd.xyz)
    np.testing.assert_array_equal(ply.rgb, pcd.rgb)
