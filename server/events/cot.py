"""Events as Cursor-on-Target (CoT 2.0) XML, the format of TAK servers, ATAK and WinTAK.

One navtiles event is one CoT ``<event>`` (schemas/cot/: MITRE's public-release event schema plus
navtiles' own detail):

- ``uid`` ``navtiles.event.{event id}``: stable, so a resent event replaces itself on a TAK map.
- ``type`` an atom, ``a-u-G`` (unknown affiliation, ground: something heard or measured there whose
  nature nobody has confirmed) unless ``NAVTILES_TAK_TYPES`` says otherwise; atoms are what TAK
  clients draw as markers. The detection branch of the CoT tree (``b-d-a`` acoustic,
  ``b-d-c-n-r`` radiation) is in the ``<navtiles detection>`` detail for machine filtering.
- ``time`` and ``start`` the event's time, ``stale`` ``NAVTILES_TAK_STALE_S`` after the later of its
  time and when navtiles received it, so a report ferried in hours late still shows for that long.
- ``<point>`` WGS 84: as stored, or the map-local position converted with its map's georeference.
  ``how``/``ce``/``le``: ``h-e`` with the registered-position errors when the event sits at its
  sensor's registered position, ``m-g`` (WGS 84) or ``m-f`` (map-local) with the report-position
  errors when the report carried its own position.
- ``<detail>``: ``<contact callsign>`` (the label ATAK shows beside the marker), ``<remarks>`` and
  ``<navtiles>`` with the event's fields.

An event without a WGS 84 position (no position, a map-local one on a map that is not
georeferenced, or one that lands more than ``AREA_MARGIN_DEG`` outside its CRS's area of use) has
no CoT form; callers count it as left out.
"""

from __future__ import annotations

import functools
import json
import re
import sqlite3
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

from schemas.errors import InputError
from schemas.events import EventPublic
from schemas.sensors import GeoPosition, LocalPosition
from server.events.rows import format_us, position_columns, to_us
from server.mapstore import georef_of
from workers.geo import Georef

DEFAULT_TYPE = "a-u-G"
"""The CoT type of every event unless configured: an atom of unknown affiliation on the ground."""

DETECTION = {"acoustic_event": "b-d-a", "radiation": "b-d-c-n-r"}
"""The CoT "bits" branch for sensor detections of each event type (acoustic; CBRNE, nuclear/radiological,
radiation), written in the ``<navtiles detection>`` detail."""

UID_PREFIX = "navtiles.event."

COT_TYPE_PATTERN = r"[A-Za-z0-9_]+(-[A-Za-z0-9_]+)*"
"""What ``NAVTILES_TAK_TYPES`` values may be: the first component of a CoT type (event.xsd's pattern)."""


@dataclass(frozen=True)
class CotConfig:
    """How events become CoT: stale interval, types, and the errors (1 sigma, metres) of positions."""

    stale_s: float = 600.0
    types: Mapping[str, str] = field(default_factory=dict)
    sensor_ce_m: float = 5.0
    sensor_le_m: float = 5.0
    report_ce_m: float = 10.0
    report_le_m: float = 15.0

    @classmethod
    def from_settings(cls, settings) -> CotConfig:
        return cls(stale_s=settings.tak_stale_s, types=dict(settings.tak_types),
                   sensor_ce_m=settings.tak_sensor_ce_m, sensor_le_m=settings.tak_sensor_le_m,
                   report_ce_m=settings.tak_report_ce_m, report_le_m=settings.tak_report_le_m)

    def cot_type(self, event_type: str) -> str:
        return self.types.get(event_type, DEFAULT_TYPE)


@dataclass(frozen=True, slots=True)
class Placement:
    """Where a CoT event goes: WGS 84 degrees, metres above the ellipsoid, and how it is known."""

    lat: float
    lon: float
    hae: float
    how: str
    ce: float
    le: float


def placements(conn: sqlite3.Connection, events: Sequence[EventPublic], cfg: CotConfig) -> list[Placement | None]:
    """The WGS 84 placement of each event (None: it has none), with two queries whatever the count:
    the registered positions of their sensors and the georeferences of their maps."""
    registered = _sensor_positions(conn, {e.sensor_id for e in events})
    map_ids = {e.map_id for e in events if isinstance(e.position, LocalPosition) and e.map_id}
    georefs = _georefs(conn, map_ids)
    wgs: list[tuple[float, float, float] | None] = [None] * len(events)
    local: dict[str, list[int]] = {}
    for i, e in enumerate(events):
        p = e.position
        if isinstance(p, GeoPosition):
            wgs[i] = (p.lat, p.lon, p.alt)
        elif isinstance(p, LocalPosition) and e.map_id is not None and e.map_id in georefs:
            local.setdefault(e.map_id, []).append(i)
    for map_id, idx in local.items():
        xyz = np.array([[events[i].position.x, events[i].position.y, events[i].position.z]  # type: ignore[union-attr]
                        for i in idx], dtype=np.float64)
        try:
            lonlath = georefs[map_id].local_to_wgs84(xyz)
        except InputError:  # outside the CRS's area of use: no WGS 84 position
            continue
        area = _area(georefs[map_id])
        for i, (lon, lat, h) in zip(idx, lonlath, strict=True):
            if area[1] <= lat <= area[3] and (area[0] <= lon <= area[2] if area[0] <= area[2]
                                              else lon >= area[0] or lon <= area[2]):
                wgs[i] = (float(lat), float(lon), float(h))
    out: list[Placement | None] = []
    for e, w in zip(events, wgs, strict=True):
        if w is None:
            out.append(None)
            continue
        at_sensor = e.position is not None and registered.get(e.sensor_id) == position_columns(e.position)
        if at_sensor:
            how, ce, le = "h-e", cfg.sensor_ce_m, cfg.sensor_le_m
        else:
            how = "m-g" if isinstance(e.position, GeoPosition) else "m-f"
            ce, le = cfg.report_ce_m, cfg.report_le_m
        out.append(Placement(lat=w[0], lon=w[1], hae=w[2], how=how, ce=ce, le=le))
    return out


