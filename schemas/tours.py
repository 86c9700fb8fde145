"""Data-ferrying tours: a vehicle collecting the data of ground sensors over a radio (``/api/tours``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from schemas.common import FiniteNumber, Number, WireModel
from schemas.sensors import SENSOR_ID_PATTERN

TourPlanner = Literal["random", "greedy", "data_driven", "optimized"]
VehicleKind = Literal["fixed_wing", "quadrotor"]

MAX_TOUR_SENSORS = 200
"""Sensors one tour may visit (given and registered together): keeps planning bounded (seconds)."""
MAX_RECEIVE_S = 3600.0
"""Longest time one sensor may need to send its data (data_bytes * 8 / rate_bps)."""
MAX_COORDINATE_M = 1_000_000.0

DEFAULT_DATA_BYTES = 50_000.0
"""Data a registered sensor is assumed to hold when the request gives none (the bench's middle: 20-80 kB)."""
DEFAULT_RATE_BPS = 12_500.0
"""Link rate assumed for a registered sensor when the request gives none (the bench's middle: 5-20 kbit/s)."""
DEFAULT_COMM_RADIUS_M = 75.0
"""Communication radius assumed for a registered sensor registered without one (the bench's middle: 50-100 m)."""

_Coordinate = Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)


class TourStart(WireModel):
    """Where the vehicle starts: map-local metres and heading (radians, 0 along +x, counter-clockwise)."""

    x: FiniteNumber = _Coordinate
    y: FiniteNumber = _Coordinate
    heading: FiniteNumber = Field(ge=-100.0, le=100.0)


def _one_frame(model: TourStartGiven | TourSensor, where: str) -> None:
    """x, y (map-local) or lat, lon (WGS 84): one pair, whole."""
    local = (model.x, model.y)
    wgs84 = (model.lat, model.lon)
    local_given = any(v is not None for v in local)
    if local_given == any(v is not None for v in wgs84) or None in (local if local_given else wgs84):
        raise ValueError(f"give {where} as map-local x, y or as WGS 84 lat, lon (degrees, with a georeferenced "
                         "map_id): one pair, both of its numbers")


_Lat = Field(None, ge=-90.0, le=90.0, description="WGS 84 latitude, degrees (instead of x, y)")
_Lon = Field(None, ge=-180.0, le=180.0, description="WGS 84 longitude, degrees (instead of x, y)")


class TourStartGiven(WireModel):
    """Where the vehicle starts: map-local ``x, y`` metres, or WGS 84 ``lat, lon`` (a georeferenced
    ``map_id`` only), and its heading (radians in the map-local frame, 0 along +x, counter-clockwise)."""

    x: FiniteNumber | None = Field(None, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)
    y: FiniteNumber | None = Field(None, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)
    lat: Number | None = _Lat
    lon: Number | None = _Lon
    heading: FiniteNumber = Field(ge=-100.0, le=100.0)

    @model_validator(mode="after")
    def _frame(self) -> TourStartGiven:
        _one_frame(self, "the start")
        return self


class TourSensor(WireModel):
    """A sensor to collect from, given in full: at map-local ``x, y`` or WGS 84 ``lat, lon`` (a
    georeferenced ``map_id`` only)."""

    id: str | None = Field(None, pattern=SENSOR_ID_PATTERN,
                           description="its name in the answer; default: its index in ``sensors`` as a string")
    x: FiniteNumber | None = Field(None, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)
    y: FiniteNumber | None = Field(None, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)
    lat: Number | None = _Lat
    lon: Number | None = _Lon
    data_bytes: Number = Field(ge=0, le=1e9, description="bytes waiting to be collected")
    rate_bps: Number = Field(gt=0, le=1e9, description="the link's delivered rate, bits per second")
    comm_radius_m: Number = Field(gt=0, le=100_000, description="horizontal range within which the link works")

    @model_validator(mode="after")
    def _frame(self) -> TourSensor:
        _one_frame(self, "a sensor's position")
        return self


