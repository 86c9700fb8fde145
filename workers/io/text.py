"""XYZ / CSV reader: whitespace, comma or semicolon separated ``x y z [r g b ...]`` lines."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workers.io.colour import numbers_to_uint8
from workers.io.formats import PointCloud, check_point_limit, empty, malformed, sniff_format
from workers.io.textblock import TextTableError, parse_table

BLOCK_BYTES = 8 << 20
MAX_PREAMBLE_LINES = 100
_X_NAMES = ("x", "easting", "east")
_Y_NAMES = ("y", "northing", "north")
_Z_NAMES = ("z", "height", "elevation", "elev", "alt", "altitude")
_COLOUR_NAMES = (("r", "g", "b"), ("red", "green", "blue"))


@dataclass(frozen=True)
class TextLayout:
    """How the data lines of a text cloud are laid out."""

    delimiter: str | None       # None: runs of whitespace
    decimal_comma: bool         # "1,5;2,0;3,25" style numbers (only with ';')
    columns: int                # values per line
    xyz: tuple[int, int, int]   # column of x, y, z
    rgb: tuple[int, int, int] | None
    data_offset: int            # byte offset of the first data line


def _split(line: str, delimiter: str | None) -> list[str]:
    return [t.strip() for t in line.split(delimiter)] if delimiter is not None else line.split()


def _numbers(tokens: list[str]) -> bool:
    try:
        [float(t) for t in tokens]
    except ValueError:
        return False
    return bool(tokens)


def _delimiter(line: str) -> tuple[str | None, bool]:
    if ";" in line:
        return ";", "," in line
    if "," in line:
        return ",", False
    return None, False


def _header_columns(header: str | None, delimiter: str | None, columns: int) -> tuple[tuple, tuple | None]:
    """Column indices of x, y, z (and colours) named in a header line, else the positional default."""
    default_rgb = (3, 4, 5) if columns >= 6 else None
    if header is None:
        return (0, 1, 2), default_rgb
    names = [t.strip().strip("\"'").lstrip("/#").strip().lower() for t in _split(header, delimiter)]
    if len(names) != columns:
        return (0, 1, 2), default_rgb

    def find(options: tuple[str, ...]) -> int | None:
        return next((i for i, nm in enumerate(names) if nm in options), None)

    xyz = (find(_X_NAMES), find(_Y_NAMES), find(_Z_NAMES))
    if any(i is None for i in xyz):
        return (0, 1, 2), default_rgb
    for triple in _COLOUR_NAMES:
        idx = tuple(find((c,)) for c in triple)
        if all(i is not None for i in idx):
            return xyz, idx
    return xyz, None


def detect_layout(head: bytes, name: str, fmt: str, *, complete: bool = False) -> TextLayout:
    """Work out delimiter, column count, header and column roles from the first bytes of the file.

    complete: ``head`` is the whole file (so a header without data lines means an empty file).
    """
    if b"\x00" in head or sniff_format(head) is not None:
        raise malformed(name, fmt, head, "it holds binary data, not lines of numbers")
    offset = 3 if head.startswith(b"\xef\xbb\xbf") else 0
    preamble: list[str] = []
    for raw in head[offset:].splitlines(keepends=True)[:MAX_PREAMBLE_LINES]:
        line = raw.decode("utf-8", errors="replace").strip()
        if not line or line.startswith(("#", "//")):
            if line:
                preamble.append(line)
            offset += len(raw)
            continue
        delimiter, decimal_comma = _delimiter(line)
        tokens = _split(line.replace(",", ".") if decimal_comma else line, delimiter)
        if _numbers(tokens):
            if len(tokens) < 3:
                raise malformed(name, fmt, head, f"the first data line has {len(tokens)} values, "
                                "at least 3 (x y z) are needed")
            fits = [p for p in preamble if len(_split(p.lstrip("/#"), delimiter)) == len(tokens)]
            xyz, rgb = _header_columns(fits[-1] if fits else None, delimiter, len(tokens))
            return TextLayout(delimiter, decimal_comma, len(tokens), xyz, rgb, offset)
        if any(not p.startswith(("#", "//")) for p in preamble):
            raise malformed(name, fmt, head, f"line '{line[:60]}' is not a line of numbers")
        preamble.append(line)
        offset += len(raw)
    if complete and offset >= len(head):
        raise empty(name, fmt, "there are no data lines after the header")
    raise malformed(name, fmt, head, "no line of numbers found at the start of the file")


def read_text(
    path: Path,
    *,
    fmt: str = "xyz",
    max_points: int | None = None,
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> PointCloud:
    """Read a text cloud block by block; stops at the first block that takes it past ``max_points``.

    Returns PointCloud with xyz (N, 3) float64; rgb (N, 3) uint8 when colour columns hold colours.
    """
    path = Path(path)
    name = name or path.name
    size = path.stat().st_size
    if size == 0:
        raise empty(name, fmt, "0 bytes")
    with open(path, "rb") as f:
        head = f.read(min(size, 64 << 10))
        layout = detect_layout(head, name, fmt, complete=len(head) == size)
        f.seek(layout.data_offset)
        per_line = max(_bytes_per_line(head[layout.data_offset :]), 1.0)
        capacity = int((size - layout.data_offset) / per_line * 1.05) + 1024
        if max_points is not None:
            capacity = min(capacity, max_points + 1)
        xyz = np.zeros((capacity, 3), dtype=np.float64)
        colour = np.zeros((capacity, 3), dtype=np.float32) if layout.rgb else None
        n = 0
        carry = b""
        line_no = _line_number(head, layout.data_offset)
        while True:
            chunk = f.read(BLOCK_BYTES)
            block = carry + chunk
            if not chunk:
                carry = b""
            else:
                cut = block.rfind(b"\n") + 1
                block, carry = block[:cut], block[cut:]
            if block:
                table = _parse_block(block, layout, name, fmt, head, line_no)
                line_no += block.count(b"\n")
                k = table.shape[0]
                check_point_limit(n + k, max_points)  # at most one block read past the limit
                if n + k > xyz.shape[0]:
                    grow = max(int(xyz.shape[0] * 1.5), n + k)
                    xyz = _grown(xyz, grow)
                    colour = _grown(colour, grow) if colour is not None else None
                xyz[n : n + k] = table[:, list(layout.xyz)]
                if colour is not None and layout.rgb is not None:  # colour exists only for a layout with rgb
                    colour[n : n + k] = table[:, list(layout.rgb)]
                n += k
            if progress is not None:
                progress(min(f.tell() / size, 1.0) if chunk else 1.0)
            if not chunk:
                break
    if n == 0:
        raise empty(name, fmt, "there are no data lines")
    xyz.resize((n, 3), refcheck=False)
    rgb = None
    if colour is not None:
        colour.resize((n, 3), refcheck=False)
        rgb = numbers_to_uint8(colour)
    return PointCloud(xyz=xyz, rgb=rgb, units=None, source_format=fmt)


def _grown(array: np.ndarray, rows: int) -> np.ndarray:
    bigger = np.zeros((rows, array.shape[1]), dtype=array.dtype)
    bigger[: array.shape[0]] = array
    return bigger


def _bytes_per_line(sample: bytes) -> float:
    lines = sample.count(b"\n")
    return len(sample) / lines if lines else float(len(sample) or 1)


def _line_number(head: bytes, offset: int) -> int:
    return head[:offset].count(b"\n") + 1


def _parse_block(block: bytes, layout: TextLayout, name: str, fmt: str, head: bytes, first_line: int) -> np.ndarray:
    if layout.decimal_comma:
        block = block.replace(b",", b".")
    try:
        return parse_table(block, layout.columns, layout.delimiter)
    except TextTableError as e:
        raise malformed(
            name, fmt, head, f"line {first_line + e.line} ('{e.text[:60]}') is not {layout.columns} numbers"
        ) from e