AREA_MARGIN_DEG = 1.0
"""How far past its CRS's area of use a converted position may lie; farther, pyproj's answer is not
trusted (a projection still gives numbers there, but not a place) and the event is left out."""


@functools.lru_cache(maxsize=64)
def _area(georef: Georef) -> tuple[float, float, float, float]:
    """(west, south, east, north) in degrees where positions of the map's CRS are trusted (the whole
    Earth when the CRS states no area of use); west > east when the area crosses the antimeridian."""
    aou = georef.pyproj_crs.area_of_use
    if aou is None:
        return -180.0, -90.0, 180.0, 90.0
    m = AREA_MARGIN_DEG
    west, east = aou.west - m, aou.east + m
    if east - west >= 360.0:
        west, east = -180.0, 180.0
    else:
        west = (west + 180.0) % 360.0 - 180.0
        east = (east + 180.0) % 360.0 - 180.0
    return west, max(-90.0, aou.south - m), east, min(90.0, aou.north + m)


def _sensor_positions(conn: sqlite3.Connection, ids: set[str]) -> dict[str, tuple]:
    found: dict[str, tuple] = {}
    ordered = sorted(ids)
    for k in range(0, len(ordered), 500):
        chunk = ordered[k:k + 500]
        q = f"SELECT id, frame, px, py, pz FROM sensors WHERE id IN ({','.join('?' * len(chunk))})"
        found.update((r[0], (r[1], r[2], r[3], r[4])) for r in conn.execute(q, chunk))
    return found


def _georefs(conn: sqlite3.Connection, ids: set) -> dict:
    found = {}
    ordered = sorted(ids)
    for k in range(0, len(ordered), 500):
        chunk = ordered[k:k + 500]
        q = f"SELECT id, georef FROM maps WHERE id IN ({','.join('?' * len(chunk))}) AND georef IS NOT NULL"
        for map_id, raw in conn.execute(q, chunk):
            try:
                found[map_id] = georef_of({"georef": raw})
            except (ValueError, KeyError, TypeError, json.JSONDecodeError):  # a malformed column: not georeferenced
                continue
    return found


# ------------------------------------------------------------------ XML


_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")
_SPECIAL = re.compile('[&<>"\t\n\r\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]')


def _text(s: str) -> str:
    """Character data on one line: escaped, line breaks as references, characters XML 1.0 forbids replaced."""
    if _SPECIAL.search(s) is None:  # most values (ids, times, numbers) need nothing
        return s
    s = _NOT_XML.sub("\ufffd", s)
    return (s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace("\n", "&#10;").replace("\r", "&#13;"))


def _attr(s: str) -> str:
    if _SPECIAL.search(s) is None:
        return s
    return _text(s).replace('"', "&quot;").replace("\t", "&#9;")


def decimal(v: float, places: int | None = None) -> str:
    """An xs:decimal: positional notation (never an exponent), ``places`` decimals at most."""
    v = float(v) if places is None else round(float(v), places)
    text = repr(v)
    if "e" in text or "n" in text:  # exponent (or inf/nan, which callers never pass): spell it out
        text = np.format_float_positional(v, trim="-")
    elif text.endswith(".0"):
        text = text[:-2]
    return "0" if text in ("-0", "0") else text


def _attrs(pairs: Sequence[tuple[str, str | None]]) -> str:
    return "".join(f' {k}="{_attr(v)}"' for k, v in pairs if v is not None)


def _pct(confidence: float) -> str:
    return f"{round(confidence * 100)}%"


def _dose(usv_h: float) -> str:
    return f"{usv_h:.0f}" if usv_h >= 100 else f"{usv_h:.3g}"


def callsign(e: EventPublic) -> str:
    """The short label a TAK client shows beside the marker: ``siren 92%``, ``0.12 µSv/h``."""
    if e.type == "radiation":
        if e.usv_h is not None:
            return f"{_dose(e.usv_h)} µSv/h"
        return f"{decimal(e.cpm or 0.0, 1)} cpm"
    label = e.label or "sound"
    return f"{label} {_pct(e.confidence)}" if e.confidence is not None else label


