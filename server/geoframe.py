"""WGS 84 at the API's edges: a georeferenced map's local frame ↔ lon, lat, ellipsoidal height.

Requests may give points in WGS 84 where a map is georeferenced (its row's ``georef``): objects as
``{lat, lon, alt}`` (told from ``{x, y, z}`` by their keys, as sensor positions are), arrays of points
with ``frame: "wgs84"`` as ``[lon, lat, alt]``. ``alt`` is metres above the WGS 84 ellipsoid. Answers
add the WGS 84 side (``position_wgs84``, ``path_wgs84``) where the map is georeferenced, and the local
side (``position_local``) of what was given in WGS 84. The conversions are pyproj's, through
:class:`workers.geo.Georef`.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Sequence

import numpy as np

from schemas.errors import InputError, UnprocessableError
from schemas.events import EventPublic
from schemas.sensors import GeoPosition, LocalPosition
from server.mapstore import georef_of
from workers.geo import Georef

#: decimals kept: degrees to 1e-10 (about 0.01 mm on the ground), metres to 1e-6
DEG_DECIMALS = 10
M_DECIMALS = 6


def not_georeferenced(map_id: str | None, field: str) -> UnprocessableError:
    """422 ``map_not_georeferenced``: WGS 84 was given for a map with no georeference (or no map)."""
    if map_id is None:
        return UnprocessableError(f"{field} is in WGS 84, which needs a georeferenced map_id; give map_id or "
                                  "map-local x, y, z", code="map_not_georeferenced",
                                  details=[{"field": field, "problem": "no map_id", "type": "map_not_georeferenced"}])
    return UnprocessableError(
        f"map {map_id!r} is not georeferenced (its input had no CRS), so {field} cannot be in WGS 84; give "
        "map-local coordinates, or upload the map with its crs", code="map_not_georeferenced",
        details=[{"field": field, "problem": "map has no CRS", "type": "map_not_georeferenced", "map_id": map_id}])


def require_georef(row: sqlite3.Row, field: str) -> Georef:
    """The map's :class:`Georef`, else 422 ``map_not_georeferenced`` naming ``field``."""
    g = georef_of(row)
    if g is None:
        raise not_georeferenced(row["id"], field)
    return g


def georefs(conn: sqlite3.Connection, map_ids: Iterable[str | None]) -> dict[str, Georef]:
    """The georeferenced maps among ``map_ids`` (one query); maps without one, or gone, are left out."""
    ids = sorted({m for m in map_ids if m is not None})
    if not ids:
        return {}
    rows = conn.execute("SELECT id, georef FROM maps WHERE georef IS NOT NULL AND id IN "
                        "(SELECT value FROM json_each(?))", (json.dumps(ids),)).fetchall()
    out: dict[str, Georef] = {}
    for map_id, raw in rows:
        try:
            g = georef_of({"georef": raw})
        except (ValueError, KeyError, TypeError):  # a malformed column (JSONDecodeError is a ValueError)
            continue
        if g is not None:
            out[map_id] = g
    return out


#: corrections of :func:`to_local` (each one forward and one inverse transformation)
INVERSE_STEPS = 2


def to_local(g: Georef, lonlatalt: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """(N, 3) [lon, lat, alt] → (N, 3) map-local metres: the inverse of :func:`to_wgs84`'s conversion.

    pyproj's inverse of some projections is approximate (RD New's, EPSG:28992, to 0.4 mm), so the answer
    is corrected by fixed-point steps ``x += inverse(target) - inverse(forward(x))`` until the forward
    conversion gives the target back (to micrometres): a point answered in WGS 84 and sent back lands
    where it was.
    """
    target = np.asarray(lonlatalt, dtype=np.float64).reshape(-1, 3)
    try:
        first = g.wgs84_to_local(target)
        x = first
        for _ in range(INVERSE_STEPS):
            x = x + (first - g.wgs84_to_local(g.local_to_wgs84(x)))
    except InputError as e:  # a request's point pyproj cannot place (outside the CRS's reach)
        raise UnprocessableError(f"{e.message}; give points near the map", code=e.code, details=e.details) from e
    return x


def to_wgs84(g: Georef, xyz: np.ndarray | Sequence[Sequence[float]]) -> list[list[float]]:
    """(N, 3) map-local metres → [[lon, lat, alt], ...], rounded as answers give them."""
    p = g.local_to_wgs84(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    return [[round(float(lon), DEG_DECIMALS), round(float(lat), DEG_DECIMALS), round(float(h), M_DECIMALS)]
            for lon, lat, h in p]


def answer_wgs84(g: Georef | None, xyz: np.ndarray | Sequence[Sequence[float]]) -> list[list[float]] | None:
    """:func:`to_wgs84` for an answer's ``path_wgs84``: None without a georeference, or where pyproj cannot
    convert the points (a map-local request is never refused for its WGS 84 side)."""
    if g is None:
        return None
    try:
        return to_wgs84(g, xyz)
    except InputError:
        return None


def local_position(g: Georef, p: GeoPosition) -> LocalPosition:
    x, y, z = to_local(g, [[p.lon, p.lat, p.alt]])[0]
    return LocalPosition(x=round(float(x), M_DECIMALS), y=round(float(y), M_DECIMALS), z=round(float(z), M_DECIMALS))


def wgs84_position(g: Georef, p: LocalPosition) -> GeoPosition:
    lon, lat, alt = to_wgs84(g, [[p.x, p.y, p.z]])[0]
    return GeoPosition(lat=lat, lon=lon, alt=alt)


def both_positions(p: LocalPosition | GeoPosition | None, g: Georef | None
                   ) -> tuple[LocalPosition | None, GeoPosition | None]:
    """(position_local, position_wgs84) of a stored position on a map with georeference ``g`` (or None):
    the side given as is, the other converted where ``g`` allows (None where pyproj cannot: a read
    never fails on a stored position outside the CRS's reach)."""
    if p is None:
        return None, None
    try:
        if isinstance(p, GeoPosition):
            return (local_position(g, p) if g is not None else None), p
        return p, (wgs84_position(g, p) if g is not None else None)
    except (InputError, UnprocessableError):
        return (None, p) if isinstance(p, GeoPosition) else (p, None)


def with_positions(events: Sequence[EventPublic], geo: dict[str, Georef]) -> list[EventPublic]:
    """``events`` with ``position_local`` and ``position_wgs84`` set, ``geo`` holding their maps' georeferences
    (:func:`georefs`)."""
    out = []
    for e in events:
        local, wgs84 = both_positions(e.position, geo.get(e.map_id) if e.map_id is not None else None)
        out.append(e.model_copy(update={"position_local": local, "position_wgs84": wgs84}))
    return out


def events_with_positions(conn: sqlite3.Connection, events: Sequence[EventPublic]) -> list[EventPublic]:
    """:func:`with_positions`, reading the maps' georeferences from ``conn``."""
    return with_positions(events, georefs(conn, [e.map_id for e in events]))