class TourSensorPlanned(WireModel):
    """A sensor as the tour was planned for it (a registered one with the values it was given)."""

    id: str
    x: float
    y: float
    data_bytes: float
    rate_bps: float
    comm_radius_m: float


class TourSensorValues(WireModel):
    """What a registered sensor holds and how fast it sends (any field left out takes the default)."""

    data_bytes: Number | None = Field(None, ge=0, le=1e9)
    rate_bps: Number | None = Field(None, gt=0, le=1e9)
    comm_radius_m: Number | None = Field(None, gt=0, le=100_000,
                                        description="overrides the registered communication radius")


class TourVehicle(WireModel):
    kind: VehicleKind
    speed_mps: Number = Field(ge=0.5, le=200, description="constant airspeed of a fixed wing; cruise of a quadrotor "
                                                       "(the dissertation's Ecosoar: 15 m/s)")
    turn_radius_m: Number = Field(ge=0, le=10_000,
                                 description="minimum turn radius of a fixed wing (> 0); ignored for a quadrotor")

    @model_validator(mode="after")
    def _fixed_wing_turns(self) -> TourVehicle:
        if self.kind == "fixed_wing" and self.turn_radius_m <= 0:
            raise ValueError("a fixed-wing vehicle needs turn_radius_m > 0")
        return self


class TourCreate(WireModel):
    """``POST /api/tours``: plan a tour from ``start`` collecting all data of the sensors.

    Sensors come in full (``sensors``) or as ids of registered sensors (``sensor_ids``; their map-local
    position and ``comm_radius_m`` are used) or both. A registered sensor's data and rate are taken from
    ``sensor_values[id]``, else its registration's ``data_bytes`` and ``rate_bps``, else ``sensor_defaults``,
    else DEFAULT_DATA_BYTES and DEFAULT_RATE_BPS."""

    start: TourStartGiven
    sensors: list[TourSensor] = Field(default_factory=list, max_length=MAX_TOUR_SENSORS)
    sensor_ids: list[str] = Field(default_factory=list, max_length=MAX_TOUR_SENSORS,
                                  description="registered sensors (GET /api/sensors) with map-local positions, "
                                              "or WGS 84 ones when map_id is georeferenced")
    map_id: str | None = Field(None, description="the map whose local frame x, y are in: needed for WGS 84 "
                                                 "positions (start, sensors, registered sensors) and for the "
                                                 "answer's path_wgs84, and must be georeferenced for them")
    sensor_defaults: TourSensorValues = Field(default_factory=TourSensorValues,
                                              description="values for registered sensors without their own")
    sensor_values: dict[str, TourSensorValues] = Field(default_factory=dict,
                                                       description="per registered sensor id")
    vehicle: TourVehicle
    planner: TourPlanner = "optimized"
    seed: int | None = Field(None, ge=0, le=2**32 - 1, description="the random planner's permutation")
    path_step_m: Number = Field(2.0, ge=0.5, le=100.0,
                               description="spacing of the answer's path points (coarser for very long tours)")

    @model_validator(mode="after")
    def _some_sensors(self) -> TourCreate:
        if not self.sensors and not self.sensor_ids:
            raise ValueError("give at least one sensor in sensors or sensor_ids")
        if len(self.sensors) + len(self.sensor_ids) > MAX_TOUR_SENSORS:
            raise ValueError(f"a tour visits at most {MAX_TOUR_SENSORS} sensors")
        unknown = sorted(set(self.sensor_values) - set(self.sensor_ids))
        if unknown:
            raise ValueError(f"sensor_values names sensors not in sensor_ids: {', '.join(unknown[:5])}")
        return self


class TourVisit(WireModel):
    sensor: str
    arrive_s: float = Field(description="when the vehicle came in range after the previous sensor finished")
    depart_s: float = Field(description="when this sensor's data was complete")
    bytes: float = Field(description="bytes received from it")


class TourLoiter(WireModel):
    """A loiter circle of a fixed-wing tour (centred on its sensor) or a quadrotor's hover point (radius 0)."""

    sensor: str
    x: float
    y: float
    radius_m: float


