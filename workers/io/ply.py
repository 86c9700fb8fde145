"""PLY reader (ascii, binary_little_endian, binary_big_endian) for the vertex element."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from workers.io.colour import numbers_to_uint8
from workers.io.formats import PointCloud, check_point_limit, empty, malformed, truncated
from workers.io.textblock import TextTableError, parse_table

MAX_HEADER_BYTES = 1 << 20
CHUNK_ROWS = 1_000_000

PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
ENCODINGS = ("ascii", "binary_little_endian", "binary_big_endian")
COLOUR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


@dataclass(frozen=True)
class PlyProperty:
    name: str
    dtype: str                       # numpy type code of the value (or list items)
    count_dtype: str | None = None   # numpy type code of the list length; None for scalars


@dataclass(frozen=True)
class PlyElement:
    name: str
    count: int
    properties: tuple[PlyProperty, ...]

    @property
    def has_lists(self) -> bool:
        return any(p.count_dtype is not None for p in self.properties)


@dataclass(frozen=True)
class PlyHeader:
    encoding: str
    elements: tuple[PlyElement, ...]
    body_offset: int


def parse_ply_header(f: BinaryIO, name: str) -> PlyHeader:
    """Parse the header from the start of ``f``; leaves ``f`` at the first body byte."""
    first = f.readline(16)
    if first.rstrip(b"\r\n") != b"ply":
        raise malformed(name, "ply", first, "it does not start with the line 'ply'")
    encoding: str | None = None
    elements: list[PlyElement] = []
    current: tuple[str, int, list[PlyProperty]] | None = None
    read = len(first)
    while True:
        raw = f.readline(MAX_HEADER_BYTES)
        read += len(raw)
        if not raw:
            raise truncated(name, "ply", None, read, "a header closed by 'end_header'")
        if read > MAX_HEADER_BYTES:
            raise malformed(name, "ply", first, "no 'end_header' within the first MiB")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError as e:
            raise malformed(name, "ply", first, "the header holds non-ASCII bytes") from e
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        key = words[0]
        if key == "format":
            if len(words) < 2 or words[1] not in ENCODINGS:
                raise malformed(name, "ply", first, f"unknown format line '{line}'")
            encoding = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise malformed(name, "ply", first, f"bad element line '{line}'")
            if current is not None:
                elements.append(PlyElement(current[0], current[1], tuple(current[2])))
            current = (words[1], int(words[2]), [])
        elif key == "property":
            if current is None:
                raise malformed(name, "ply", first, "a property precedes every element")
            current[2].append(_parse_property(words, name, first, line))
        elif key == "end_header":
            break
        else:
            raise malformed(name, "ply", first, f"unexpected header line '{line[:80]}'")
    if current is not None:
        elements.append(PlyElement(current[0], current[1], tuple(current[2])))
    if encoding is None:
        raise malformed(name, "ply", first, "the header has no 'format' line")
    return PlyHeader(encoding=encoding, elements=tuple(elements), body_offset=read)


def _parse_property(words: list[str], name: str, first: bytes, line: str) -> PlyProperty:
    if len(words) == 5 and words[1] == "list":
        if words[2] not in PLY_TYPES or words[3] not in PLY_TYPES:
            raise malformed(name, "ply", first, f"unknown type in '{line}'")
        return PlyProperty(words[4], PLY_TYPES[words[3]], PLY_TYPES[words[2]])
    if len(words) == 3 and words[1] in PLY_TYPES:
        return PlyProperty(words[2], PLY_TYPES[words[1]])
    raise malformed(name, "ply", first, f"bad property line '{line}'")


def read_ply(
    path: Path,
    *,
    max_points: int | None = None,
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> PointCloud:
    """Read the ``vertex`` element of a PLY file: x, y, z (any numeric types, any order), optional colours.

    Returns PointCloud with xyz (N, 3) float64 and rgb (N, 3) uint8 or None.
    """
    path = Path(path)
    name = name or path.name
    size = path.stat().st_size
    if size == 0:
        raise empty(name, "ply", "0 bytes")
    with open(path, "rb") as f:
        header = parse_ply_header(f, name)
        index = next((i for i, e in enumerate(header.elements) if e.name in ("vertex", "vertices")), None)
        if index is None:
            raise malformed(name, "ply", b"ply\n", "the header has no 'vertex' element")
        vertex = header.elements[index]
        props = {p.name: p for p in vertex.properties}
        missing = [a for a in "xyz" if a not in props]
        if missing:
            raise malformed(name, "ply", b"ply\n", f"the vertex element lacks {', '.join(missing)}")
        if vertex.count == 0:
            raise empty(name, "ply", "the header announces 0 vertices")
        check_point_limit(vertex.count, max_points)
        colours = next((c for c in COLOUR_NAMES if all(n in props for n in c)), None)
        wanted = ["x", "y", "z"] + (list(colours) if colours else [])
        if header.encoding == "ascii":
            table = _read_ascii(f, header, index, wanted, name, size, progress)
        else:
            table = _read_binary(f, header, index, wanted, name, size, progress)
    xyz = np.ascontiguousarray(table[0])
    rgb = None
    if colours is not None and table[1] is not None:  # the readers return colours when they are wanted
        rgb = numbers_to_uint8(table[1])
    return PointCloud(xyz=xyz, rgb=rgb, units=None, source_format="ply")


def _row_dtype(element: PlyElement, order: str) -> np.dtype:
    return np.dtype([(f"{i}_{p.name}", order + p.dtype) for i, p in enumerate(element.properties)])


def _read_binary(
    f: BinaryIO,
    header: PlyHeader,
    index: int,
    wanted: list[str],
    name: str,
    size: int,
    progress: Callable[[float], None] | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    order = "<" if header.encoding == "binary_little_endian" else ">"
    for element in header.elements[:index]:
        _skip_binary_element(f, element, order, name, size)
    vertex = header.elements[index]
    n = vertex.count
    xyz = np.zeros((n, 3), dtype=np.float64)
    colour = np.zeros((n, 3), dtype=np.float64) if len(wanted) > 3 else None
    if vertex.has_lists:
        _read_binary_rows_with_lists(f, vertex, order, wanted, xyz, colour, name, size)
        if progress is not None:
            progress(1.0)
        return xyz, colour
    dtype = _row_dtype(vertex, order)
    fields = {p.name: f"{i}_{p.name}" for i, p in enumerate(vertex.properties)}
    expected = f.tell() + n * dtype.itemsize
    if size < expected:
        raise truncated(name, "ply", expected, size, f"{n} vertices of {dtype.itemsize} bytes")
    done = 0
    while done < n:
        k = min(CHUNK_ROWS, n - done)
        rows = np.fromfile(f, dtype=dtype, count=k)
        if rows.shape[0] != k:
            raise truncated(name, "ply", expected, size, f"{n} vertices")
        for axis, a in enumerate("xyz"):
            xyz[done : done + k, axis] = rows[fields[a]]
        if colour is not None:
            for c, cname in enumerate(wanted[3:]):
                colour[done : done + k, c] = rows[fields[cname]]
        done += k
        if progress is not None:
            progress(done / n)
    return xyz, colour


def _skip_binary_element(f: BinaryIO, element: PlyElement, order: str, name: str, size: int) -> None:
    if not element.has_lists:
        f.seek(element.count * _row_dtype(element, order).itemsize, 1)
        if f.tell() > size:
            raise truncated(name, "ply", f.tell(), size, f"{element.count} '{element.name}' entries")
        return
    for _ in range(element.count):
        for p in element.properties:
            if p.count_dtype is None:
                f.seek(np.dtype(p.dtype).itemsize, 1)
                continue
            raw = f.read(np.dtype(p.count_dtype).itemsize)
            if len(raw) < np.dtype(p.count_dtype).itemsize:
                raise truncated(name, "ply", None, size, f"{element.count} '{element.name}' entries")
            length = int(np.frombuffer(raw, dtype=order + p.count_dtype)[0])
            f.seek(length * np.dtype(p.dtype).itemsize, 1)
    if f.tell() > size:
        raise truncated(name, "ply", f.tell(), size, f"{element.count} '{element.name}' entries")


def _read_binary_rows_with_lists(
    f: BinaryIO,
    vertex: PlyElement,
    order: str,
    wanted: list[str],
    xyz: np.ndarray,
    colour: np.ndarray | None,
    name: str,
    size: int,
) -> None:
    """Row-by-row reading of a vertex element that carries list properties (rare; slow path)."""
    slots = {a: ("xyz", i) for i, a in enumerate("xyz")}
    slots.update({c: ("colour", i) for i, c in enumerate(wanted[3:])})
    for row in range(vertex.count):
        for p in vertex.properties:
            if p.count_dtype is None:
                width = np.dtype(p.dtype).itemsize
                raw = f.read(width)
                if len(raw) < width:
                    raise truncated(name, "ply", None, size, f"{vertex.count} vertices")
                if p.name in slots:
                    target, col = slots[p.name]
                    value = float(np.frombuffer(raw, dtype=order + p.dtype)[0])
                    dest = xyz if target == "xyz" else colour
                    assert dest is not None  # colour slots exist only when colours are read
                    dest[row, col] = value
                continue
            cw = np.dtype(p.count_dtype).itemsize
            raw = f.read(cw)
            if len(raw) < cw:
                raise truncated(name, "ply", None, size, f"{vertex.count} vertices")
            length = int(np.frombuffer(raw, dtype=order + p.count_dtype)[0])
            f.seek(length * np.dtype(p.dtype).itemsize, 1)


def _read_ascii(
    f: BinaryIO,
    header: PlyHeader,
    index: int,
    wanted: list[str],
    name: str,
    size: int,
    progress: Callable[[float], None] | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    body = f.read()
    newlines = np.flatnonzero(np.frombuffer(body, dtype=np.uint8) == 10)
    skip = sum(e.count for e in header.elements[:index])
    vertex = header.elements[index]
    n = vertex.count
    ends_with_newline = body.endswith(b"\n")
    lines_present = len(newlines) + (0 if ends_with_newline or not body else 1)
    if lines_present < skip + n:
        raise truncated(name, "ply", None, size, f"{n} vertex lines (only {max(lines_present - skip, 0)})")
    start = int(newlines[skip - 1]) + 1 if skip else 0
    end = int(newlines[skip + n - 1]) + 1 if skip + n - 1 < len(newlines) else len(body)
    block = body[start:end]
    cut_at_end = end == len(body) and not ends_with_newline
    del body
    positions = {p.name: i for i, p in enumerate(vertex.properties)}
    if vertex.has_lists:
        table = _ascii_rows_with_lists(block, vertex, name)
    else:
        try:
            table = parse_table(block, len(vertex.properties))
        except TextTableError as e:
            if cut_at_end and e.line == block.count(b"\n"):
                raise truncated(name, "ply", None, size, f"{n} complete vertex lines") from e
            raise malformed(
                name, "ply", b"ply\n", f"vertex line {e.line + 1} is not {len(vertex.properties)} numbers"
            ) from e
    if table.shape[0] != n:
        raise truncated(name, "ply", None, size, f"{n} vertex lines (only {table.shape[0]})")
    for p in vertex.properties:  # round each value to what its declared type holds
        if p.count_dtype is None and p.dtype == "f4":
            column = positions[p.name]
            table[:, column] = table[:, column].astype(np.float32)
    xyz = table[:, [positions[a] for a in "xyz"]]
    colour = table[:, [positions[c] for c in wanted[3:]]] if len(wanted) > 3 else None
    if progress is not None:
        progress(1.0)
    return xyz, colour


def _ascii_rows_with_lists(block: bytes, vertex: PlyElement, name: str) -> np.ndarray:
    """(n, properties) table of the scalar values of ascii rows with lists (lists skipped, slot left 0)."""
    rows = block.split(b"\n")
    if rows and not rows[-1].strip():
        rows = rows[:-1]
    table = np.zeros((len(rows), len(vertex.properties)), dtype=np.float64)
    for r, raw in enumerate(rows):
        tokens = raw.split()
        pos = 0
        try:
            for c, p in enumerate(vertex.properties):
                if p.count_dtype is None:
                    table[r, c] = float(tokens[pos])
                    pos += 1
                else:
                    pos += 1 + int(tokens[pos])
        except (IndexError, ValueError) as e:
            raise malformed(name, "ply", b"ply\n", f"vertex line {r + 1} does not match the header") from e
    return table

