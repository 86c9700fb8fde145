"""LAS / LAZ reader (laspy + lazrs) with unit detection from GeoKeys and WKT VLRs."""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from pathlib import Path

import laspy
import numpy as np

from tiles.tolerance import tol
from workers.io.colour import wide_to_uint8
from workers.io.formats import PointCloud, check_point_limit, empty, malformed, truncated

CHUNK_POINTS = 1_000_000
VLR_HEADER_BYTES = 54
EVLR_HEADER_BYTES = 60
# the smallest a LAZ chunk can be: it starts with one point stored raw (point format 0: 20 bytes)
MIN_LAZ_CHUNK_BYTES = 20
# a chunk may decode to more than the header's points (a fixed chunk size above a small cloud), up to this
MAX_LAZ_CHUNK_BYTES = 64 << 20

# GeoTIFF keys naming linear units, and the EPSG unit codes we map
PROJ_LINEAR_UNITS_GEOKEY = 3076
GEOG_LINEAR_UNITS_GEOKEY = 2052
EPSG_UNITS: dict[int, str] = {9001: "m", 9002: "ft", 9003: "us-ft"}
# metres per unit of each name, to recognise WKT UNIT factors
_UNIT_FACTORS: tuple[tuple[float, str], ...] = ((1.0, "m"), (0.3048, "ft"), (1200.0 / 3937.0, "us-ft"))