class TourPublic(WireModel):
    id: str
    created_at: str
    planner: TourPlanner
    vehicle: TourVehicle
    start: TourStart
    order: list[str] = Field(description="sensor ids in the order their data is collected")
    path: list[list[float]] = Field(description="the flyable path as [x, y] points (map-local metres)")
    path_t_s: list[float] = Field(default_factory=list,
                                  description="mission time of each path point (s); a hover repeats its point")
    length_m: float
    duration_s: float = Field(description="from the start until the last sensor's data is complete")
    visits: list[TourVisit]
    loiters: list[TourLoiter]
    receive_s: float = Field(description="Σ data_bytes * 8 / rate_bps: the time the radios need")
    overhead_s: float = Field(description="duration_s − receive_s")
    lower_bound_s: float = Field(description="no tour of any planner is shorter (Σ receive time + the minimum "
                                             "spanning tree of the gaps between range disks / speed)")
    planning_s: float
    sensors: list[TourSensorPlanned] = Field(default_factory=list,
                                             description="the sensors as planned (registered ones resolved to their values)")
    map_id: str | None = Field(None, description="as requested")
    path_wgs84: list[list[float]] | None = Field(None, description="path as [lon, lat] points (degrees, WGS 84) "
                                                                   "when map_id is georeferenced; null otherwise")


class TourSummary(WireModel):
    id: str
    created_at: str
    planner: TourPlanner
    vehicle_kind: VehicleKind
    sensors: int
    length_m: float
    duration_s: float


class ToursPublic(WireModel):
    tours: list[TourSummary]


TourLinkModel = Literal["open", "forest", "open_shannon", "forest_shannon"]
MAX_SIMULATED_SENSORS = 50
"""Sensors a tour may have for ``POST /api/tours/{id}/simulate`` (the protocol simulation takes about
0.1 s of CPU time per sensor of the bench's sizes)."""
MAX_SIMULATED_BYTES = 4_000_000
"""Data of all its sensors together (each 256 B chunk is a simulated exchange of frames)."""
MAX_SIMULATED_DURATION_S = 6 * 3600.0
"""Its duration (the track is sampled every 0.5 s)."""


class TourSimulateRequest(WireModel):
    """``POST /api/tours/{id}/simulate``: fly the stored tour through the link model and the ARQ protocol."""

    link: TourLinkModel = Field("open", description="the field test's fit: open field or forest, empirical "
                                                    "(logistic in log-distance) or Shannon-Hartley")
    altitude_m: Number = Field(110.0, gt=0, le=10_000, description="flight altitude above the sensors")
    chunk_bytes: int = Field(256, ge=16, le=1024, strict=True,
                             description="Send_Data payload (256 B fits XBee-PRO 900HP; most firmwares 73-100 B)")
    seed: int = Field(0, ge=0, le=2**31 - 1, strict=True, description="the radio channel's random draws")


class TourSensorDelivery(WireModel):
    sensor: str
    data_bytes: int
    bytes_delivered: int = Field(description="bytes of the file the UAV holds at the end of its session")
    delivered_ratio: float
    complete: bool = Field(description="the whole file arrived and its CRC matched")
    session_start_s: float = Field(description="when the UAV turned to this sensor (done with the previous one)")
    session_end_s: float = Field(description="when it moved on: the file complete, or the contact timeout "
                                             "after the planned departure (or the end of the path)")
    planned_depart_s: float = Field(description="the tour's planned completion (its visit's depart_s)")
    completed_s: float | None
    frames_sent: int
    frames_delivered: int
    data_frames_sent: int
    data_frames_delivered: int
    effective_kbit_s: float


class TourSimulation(WireModel):
    tour_id: str
    link: TourLinkModel
    altitude_m: float
    chunk_bytes: int
    seed: int
    sensors: list[TourSensorDelivery] = Field(description="in the tour's order")
    data_bytes: int
    bytes_delivered: int
    delivered_ratio: float
    sensors_complete: int
    simulation_s: float = Field(description="wall time the simulation took")
