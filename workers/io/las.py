"""LAS / LAZ reader (laspy + lazrs): the points, their colours, the CRS the file states (WKT or GeoKey
VLRs, read by laspy and pyproj) and the horizontal and vertical units it implies."""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

import laspy
import numpy as np
import pyproj
from laspy.vlrs.known import GeoKeyDirectoryVlr, WktCoordinateSystemVlr
from pyproj.exceptions import CRSError

from schemas.errors import InputError
from workers.geo import crs_label, crs_units, unit_name
from workers.io.colour import wide_to_uint8
from workers.io.formats import PointCloud, check_point_limit, empty, malformed, truncated

CHUNK_POINTS = 1_000_000
VLR_HEADER_BYTES = 54
EVLR_HEADER_BYTES = 60
# the smallest a LAZ chunk can be: it starts with one point stored raw (point format 0: 20 bytes)
MIN_LAZ_CHUNK_BYTES = 20
# a chunk may decode to more than the header's points (a fixed chunk size above a small cloud), up to this
MAX_LAZ_CHUNK_BYTES = 64 << 20

# GeoTIFF keys naming linear units and the vertical CRS, and the EPSG unit codes we map
PROJ_LINEAR_UNITS_GEOKEY = 3076
GEOG_LINEAR_UNITS_GEOKEY = 2052
VERTICAL_CS_TYPE_GEOKEY = 4096
VERTICAL_UNITS_GEOKEY = 4099
EPSG_UNITS: dict[int, str] = {9001: "m", 9002: "ft", 9003: "us-ft"}


