"""Ground sensors: where they are, what they measure, and their last contact."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Tag

from schemas.common import FiniteNumber, Number, WireModel

SensorKind = Literal["acoustic", "radiation", "acoustic+radiation"]
PositionFrame = Literal["map_local", "wgs84"]

SENSOR_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
"""Sensor ids appear in URLs (``/api/sensors/{sensor_id}/audio``): letters, digits, ``.``, ``_``, ``-``."""

BGEIGIE_CPM_PER_USV_H = 334.0
"""Counts per minute that make 1 µSv/h for the bGeigie's LND 7317 pancake tube (Cs-137 calibration)."""

SENSOR_KIND_REPORTS: dict[str, tuple[str, ...]] = {
    "acoustic": ("acoustic_event",),
    "radiation": ("radiation",),
    "acoustic+radiation": ("acoustic_event", "radiation"),
}
"""The report types each sensor kind may send."""


class LocalPosition(WireModel):
    """A point in the map-local frame (metres, z up) of the sensor's map."""

    x: FiniteNumber
    y: FiniteNumber
    z: FiniteNumber


class GeoPosition(WireModel):
    """A WGS 84 position: degrees, and ``alt`` in metres above the WGS 84 ellipsoid (ellipsoidal
    height, as GNSS receivers give it before a geoid model; not height above mean sea level)."""

    lat: Number = Field(ge=-90.0, le=90.0)
    lon: Number = Field(ge=-180.0, le=180.0)
    alt: FiniteNumber = Field(description="metres above the WGS 84 ellipsoid")


def _position_frame(value: Any) -> str:
    if isinstance(value, dict):
        return "wgs84" if "lat" in value or "lon" in value else "map_local"
    return "wgs84" if isinstance(value, GeoPosition) else "map_local"


Position = Annotated[
    Annotated[LocalPosition, Tag("map_local")] | Annotated[GeoPosition, Tag("wgs84")],
    Discriminator(_position_frame),
]
"""``{x, y, z}`` in the map-local frame, or ``{lat, lon, alt}`` in WGS 84 (told apart by their keys)."""


def position_frame(position: LocalPosition | GeoPosition) -> PositionFrame:
    return "wgs84" if isinstance(position, GeoPosition) else "map_local"


class SensorCreate(WireModel):
    """``POST /api/sensors``: register a sensor once; reports and audio name it by ``id``."""

    id: str = Field(pattern=SENSOR_ID_PATTERN, description="stable id chosen by the deployment, e.g. 'aaus-07'")
    kind: SensorKind
    position: Position
    map_id: str | None = Field(None, description="the map whose local frame an {x, y, z} position is in")
    comm_radius_m: Number | None = Field(None, gt=0.0, le=100_000.0,
                                        description="radio range a ferrying drone must come within")
    data_bytes: Number | None = Field(None, ge=0.0, le=1e9,
                                     description="bytes waiting for a ferrying drone to collect (POST /api/tours uses them)")
    rate_bps: Number | None = Field(None, gt=0.0, le=1e9,
                                   description="the delivered rate of its radio link to a drone in range, bits per second")
    cpm_per_usv_h: Number = Field(BGEIGIE_CPM_PER_USV_H, gt=0.0, le=1e7,
                                 description="the radiation tube's counts per minute per µSv/h (bGeigie: 334)")


class SensorStatus(WireModel):
    """What the server last heard from a sensor."""

    reports: int = Field(ge=0, description="reports accepted from this sensor")
    last_report_time: str | None = Field(description="the newest report's time (RFC 3339)")
    last_received_at: str | None = Field(description="when the server last accepted a new report from it")
    battery_v: float | None = Field(description="battery voltage of the newest report that had one")
    battery_pct: float | None = Field(description="battery charge (0..100) of the newest report that had one")
    battery_time: str | None = Field(description="time of the report the battery values come from")


class SensorPublic(WireModel):
    id: str
    kind: SensorKind
    position: Position
    frame: PositionFrame = Field(description="map_local for {x, y, z} (in map_id's frame), wgs84 for {lat, lon, alt}")
    map_id: str | None
    position_local: LocalPosition | None = Field(
        None, description="the position in map_id's local frame: as given, or converted from WGS 84 when map_id "
                          "is georeferenced; null otherwise")
    position_wgs84: GeoPosition | None = Field(
        None, description="the position in WGS 84: as given, or converted from the map-local frame when map_id "
                          "is georeferenced; null otherwise")
    comm_radius_m: float | None
    data_bytes: float | None = None
    rate_bps: float | None = None
    cpm_per_usv_h: float
    created_at: str
    status: SensorStatus


class SensorsPublic(WireModel):
    sensors: list[SensorPublic]
