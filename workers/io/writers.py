"""Writers for every supported point-cloud format (the inverse of :mod:`workers.io.readers`).

``write_point_cloud`` picks the format from the file extension or ``fmt``. Besides the names of
:data:`~workers.io.formats.SUPPORTED_FORMATS`, ``fmt`` accepts encodings of the same formats:
``"ply-ascii"``, ``"ply-be"`` (binary big endian), ``"pcd-ascii"`` and ``"pcd-compressed"``
(``DATA binary_compressed``, LZF). The format-specific functions take further options.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import laspy
import numpy as np
from laspy.vlrs.known import GeoKeyDirectoryVlr, GeoKeyEntryStruct, GeoKeysHeaderStructs

from schemas.maps import UNIT_SCALES
from workers.io.formats import detect_format

# EPSG unit-of-measure codes of the GeoTIFF ProjLinearUnitsGeoKey (3076)
GEOTIFF_UNIT_CODES: dict[str, int] = {"m": 9001, "ft": 9002, "us-ft": 9003}
PROJ_LINEAR_UNITS_GEOKEY = 3076
GT_MODEL_TYPE_GEOKEY = 1024

_VARIANTS: dict[str, tuple[str, dict]] = {
    "las": ("las", {}),
    "laz": ("laz", {}),
    "ply": ("ply", {"encoding": "binary_little_endian"}),
    "ply-ascii": ("ply", {"encoding": "ascii"}),
    "ply-be": ("ply", {"encoding": "binary_big_endian"}),
    "pcd": ("pcd", {"data": "binary"}),
    "pcd-ascii": ("pcd", {"data": "ascii"}),
    "pcd-compressed": ("pcd", {"data": "binary_compressed"}),
    "xyz": ("xyz", {}),
    "csv": ("csv", {}),
    "npy": ("npy", {}),
}
WRITER_FORMATS: tuple[str, ...] = tuple(_VARIANTS)


def _check(xyz: np.ndarray, rgb: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != xyz.shape:
            raise ValueError(f"rgb must have shape {xyz.shape}, got {rgb.shape}")
        rgb = rgb.astype(np.uint8)
    return xyz, rgb


def write_point_cloud(
    path: Path,
    xyz: np.ndarray,
    rgb: np.ndarray | None = None,
    *,
    fmt: str | None = None,
    units: str = "m",
) -> None:
    """Write a cloud to ``path``.

    xyz: (N, 3) float64 coordinates; rgb: (N, 3) uint8 colours or None.
    fmt: a name of :data:`WRITER_FORMATS`, else taken from the extension of ``path``.
    units: "m" | "ft" | "us-ft". LAS/LAZ state non-metre units in a GeoKeyDirectory VLR
    (ProjLinearUnitsGeoKey); the other formats have no place for units and ignore them.
    """
    path = Path(path)
    name = fmt.lower() if fmt is not None else detect_format(path.name)
    if name not in _VARIANTS:
        raise ValueError(f"unknown output format {fmt!r}; use one of {', '.join(WRITER_FORMATS)}")
    if units not in UNIT_SCALES:
        raise ValueError(f"unknown units {units!r}; use one of {', '.join(UNIT_SCALES)}")
    base, options = _VARIANTS[name]
    if base in ("las", "laz"):
        write_las(path, xyz, rgb, units=units, compress=base == "laz")
    elif base == "ply":
        write_ply(path, xyz, rgb, **options)
    elif base == "pcd":
        write_pcd(path, xyz, rgb, **options)
    elif base in ("xyz", "csv"):
        write_text(path, xyz, rgb, delimiter="," if base == "csv" else " ", header=base == "csv")
    else:
        write_npy(path, xyz, rgb)


def geokey_directory_vlr(units: str) -> GeoKeyDirectoryVlr:
    """A GeoKeyDirectory VLR stating a projected model with linear units ``units`` (EPSG 9001/9002/9003)."""
    vlr = GeoKeyDirectoryVlr()
    header = GeoKeysHeaderStructs()
    header.key_directory_version = 1
    header.key_revision = 1
    header.minor_revision = 0
    keys = []
    for key_id, value in ((GT_MODEL_TYPE_GEOKEY, 1), (PROJ_LINEAR_UNITS_GEOKEY, GEOTIFF_UNIT_CODES[units])):
        entry = GeoKeyEntryStruct()
        entry.id = key_id
        entry.tiff_tag_location = 0
        entry.count = 1
        entry.value_offset = value
        keys.append(entry)
    header.number_of_keys = len(keys)
    vlr.geo_keys_header = header
    vlr.geo_keys = keys
    return vlr


def write_las(
    path: Path,
    xyz: np.ndarray,
    rgb: np.ndarray | None = None,
    *,
    units: str = "m",
    compress: bool | None = None,
    scale: float = 0.001,
    state_units: bool | None = None,
) -> None:
    """Write LAS 1.2 (point format 2 with rgb, else 0); LAZ when ``compress`` (default: by extension).

    xyz: (N, 3) float64; rgb: (N, 3) uint8, stored as 16-bit (v * 257, so 255 -> 65535).
    Scale ``scale`` on every axis (coarsened by powers of ten when the extent would overflow the
    32-bit integers), offset = floor of the minimum. The GeoKeyDirectory VLR with the
    units is written when ``state_units`` (default: only for units other than metres).
    """
    xyz, rgb = _check(xyz, rgb)
    path = Path(path)
    if compress is None:
        compress = path.suffix.lower() == ".laz"
    header = laspy.LasHeader(point_format=2 if rgb is not None else 0, version="1.2")
    if len(xyz) and not np.isfinite(xyz).all():
        raise ValueError("LAS cannot store non-finite coordinates")
    mins = xyz.min(axis=0) if len(xyz) else np.zeros(3)
    maxs = xyz.max(axis=0) if len(xyz) else np.zeros(3)
    offsets = np.floor(mins)
    # coarsen the scale by powers of ten until every axis fits the signed 32-bit integers
    span = float((maxs - offsets).max())
    while span / scale > 2**31 - 2:
        scale *= 10.0
    header.scales = np.array([scale, scale, scale])
    header.offsets = offsets
    if state_units is None:
        state_units = units != "m"
    if state_units:
        header.vlrs.append(geokey_directory_vlr(units))
    las = laspy.LasData(header)
    las.x = xyz[:, 0]
    las.y = xyz[:, 1]
    las.z = xyz[:, 2]
    if rgb is not None:
        wide = rgb.astype(np.uint16) * np.uint16(257)
        las.red = wide[:, 0]
        las.green = wide[:, 1]
        las.blue = wide[:, 2]
    with open(path, "wb") as f:  # a stream: laspy would pick compression from a path's extension
        las.write(f, do_compress=compress)


_PLY_TYPES = {np.dtype(np.float64): "double", np.dtype(np.float32): "float"}


def write_ply(
    path: Path,
    xyz: np.ndarray,
    rgb: np.ndarray | None = None,
    *,
    encoding: str = "binary_little_endian",
    coord_dtype: type = np.float64,
    comments: tuple[str, ...] = (),
) -> None:
    """Write a PLY vertex element: x, y, z (``coord_dtype`` double or float) and uchar red/green/blue.

    xyz: (N, 3) float64; rgb: (N, 3) uint8 or None.
    encoding: "binary_little_endian" | "binary_big_endian" | "ascii".
    """
    xyz, rgb = _check(xyz, rgb)
    ctype = np.dtype(coord_dtype)
    if ctype not in _PLY_TYPES:
        raise ValueError("coord_dtype must be float64 or float32")
    if encoding not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise ValueError(f"unknown PLY encoding {encoding!r}")
    n = xyz.shape[0]
    lines = ["ply", f"format {encoding} 1.0", *(f"comment {c}" for c in comments), f"element vertex {n}"]
    lines += [f"property {_PLY_TYPES[ctype]} {axis}" for axis in "xyz"]
    if rgb is not None:
        lines += [f"property uchar {c}" for c in ("red", "green", "blue")]
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")
    with open(path, "wb") as f:
        f.write(header)
        if encoding == "ascii":
            _write_rows_text(f, xyz.astype(ctype), rgb, " ", float_format=_float_format(ctype))
            return
        order: Literal["<", ">"] = "<" if encoding == "binary_little_endian" else ">"
        fields: list[tuple[str, Any]] = [(a, ctype.newbyteorder(order)) for a in "xyz"]
        if rgb is not None:
            fields += [(c, np.uint8) for c in ("red", "green", "blue")]
        rows = np.zeros(n, dtype=fields)
        for i, a in enumerate("xyz"):
            rows[a] = xyz[:, i]
        if rgb is not None:
            for i, c in enumerate(("red", "green", "blue")):
                rows[c] = rgb[:, i]
        f.write(rows.tobytes())


def _float_format(dtype: np.dtype) -> str:
    return "%.17g" if dtype == np.float64 else "%.9g"


def write_pcd(
    path: Path,
    xyz: np.ndarray,
    rgb: np.ndarray | None = None,
    *,
    data: str = "binary",
    coord_dtype: type = np.float64,
    width: int | None = None,
    height: int = 1,
) -> None:
    """Write PCD v0.7 with fields x y z (SIZE 8 or 4, TYPE F) and optional packed ``rgb`` (F 4, 0x00RRGGBB).

    xyz: (N, 3) float64 (NaN rows stay, as organised clouds mark pixels without depth);
    rgb: (N, 3) uint8 or None. data: "ascii" | "binary" | "binary_compressed".
    width/height: the organisation (default width = N, height = 1); width * height must equal N.
    """
    xyz, rgb = _check(xyz, rgb)
    n = xyz.shape[0]
    if width is None:
        width = n // height if height else 0
    if width * height != n:
        raise ValueError(f"width * height = {width * height} differs from the {n} points")
    if data not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"unknown PCD data encoding {data!r}")
    ctype = np.dtype(coord_dtype)
    if ctype not in _PLY_TYPES:
        raise ValueError("coord_dtype must be float64 or float32")
    names = ["x", "y", "z"]
    sizes = [ctype.itemsize] * 3
    if rgb is not None:
        names.append("rgb")
        sizes.append(4)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        f"FIELDS {' '.join(names)}\n"
        f"SIZE {' '.join(map(str, sizes))}\n"
        f"TYPE {' '.join('F' for _ in names)}\n"
        f"COUNT {' '.join('1' for _ in names)}\n"
        f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    ).encode("ascii")
    packed = None
    if rgb is not None:
        rgb32 = rgb.astype(np.uint32)
        packed = ((rgb32[:, 0] << 16) | (rgb32[:, 1] << 8) | rgb32[:, 2]).astype("<u4")
    with open(path, "wb") as f:
        f.write(header)
        if data == "ascii":
            values = xyz.astype(ctype)
            if packed is None:
                _write_rows_text(f, values, None, " ", float_format=_float_format(ctype))
            else:
                # the packed colour as a float32 printed exactly (PCL writes it the same way)
                colour = packed.view("<f4").astype(np.float64)
                table = np.column_stack([values.astype(np.float64), colour])
                fmt = " ".join([_float_format(ctype)] * 3 + ["%.9g"])
                np.savetxt(f, table, fmt=fmt)
            return
        columns = [xyz[:, i].astype(ctype.newbyteorder("<")) for i in range(3)]
        if packed is not None:
            columns.append(packed)
        if data == "binary":
            fields = [(nm, c.dtype) for nm, c in zip(names, columns, strict=True)]
            rows = np.zeros(n, dtype=fields)
            for nm, c in zip(names, columns, strict=True):
                rows[nm] = c
            f.write(rows.tobytes())
        else:
            import lzf

            raw = b"".join(c.tobytes() for c in columns)  # field-major, as PCL stores it
            compressed = lzf.compress(raw) if raw else b""
            if compressed is None:  # incompressible: LZF still needs a stream, allow some growth
                compressed = lzf.compress(raw, len(raw) + len(raw) // 16 + 64)
            f.write(np.array([len(compressed), len(raw)], dtype="<u4").tobytes())
            f.write(compressed)


def _write_rows_text(f, xyz: np.ndarray, rgb: np.ndarray | None, delimiter: str, *, float_format: str) -> None:
    """Write rows ``x y z [r g b]`` as text. xyz: (N, 3); rgb: (N, 3) uint8 or None."""
    if rgb is None:
        np.savetxt(f, xyz, fmt=float_format, delimiter=delimiter)
        return
    fmt = delimiter.join([float_format] * 3 + ["%d"] * 3)
    table = np.column_stack([xyz.astype(np.float64), rgb.astype(np.float64)])
    np.savetxt(f, table, fmt=fmt)


def write_text(
    path: Path,
    xyz: np.ndarray,
    rgb: np.ndarray | None = None,
    *,
    delimiter: str = " ",
    header: bool = False,
    float_format: str = "%.17g",
) -> None:
    """Write ``x y z [r g b]`` lines (XYZ with ``delimiter=" "``, CSV with ``","``), optionally a header line.

    xyz: (N, 3) float64; rgb: (N, 3) uint8 or None. The default float format round-trips float64 exactly.
    """
    xyz, rgb = _check(xyz, rgb)
    names = ["x", "y", "z"] + (["red", "green", "blue"] if rgb is not None else [])
    with open(path, "wb") as f:
        if header:
            f.write((delimiter.join(names) + "\n").encode("ascii"))
        _write_rows_text(f, xyz, rgb, delimiter, float_format=float_format)


def write_npy(path: Path, xyz: np.ndarray, rgb: np.ndarray | None = None) -> None:
    """``np.save`` of (N, 3) float64, or (N, 6) float64 with the colours 0..255 in columns 3..5."""
    xyz, rgb = _check(xyz, rgb)
    table = xyz if rgb is None else np.column_stack([xyz, rgb.astype(np.float64)])
    with open(path, "wb") as f:
        np.save(f, table, allow_pickle=False)