def remarks(e: EventPublic) -> str:
    if e.type == "radiation":
        what = "radiation"
        if e.usv_h is not None:
            what += f" {_dose(e.usv_h)} µSv/h"
        if e.cpm is not None:
            what += f" ({decimal(e.cpm, 3)} cpm)"
        where = f"at sensor {e.sensor_id}"
    else:
        what = f"acoustic event {e.label or 'unlabelled'}"
        if e.confidence is not None:
            what += f" (confidence {decimal(e.confidence, 3)})"
        where = f"heard by sensor {e.sensor_id}"
    origin = f"report {e.report_id}" if e.report_id else f"audio clip {e.clip_id}"
    if e.onset_s is not None and e.offset_s is not None:
        origin += f", {decimal(e.onset_s, 3)}-{decimal(e.offset_s, 3)} s"
    return f"{what} {where} at {e.time} ({origin}; navtiles event {e.id})"


def stale_us(e: EventPublic, cfg: CotConfig) -> int:
    """When the CoT event goes stale: ``stale_s`` after the later of the event's time and its receipt."""
    t = to_us(datetime.fromisoformat(e.time))
    received = to_us(datetime.fromisoformat(e.received_at))
    return max(t, received) + round(cfg.stale_s * 1e6)


@dataclass(frozen=True, slots=True)
class CotFrame:
    seq: int
    stale_us: int
    xml: str


def cot_frame(e: EventPublic, place: Placement, cfg: CotConfig) -> CotFrame:
    """One CoT ``<event>`` element on a single line (no XML declaration), with when it goes stale."""
    t_us = to_us(datetime.fromisoformat(e.time))
    stale = max(t_us, to_us(datetime.fromisoformat(e.received_at))) + round(cfg.stale_s * 1e6)
    time = format_us(t_us)
    optional = "".join(f' {k}="{v}"' for k, v in (
        ("label", None if e.label is None else _attr(e.label)),
        ("confidence", None if e.confidence is None else decimal(e.confidence)),
        ("cpm", None if e.cpm is None else decimal(e.cpm)), ("usv_h", None if e.usv_h is None else decimal(e.usv_h)),
    ) if v is not None)
    frame = "wgs84" if isinstance(e.position, GeoPosition) else "map_local"
    origin = "".join(f' {k}="{_attr(v)}"' for k, v in (("map_id", e.map_id), ("report_id", e.report_id),
                                                       ("clip_id", e.clip_id)) if v is not None)
    xml = (f'<event version="2.0" uid="{UID_PREFIX}{_attr(e.id)}" type="{cfg.cot_type(e.type)}" how="{place.how}" '
           f'time="{time}" start="{time}" stale="{format_us(stale)}">'
           f'<point lat="{decimal(place.lat, 8)}" lon="{decimal(place.lon, 8)}" hae="{decimal(place.hae, 3)}" '
           f'ce="{decimal(place.ce, 2)}" le="{decimal(place.le, 2)}"/>'
           f'<detail><contact callsign="{_attr(callsign(e))}"/>'
           f'<remarks source="navtiles" time="{time}">{_text(remarks(e))}</remarks>'
           f'<navtiles event_id="{_attr(e.id)}" seq="{e.seq}" sensor_id="{_attr(e.sensor_id)}" event_type="{e.type}" '
           f'source="{e.source}" detection="{DETECTION[e.type]}"{optional} frame="{frame}"{origin} '
           f'received_at="{_attr(e.received_at)}"/></detail></event>')
    return CotFrame(seq=e.seq, stale_us=stale, xml=xml)


def cot_event(e: EventPublic, place: Placement, cfg: CotConfig) -> str:
    """One CoT ``<event>`` element on a single line (no XML declaration)."""
    return cot_frame(e, place, cfg).xml


def cot_each(conn: sqlite3.Connection, events: Sequence[EventPublic], cfg: CotConfig) -> list[CotFrame | None]:
    """The CoT form of each event, None for those without a WGS 84 position."""
    return [None if place is None else cot_frame(e, place, cfg)
            for e, place in zip(events, placements(conn, events, cfg), strict=True)]


def cot_frames(conn: sqlite3.Connection, events: Sequence[EventPublic], cfg: CotConfig) -> tuple[list[CotFrame], int]:
    """The CoT form of each event that has a WGS 84 position, in the given order, and how many had none."""
    each = cot_each(conn, events, cfg)
    frames = [f for f in each if f is not None]
    return frames, len(each) - len(frames)


XML_DECLARATION = '<?xml version="1.0" encoding="UTF-8"?>'


def page_document(frames: Sequence[CotFrame], left_out: int, next_cursor: str | None) -> str:
    """The ``<events>`` document of ``GET /api/events.cot``: one CoT event a line."""
    head = _attrs([("count", str(len(frames))), ("left_out", str(left_out)), ("next_cursor", next_cursor)])
    body = "".join(f"{f.xml}\n" for f in frames)
    return f"{XML_DECLARATION}\n<events{head}>\n{body}</events>\n"