class LasChunks:
    """An open, checked LAS or LAZ file whose points are read chunk by chunk (laspy's chunk iterator;
    a COPC file is a LAZ file and reads the same way).

    Attributes after opening: ``count``, ``fmt`` ("las" | "laz"), ``has_rgb``, ``units``,
    ``vertical_units`` and ``crs`` (:func:`workers.geo.crs_label` of the stated CRS, or None).
    :meth:`chunks` may be iterated several times (each pass reopens the file); every pass yields the
    same (k, 3) float64 coordinates (scale/offset applied) and (k, 3) uint16 colours (or None).
    Raises the reader's InputError codes on opening and while iterating (see :func:`read_las`).
    """

    def __init__(self, path: Path, *, max_points: int | None = None, name: str | None = None):
        path = Path(path)
        self.path = path
        self.name = name = name or path.name
        self.size = size = path.stat().st_size
        fmt_guess = "laz" if Path(name).suffix.lower() == ".laz" else "las"
        if size == 0:
            raise empty(name, fmt_guess, "0 bytes")
        with open(path, "rb") as f:
            head = f.read(375)
        self.head = head
        if not head.startswith(b"LASF"):
            raise malformed(name, fmt_guess, head, "it does not start with the LAS signature 'LASF'")
        if len(head) < 227:
            raise truncated(name, fmt_guess, 227, size, "a 227-byte public header block")
        _check_record_counts(path, head, size, name, fmt_guess)
        chunk_table = 0
        if head[104] & 0xC0 == 0x80:  # compressed point format (laspy's test): lazrs trusts the chunk table
            check_point_limit(_header_points(head), max_points)
            chunk_table = _check_chunk_table(path, head, size, name)
        with self._open(fmt_guess) as reader:
            header = reader.header
            self.fmt = fmt = "laz" if header.are_points_compressed else "las"
            self.count = count = int(header.point_count)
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
            evlrs = list(reader.evlrs or [])
            crs = crs_of(header, evlrs)
            self.units, self.vertical_units = las_units(crs, geo_keys_of(list(header.vlrs) + evlrs))
            self.crs = None if crs is None else crs_label(crs)
            self.has_rgb = {"red", "green", "blue"} <= set(header.point_format.dimension_names)
            self.scales = np.asarray(header.scales, dtype=np.float64)
            self.offsets = np.asarray(header.offsets, dtype=np.float64)
            self.offset_to_point_data = int(header.offset_to_point_data)
            #: the raw records' numpy dtype, when it describes them whole (for :meth:`raw_scan`)
            dtype = header.point_format.dtype()
            self.record_dtype = dtype if dtype.itemsize == record_size else None

    def _open(self, fmt_guess: str):
        try:
            return laspy.open(str(self.path))
        except laspy.errors.LaspyException as e:
            if _header_end(self.head) > self.size:
                raise truncated(self.name, fmt_guess, _header_end(self.head), self.size, "a header with VLRs") from e
            raise malformed(self.name, fmt_guess, self.head, f"the header cannot be read ({e})") from e
        except (ValueError, EOFError, OSError, struct.error) as e:
            raise truncated(self.name, fmt_guess, _header_end(self.head), self.size, "a complete header") from e
        except BaseException as e:
            if not _lazrs_panic(e):
                raise
            raise malformed(self.name, fmt_guess, self.head, f"the LAZ decoder refused the header ({e})") from e

    def raw_scan(self, chunk_points: int = CHUNK_POINTS) -> tuple[np.ndarray, np.ndarray, int] | None:
        """For an uncompressed file: the per-axis (min, max) of the coordinates (scale/offset applied,
        float64) and the largest colour value (0 without colour), exactly as a pass over :meth:`chunks`
        gives them, from a memory map of the raw records (no decoding: ``raw * scale + offset`` in
        float64 is monotonic in ``raw``, so the extremes of the coordinates are those of the raw
        integers). None for a compressed file, or records the point format's dtype does not describe."""
        if self.fmt != "las" or self.record_dtype is None:
            return None
        raw = np.memmap(self.path, dtype=self.record_dtype, mode="r", offset=self.offset_to_point_data, shape=(self.count,))
        rmin = [np.iinfo(np.int64).max] * 3
        rmax = [np.iinfo(np.int64).min] * 3
        wide_max = 0
        for a in range(0, self.count, chunk_points):
            part = raw[a:a + chunk_points]
            for axis, name in enumerate(("X", "Y", "Z")):
                col = part[name]
                rmin[axis] = min(rmin[axis], int(col.min()))
                rmax[axis] = max(rmax[axis], int(col.max()))
            if self.has_rgb:
                wide_max = max(wide_max, *(int(part[c].max()) for c in ("red", "green", "blue")))
        del raw
        lo, hi = np.zeros(3), np.zeros(3)
        for axis in range(3):
            ends = np.array([rmin[axis], rmax[axis]], dtype=np.float64) * self.scales[axis] + self.offsets[axis]
            lo[axis], hi[axis] = float(ends.min()), float(ends.max())
        return lo, hi, wide_max

    def chunks(self, chunk_points: int = CHUNK_POINTS):
        """Yield ``(xyz (k, 3) float64, wide (k, 3) uint16 or None)`` for every chunk, in file order."""
        name, fmt, count, size = self.name, self.fmt, self.count, self.size
        done = 0
        with self._open(fmt) as reader:
            try:
                for chunk in reader.chunk_iterator(chunk_points):
                    k = len(chunk)
                    if done + k > count:
                        k = count - done
                    xyz = np.zeros((k, 3), dtype=np.float64)
                    for axis, raw in enumerate(("X", "Y", "Z")):
                        column = xyz[:, axis]
                        np.multiply(np.asarray(chunk[raw][:k]), self.scales[axis], out=column)
                        column += self.offsets[axis]
                    wide = None
                    if self.has_rgb:
                        wide = np.zeros((k, 3), dtype=np.uint16)
                        for c, dim in enumerate(("red", "green", "blue")):
                            wide[:, c] = np.asarray(chunk[dim][:k])
                    done += k
                    yield xyz, wide
                    if done >= count:
                        break
            except BaseException as e:  # lazrs/laspy raise several types for a cut or corrupt body, lazrs panics
                if not isinstance(e, Exception) and not _lazrs_panic(e):
                    raise
                if isinstance(e, InputError):
                    raise
                if fmt == "laz" and _laz_cut(self.path, self.offset_to_point_data, size, e):
                    raise truncated(name, fmt, None, size, f"{count} compressed points") from e
                raise malformed(name, fmt, self.head, f"the point records cannot be decoded ({e})") from e
        if done < count:
            raise truncated(name, fmt, None, size, f"{count} points (only {done} present)")


