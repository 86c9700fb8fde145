"""PCD (Point Cloud Library) reader: DATA ascii, binary and binary_compressed (LZF)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from workers.io.colour import numbers_to_uint8
from workers.io.formats import PointCloud, check_point_limit, empty, malformed, truncated
from workers.io.textblock import TextTableError, parse_table

MAX_HEADER_LINES = 64
MAX_FIELD_COUNT = 1 << 16  # values per field (PCL's widest descriptors hold a few hundred)
DATA_ENCODINGS = ("ascii", "binary", "binary_compressed")
_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8",
          ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8"}


@dataclass(frozen=True)
class PcdField:
    name: str
    dtype: str   # numpy type code, little endian
    count: int

    @property
    def nbytes(self) -> int:
        return np.dtype(self.dtype).itemsize * self.count


@dataclass(frozen=True)
class PcdHeader:
    fields: tuple[PcdField, ...]
    width: int
    height: int
    points: int
    data: str
    body_offset: int

    def row_dtype(self) -> np.dtype:
        """Structured dtype of one point (fields renamed ``f<i>`` since names like ``_`` repeat)."""
        return np.dtype([(f"f{i}", "<" + fd.dtype, (fd.count,)) for i, fd in enumerate(self.fields)])

    def index(self, name: str) -> int | None:
        return next((i for i, fd in enumerate(self.fields) if fd.name == name), None)


def parse_pcd_header(f: BinaryIO, name: str) -> PcdHeader:
    """Parse a PCD header from the start of ``f``; leaves ``f`` at the first body byte."""
    head = f.read(16)
    f.seek(0)
    values: dict[str, list[str]] = {}
    read = 0
    for _ in range(MAX_HEADER_LINES):
        raw = f.readline(4096)
        read += len(raw)
        if not raw:
            if not values:
                raise malformed(name, "pcd", head, "it has no PCD header")
            raise truncated(name, "pcd", None, read, "a header closed by a DATA line")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError as e:
            raise malformed(name, "pcd", head, "the header holds non-ASCII bytes") from e
        if not line or line.startswith("#"):
            continue
        words = line.split()
        key = words[0].upper()
        if key not in ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
                       "POINTS", "DATA"):
            raise malformed(name, "pcd", head, f"unexpected header line '{line[:80]}'")
        values[key] = words[1:]
        if key == "DATA":
            break
    else:
        raise malformed(name, "pcd", head, "no DATA line within the header")
    return _build_header(values, read, name, head)


def _ints(values: dict[str, list[str]], key: str, name: str, head: bytes) -> list[int]:
    try:
        return [int(v) for v in values[key]]
    except ValueError as e:
        raise malformed(name, "pcd", head, f"{key} must hold integers") from e


def _one_int(values: dict[str, list[str]], key: str, name: str, head: bytes) -> int:
    numbers = _ints(values, key, name, head)
    if len(numbers) != 1:
        raise malformed(name, "pcd", head, f"{key} must hold one integer, not {len(numbers)}")
    return numbers[0]


def _build_header(values: dict[str, list[str]], read: int, name: str, head: bytes) -> PcdHeader:
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "DATA"):
        if key not in values or not values[key]:
            raise malformed(name, "pcd", head, f"the header lacks {key}")
    names = values["FIELDS"]
    sizes = _ints(values, "SIZE", name, head)
    types = [t.upper() for t in values["TYPE"]]
    counts = _ints(values, "COUNT", name, head) if "COUNT" in values else [1] * len(names)
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise malformed(name, "pcd", head, "FIELDS, SIZE, TYPE and COUNT differ in length")
    fields = []
    for fname, size, ftype, count in zip(names, sizes, types, counts, strict=True):
        code = _TYPES.get((ftype, size))
        if code is None or not 1 <= count <= MAX_FIELD_COUNT:
            raise malformed(name, "pcd", head, f"field '{fname}' has unsupported TYPE {ftype} SIZE {size} "
                            f"COUNT {count}")
        fields.append(PcdField(fname, code, count))
    width = _one_int(values, "WIDTH", name, head)
    height = _one_int(values, "HEIGHT", name, head) if "HEIGHT" in values else 1
    points = _one_int(values, "POINTS", name, head) if "POINTS" in values else width * height
    data = values["DATA"][0].lower()
    if data not in DATA_ENCODINGS:
        raise malformed(name, "pcd", head, f"unknown DATA encoding '{data}'")
    if min(width, height, points) < 0:
        raise malformed(name, "pcd", head, "WIDTH, HEIGHT and POINTS must not be negative")
    return PcdHeader(tuple(fields), width, height, points, data, read)


def read_pcd(
    path: Path,
    *,
    max_points: int | None = None,
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> PointCloud:
    """Read fields x y z and optional colour (packed ``rgb``/``rgba`` or ``r g b``) of a PCD file.

    Organised clouds (HEIGHT > 1) lose their rows with a NaN coordinate, counted in ``dropped``.
    Returns PointCloud with xyz (N, 3) float64 and rgb (N, 3) uint8 or None.
    """
    path = Path(path)
    name = name or path.name
    size = path.stat().st_size
    if size == 0:
        raise empty(name, "pcd", "0 bytes")
    with open(path, "rb") as f:
        header = parse_pcd_header(f, name)
        head = b"# .PCD"
        missing = [a for a in "xyz" if header.index(a) is None]
        if missing:
            raise malformed(name, "pcd", head, f"the fields lack {', '.join(missing)}")
        n = header.points
        if n == 0:
            raise empty(name, "pcd", "the header announces 0 points")
        check_point_limit(n, max_points)
        if header.data == "ascii":
            columns = _read_ascii(f, header, name, size)
        elif header.data == "binary":
            columns = _read_binary(f, header, name, size)
        else:
            columns = _read_compressed(f, header, name, size)
    if progress is not None:
        progress(1.0)
    xyz = np.zeros((n, 3), dtype=np.float64)
    for axis, a in enumerate("xyz"):
        i = header.index(a)
        assert i is not None  # checked above: the fields have x, y and z
        xyz[:, axis] = columns[i][:, 0]
    rgb = _colours(header, columns)
    dropped = 0
    if header.height > 1:
        keep = ~np.isnan(xyz).any(axis=1)
        dropped = int(n - np.count_nonzero(keep))
        if dropped:
            xyz = xyz[keep]
            rgb = rgb[keep] if rgb is not None else None
    return PointCloud(xyz=xyz, rgb=rgb, units=None, source_format="pcd", dropped=dropped)


def _colours(header: PcdHeader, columns: list[np.ndarray]) -> np.ndarray | None:
    for packed_name in ("rgb", "rgba"):
        i = header.index(packed_name)
        if i is None:
            continue
        fd = header.fields[i]
        col = columns[i][:, 0]
        if fd.dtype == "f4":
            bits = col.astype("<f4").view("<u4")
        elif fd.dtype in ("u4", "i4"):
            bits = col.astype(np.int64).astype("<u4")
        else:
            return None
        out = np.zeros((bits.shape[0], 3), dtype=np.uint8)
        out[:, 0] = (bits >> 16) & 0xFF
        out[:, 1] = (bits >> 8) & 0xFF
        out[:, 2] = bits & 0xFF
        return out
    separate = [i for i in (header.index(c) for c in ("r", "g", "b")) if i is not None]
    if len(separate) == 3:
        return numbers_to_uint8(np.column_stack([columns[i][:, 0] for i in separate]))
    return None


def _split_rows(rows: np.ndarray, header: PcdHeader) -> list[np.ndarray]:
    """Per-field (N, count) arrays of a structured row array."""
    return [rows[f"f{i}"].reshape(rows.shape[0], fd.count) for i, fd in enumerate(header.fields)]


def _read_binary(f: BinaryIO, header: PcdHeader, name: str, size: int) -> list[np.ndarray]:
    dtype = header.row_dtype()
    expected = header.body_offset + header.points * dtype.itemsize
    if size < expected:
        raise truncated(name, "pcd", expected, size, f"{header.points} points of {dtype.itemsize} bytes")
    rows = np.fromfile(f, dtype=dtype, count=header.points)
    if rows.shape[0] != header.points:
        raise truncated(name, "pcd", expected, size, f"{header.points} points")
    return _split_rows(rows, header)


def _read_compressed(f: BinaryIO, header: PcdHeader, name: str, size: int) -> list[np.ndarray]:
    import lzf

    sizes = f.read(8)
    if len(sizes) < 8:
        raise truncated(name, "pcd", header.body_offset + 8, size, "the compressed block sizes")
    compressed_size, raw_size = (int(v) for v in np.frombuffer(sizes, dtype="<u4"))
    point_bytes = header.row_dtype().itemsize
    if raw_size != header.points * point_bytes:
        raise malformed(
            name, "pcd", b"# .PCD",
            f"the compressed block unpacks to {raw_size} bytes, not {header.points} x {point_bytes}",
        )
    expected = header.body_offset + 8 + compressed_size
    if size < expected:
        raise truncated(name, "pcd", expected, size, f"an LZF block of {compressed_size} bytes")
    block = f.read(compressed_size)
    try:
        raw = lzf.decompress(block, raw_size)
    except ValueError as e:
        raise malformed(name, "pcd", b"# .PCD", "the LZF-compressed block is corrupt") from e
    del block
    if raw is None or len(raw) != raw_size:
        raise malformed(name, "pcd", b"# .PCD", "the LZF-compressed block is corrupt")
    columns = []
    start = 0
    n = header.points
    for fd in header.fields:
        stop = start + n * fd.nbytes
        columns.append(np.frombuffer(raw, dtype="<" + fd.dtype, count=n * fd.count, offset=start)
                       .reshape(n, fd.count))
        start = stop
    return columns


def _read_ascii(f: BinaryIO, header: PcdHeader, name: str, size: int) -> list[np.ndarray]:
    body = f.read()
    width = sum(fd.count for fd in header.fields)
    try:
        table = parse_table(body, width)
    except TextTableError as e:
        last = body.rstrip(b"\r\n").count(b"\n")
        if not body.endswith(b"\n") and e.line == last:
            raise truncated(name, "pcd", None, size, f"{header.points} complete lines") from e
        raise malformed(name, "pcd", b"# .PCD", f"data line {e.line + 1} is not {width} numbers") from e
    if table.shape[0] < header.points:
        raise truncated(name, "pcd", None, size, f"{header.points} lines (only {table.shape[0]})")
    if table.shape[0] > header.points:
        raise malformed(name, "pcd", b"# .PCD", f"{table.shape[0]} data lines for POINTS {header.points}")
    columns = []
    start = 0
    for fd in header.fields:
        column = table[:, start : start + fd.count]
        if fd.dtype == "f4":  # the value the field's SIZE/TYPE can hold
            column = column.astype(np.float32).astype(np.float64)
        columns.append(column)
        start += fd.count
    return columns