def read_las(
    path: Path,
    *,
    max_points: int | None = None,
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> PointCloud:
    """Read a LAS or LAZ file: coordinates with scale/offset applied, colours, stated units.

    Returns PointCloud with xyz (N, 3) float64, rgb (N, 3) uint8 for point formats with colour
    (16-bit colours scaled down; files storing 8-bit values in the 16-bit fields kept as they are).
    """
    path = Path(path)
    name = name or path.name
    size = path.stat().st_size
    fmt_guess = "laz" if Path(name).suffix.lower() == ".laz" else "las"
    if size == 0:
        raise empty(name, fmt_guess, "0 bytes")
    with open(path, "rb") as f:
        head = f.read(375)
    if not head.startswith(b"LASF"):
        raise malformed(name, fmt_guess, head, "it does not start with the LAS signature 'LASF'")
    if len(head) < 227:
        raise truncated(name, fmt_guess, 227, size, "a 227-byte public header block")
    _check_record_counts(path, head, size, name, fmt_guess)
    if head[104] & 0xC0 == 0x80:  # compressed point format (laspy's test): lazrs trusts the chunk table
        check_point_limit(_header_points(head), max_points)
        chunk_table = _check_chunk_table(path, head, size, name)
    try:
        reader = laspy.open(str(path))
    except laspy.errors.LaspyException as e:
        if _header_end(head) > size:
            raise truncated(name, fmt_guess, _header_end(head), size, "a header with VLRs") from e
        raise malformed(name, fmt_guess, head, f"the header cannot be read ({e})") from e
    except (ValueError, EOFError, OSError, struct.error) as e:
        raise truncated(name, fmt_guess, _header_end(head), size, "a complete header") from e
    except BaseException as e:
        if not _lazrs_panic(e):
            raise
        raise malformed(name, fmt_guess, head, f"the LAZ decoder refused the header ({e})") from e
    with reader:
        header = reader.header
        fmt = "laz" if header.are_points_compressed else "las"
        count = int(header.point_count)
        if count == 0:
            raise empty(name, fmt, "the header announces 0 points")
        check_point_limit(count, max_points)
        if header.are_points_compressed:
            _check_chunk_entries(path, header, chunk_table, name, head)
        record_size = header.point_format.size
        if not header.are_points_compressed:
            expected = header.offset_to_point_data + count * record_size
            if size < expected:
                raise truncated(name, fmt, expected, size, f"{count} points of {record_size} bytes")
        units = units_from_vlrs(list(header.vlrs) + list(reader.evlrs or []))
        dims = set(header.point_format.dimension_names)
        has_rgb = {"red", "green", "blue"} <= dims
        xyz = np.zeros((count, 3), dtype=np.float64)
        wide = np.zeros((count, 3), dtype=np.uint16) if has_rgb else None
        scales = np.asarray(header.scales, dtype=np.float64)
        offsets = np.asarray(header.offsets, dtype=np.float64)
        done = 0
        try:
            for chunk in reader.chunk_iterator(CHUNK_POINTS):
                k = len(chunk)
                if done + k > count:
                    k = count - done
                for axis, raw in enumerate(("X", "Y", "Z")):
                    column = xyz[done : done + k, axis]
                    np.multiply(np.asarray(chunk[raw][:k]), scales[axis], out=column)
                    column += offsets[axis]
                if wide is not None:
                    for c, dim in enumerate(("red", "green", "blue")):
                        wide[done : done + k, c] = np.asarray(chunk[dim][:k])
                done += k
                if progress is not None:
                    progress(done / count)
                if done >= count:
                    break
        except BaseException as e:  # lazrs/laspy raise several types for a cut or corrupt body, lazrs panics
            if not isinstance(e, Exception) and not _lazrs_panic(e):
                raise
            if fmt == "laz" and _laz_cut(path, header.offset_to_point_data, size, e):
                raise truncated(name, fmt, None, size, f"{count} compressed points") from e
            raise malformed(name, fmt, head, f"the point records cannot be decoded ({e})") from e
    if done < count:
        raise truncated(name, fmt, None, size, f"{count} points (only {done} present)")
    rgb = wide_to_uint8(wide) if wide is not None else None
    return PointCloud(xyz=xyz, rgb=rgb, units=units, source_format=fmt)


def _lazrs_panic(error: BaseException) -> bool:
    """Whether ``error`` is a Rust panic inside lazrs (pyo3's PanicException is a BaseException)."""
    return type(error).__name__ == "PanicException"


def _header_end(head: bytes) -> int:
    """Offset to point data stated in a public header block (bytes 96..100)."""
    return struct.unpack_from("<I", head, 96)[0] if len(head) >= 100 else 227


def _check_record_counts(path: Path, head: bytes, size: int, name: str, fmt: str) -> None:
    """Refuse a header whose VLRs or EVLRs cannot fit in the file, before laspy reads them one by one
    (a VLR count of 4 billion in a 900-byte file kept it looping for hours; an EVLR claiming 2**63 bytes
    made it allocate them)."""
    header_size, point_offset, vlrs = struct.unpack_from("<HII", head, 94)
    if point_offset > size:
        raise truncated(name, fmt, point_offset, size, "a header with VLRs")
    if header_size + vlrs * VLR_HEADER_BYTES > point_offset:
        raise malformed(name, fmt, head, f"the header announces {vlrs} VLRs, more than fit before the point "
                        f"data at byte {point_offset}")
    if head[25] < 4 or len(head) < 247:
        return
    position, evlrs = struct.unpack_from("<QI", head, 235)
    if evlrs == 0:
        return
    with open(path, "rb") as f:
        for _ in range(evlrs):  # each step moves on by at least 60 bytes, so at most size / 60 steps
            if position + EVLR_HEADER_BYTES > size:
                raise truncated(name, fmt, position + EVLR_HEADER_BYTES, size, f"{evlrs} extended VLRs")
            f.seek(position + 20)
            position += EVLR_HEADER_BYTES + struct.unpack("<Q", f.read(8))[0]
    if position > size:
        raise truncated(name, fmt, position, size, f"{evlrs} extended VLRs")


def _header_points(head: bytes) -> int:
    """The point count of a public header block (LAS 1.4: the larger of the legacy and 64-bit counts)."""
    points = struct.unpack_from("<I", head, 107)[0]
    if head[25] >= 4 and len(head) >= 255:
        points = max(points, struct.unpack_from("<Q", head, 247)[0])
    return points


def _check_chunk_table(path: Path, head: bytes, size: int, name: str) -> int:
    """Refuse a LAZ chunk table that cannot be right before lazrs sizes its buffers from it (a chunk
    count of 4 billion in a 700-byte file made it allocate 66 GB, which aborts the whole process).
    Returns the table's offset."""
    point_offset = struct.unpack_from("<I", head, 96)[0]
    points = _header_points(head)
    with open(path, "rb") as f:
        f.seek(point_offset)
        raw = f.read(8)
        if len(raw) < 8:
            raise truncated(name, "laz", point_offset + 8, size, "the offset of the chunk table")
        table = struct.unpack("<q", raw)[0]
        if table == -1 and size >= 8:  # a streaming writer leaves the offset in the last 8 bytes
            f.seek(size - 8)
            table = struct.unpack("<q", f.read(8))[0]
        if table < point_offset + 8 or table + 8 > size:
            raise truncated(name, "laz", max(table, 0) + 8, size, "a chunk table")
        f.seek(table)
        version, chunks = struct.unpack("<II", f.read(8))
    if version != 0:
        raise malformed(name, "laz", head, f"the chunk table has version {version}, not 0")
    fit = (table - point_offset - 8) // MIN_LAZ_CHUNK_BYTES
    if chunks > max(points, 1) or chunks > fit:
        raise malformed(name, "laz", head, f"the chunk table lists {chunks} chunks for {points} points "
                        f"in {table - point_offset - 8} bytes")
    return table


def _check_chunk_entries(path: Path, header: laspy.LasHeader, table: int, name: str, head: bytes) -> None:
    """Refuse LAZ chunks that lazrs would size its buffers from beyond reason (one chunk claiming
    761 million points in a 600-byte file made it allocate and fill 21 GB): every chunk's bytes lie
    between the points' start and the chunk table, and a chunk decodes to no more than the header's
    points or :data:`MAX_LAZ_CHUNK_BYTES`, whichever is larger."""
    import lazrs

    try:
        record = header.vlrs[header.vlrs.index("LasZipVlr")].record_data
        vlr = lazrs.LazVlr(record)
        with open(path, "rb") as f:
            f.seek(header.offset_to_point_data)
            entries = lazrs.read_chunk_table(f, vlr)
        item = int(vlr.item_size())
    except BaseException as e:
        if not isinstance(e, Exception) and not _lazrs_panic(e):
            raise
        raise malformed(name, "laz", head, f"the chunk table cannot be read ({e})") from e
    room = table - header.offset_to_point_data - 8
    if sum(int(n_bytes) for _, n_bytes in entries) > room:
        raise malformed(name, "laz", head, f"the chunks' sizes add up to more than the {room} bytes before "
                        "the chunk table")
    most = max(int(header.point_count), MAX_LAZ_CHUNK_BYTES // max(item, 1))
    biggest = max((int(n_points) for n_points, _ in entries), default=0)
    if biggest > most:
        raise malformed(name, "laz", head, f"a chunk claims {biggest} points, the header {header.point_count}")


def _laz_cut(path: Path, offset_to_point_data: int, size: int, error: BaseException) -> bool:
    """Whether a LAZ decoding error is due to the file ending early (chunk table beyond the end, EOF)."""
    text = str(error).lower()
    if "fill whole buffer" in text or "eof" in text or "end of file" in text:
        return True
    with open(path, "rb") as f:
        f.seek(offset_to_point_data)
        raw = f.read(8)
    if len(raw) < 8:
        return True
    table_offset = struct.unpack("<q", raw)[0]
    return table_offset >= size


def units_from_vlrs(vlrs: list) -> str | None:
    """Linear units a LAS file states: GeoKey 3076 (projected), else 2052, else the WKT CRS's unit."""
    keys: dict[int, int] = {}
    wkt: str | None = None
    for vlr in vlrs:
        geo_keys = getattr(vlr, "geo_keys", None)
        if geo_keys is not None:
            for key in geo_keys:
                if key.tiff_tag_location == 0 and key.count == 1:
                    keys.setdefault(int(key.id), int(key.value_offset))
        text = getattr(vlr, "string", None)
        if isinstance(text, str) and text.strip() and wkt is None:
            wkt = text
    for key_id in (PROJ_LINEAR_UNITS_GEOKEY, GEOG_LINEAR_UNITS_GEOKEY):
        if key_id in keys and keys[key_id] in EPSG_UNITS:
            return EPSG_UNITS[keys[key_id]]
    if wkt is not None:
        return units_from_wkt(wkt)
    return None


# ---------------------------------------------------------------- WKT (1 and 2) unit extraction

_TOKEN = re.compile(r'\s*(?:"((?:[^"]|"")*)"|([\[\]\(\),])|([^\s\[\]\(\),"]+))')


def _parse_wkt(text: str) -> list:
    """Parse WKT into nested ``[keyword, child...]`` lists (strings and numbers as leaves)."""
    stack: list[list] = [["", ]]
    pending: str | None = None
    pos = 0
    for m in _TOKEN.finditer(text):
        if m.start() != pos and text[pos : m.start()].strip():
            break
        pos = m.end()
        quoted, punct, word = m.groups()
        if punct in ("[", "("):
            node = [pending.upper() if pending else ""]
            pending = None
            stack[-1].append(node)
            stack.append(node)
        elif punct in ("]", ")"):
            if pending is not None:
                stack[-1].append(pending)
                pending = None
            if len(stack) > 1:
                stack.pop()
        elif punct == ",":
            if pending is not None:
                stack[-1].append(pending)
                pending = None
        elif quoted is not None:
            stack[-1].append(quoted.replace('""', '"'))
        elif word is not None:
            pending = word
    return stack[0][1:]


def _units_of_node(node: list) -> list[float]:
    """Factors of the UNIT / LENGTHUNIT children of a CRS node and of its AXIS children."""
    found = []
    for child in node[1:]:
        if not isinstance(child, list):
            continue
        if child[0] in ("UNIT", "LENGTHUNIT") and len(child) >= 3:
            try:
                found.append(float(child[2]))
            except (TypeError, ValueError):
                continue
        elif child[0] == "AXIS":
            found.extend(_units_of_node(child))
        elif child[0] == "CS" or child[0] == "ORDER":
            continue
    return found


def _find_projected(nodes: list) -> list | None:
    for node in nodes:
        if not isinstance(node, list):
            continue
        if node[0] in ("PROJCS", "PROJCRS", "PROJECTEDCRS"):
            return node
        inner = _find_projected(node[1:])
        if inner is not None:
            return inner
    return None


def units_from_wkt(text: str) -> str | None:
    """The linear unit of the projected CRS in a WKT string ("m" | "ft" | "us-ft"), else None.

    Only the unit belonging to the projected CRS counts (not an ellipsoid's or a datum's).
    """
    projected = _find_projected(_parse_wkt(text))
    if projected is None:
        return None
    for factor in _units_of_node(projected):
        for reference, unit in _UNIT_FACTORS:
            if abs(factor - reference) <= tol.rel * reference:
                return unit
    return None