def read_las(
    path: Path,
    *,
    max_points: int | None = None,
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> PointCloud:
    """Read a LAS or LAZ file: coordinates with scale/offset applied, colours, stated CRS and units.

    Returns PointCloud with xyz (N, 3) float64, rgb (N, 3) uint8 for point formats with colour
    (16-bit colours scaled down; files storing 8-bit values in the 16-bit fields kept as they are),
    crs (:func:`crs_of`, as :func:`workers.geo.crs_label` writes it) and units (:func:`las_units`).
    """
    las = LasChunks(path, max_points=max_points, name=name)
    count = las.count
    xyz = np.zeros((count, 3), dtype=np.float64)
    wide = np.zeros((count, 3), dtype=np.uint16) if las.has_rgb else None
    done = 0
    for part, part_rgb in las.chunks(CHUNK_POINTS):
        k = len(part)
        xyz[done : done + k] = part
        if wide is not None:
            wide[done : done + k] = part_rgb
        done += k
        if progress is not None:
            progress(done / count)
    rgb = wide_to_uint8(wide) if wide is not None else None
    return PointCloud(xyz=xyz, rgb=rgb, units=las.units, source_format=las.fmt, vertical_units=las.vertical_units,
                      crs=las.crs)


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


def geo_keys_of(vlrs: list) -> dict[int, int]:
    """The GeoTIFF keys of a GeoKeyDirectory VLR stored inline (``{key id: value}``)."""
    keys: dict[int, int] = {}
    for vlr in vlrs:
        for key in getattr(vlr, "geo_keys", None) or ():
            if key.tiff_tag_location == 0 and key.count == 1:
                keys.setdefault(int(key.id), int(key.value_offset))
    return keys


def crs_of(header: laspy.LasHeader, evlrs: list) -> pyproj.CRS | None:
    """The CRS a LAS file states (laspy's ``parse_crs``: a WKT VLR first, else the GeoKeys' projected or
    geographic CRS code), None when it states none that pyproj understands.

    A file whose header's CRS cannot be parsed at all (a broken WKT) falls back to whatever single
    record pyproj does read, the EVLRs of LAS 1.4 included.
    """
    try:
        crs = header.parse_crs()
    except Exception:  # pyproj's CRSError on a broken WKT or an unknown EPSG code, laspy's on odd VLRs
        crs = None
    if crs is not None:
        return crs
    records = [r for r in list(header.vlrs) + list(evlrs)
               if isinstance(r, (WktCoordinateSystemVlr, GeoKeyDirectoryVlr))]
    records.sort(key=lambda r: not isinstance(r, WktCoordinateSystemVlr))
    for record in records:
        try:
            found = record.parse_crs()
        except Exception:
            continue
        if found is not None:
            return found
    return None


def _epsg_unit(code: int | None) -> str | None:
    return EPSG_UNITS.get(code) if code is not None else None


def _vertical_cs_unit(code: int | None) -> str | None:
    """The unit of the vertical CRS an EPSG code (VerticalCSTypeGeoKey) names, None when unknown."""
    if code is None or not 1024 <= code <= 32766:
        return None
    try:
        vertical = pyproj.CRS.from_epsg(code)
    except CRSError:
        return None
    return unit_name(vertical.axis_info[0].unit_conversion_factor) if vertical.is_vertical and vertical.axis_info else None


def las_units(crs: pyproj.CRS | None, keys: dict[int, int]) -> tuple[str | None, str | None]:
    """The horizontal and vertical units ("m" | "ft" | "us-ft", or None when not stated) of a LAS file
    with CRS ``crs`` and GeoKeys ``keys``.

    Horizontal: a projected CRS's axis unit, else ProjLinearUnitsGeoKey (3076), else
    GeogLinearUnitsGeoKey (2052). Vertical: a compound (or 3D) CRS's vertical axis unit, else
    VerticalUnitsGeoKey (4099), else the unit of the VerticalCSTypeGeoKey's CRS (4096), else the
    horizontal unit.
    """
    horizontal, vertical = crs_units(crs) if crs is not None else (None, None)
    if horizontal is None:
        horizontal = _epsg_unit(keys.get(PROJ_LINEAR_UNITS_GEOKEY)) or _epsg_unit(keys.get(GEOG_LINEAR_UNITS_GEOKEY))
    if vertical is None:
        vertical = _epsg_unit(keys.get(VERTICAL_UNITS_GEOKEY)) or _vertical_cs_unit(keys.get(VERTICAL_CS_TYPE_GEOKEY))
    return horizontal, vertical or horizontal


def crs_from_wkt(text: str) -> pyproj.CRS | None:
    """The CRS of a WKT (1 or 2) string, None for text pyproj does not read as one."""
    try:
        return pyproj.CRS.from_wkt(text)
    except CRSError:
        return None
