"""Data-ferrying tours: plan one (``POST /api/tours``), read it back, list them, fly it through the radio."""

from __future__ import annotations

import json
import math
import secrets
import sqlite3
import time
from typing import Any

import numpy as np
from fastapi import APIRouter

from schemas.errors import ErrorBody, NotFoundError, UnprocessableError
from schemas.tours import (
    DEFAULT_COMM_RADIUS_M,
    DEFAULT_DATA_BYTES,
    DEFAULT_RATE_BPS,
    MAX_RECEIVE_S,
    MAX_SIMULATED_BYTES,
    MAX_SIMULATED_DURATION_S,
    MAX_SIMULATED_SENSORS,
    TourCreate,
    TourLoiter,
    TourPublic,
    TourSensorDelivery,
    TourSensorPlanned,
    TourSimulateRequest,
    TourSimulation,
    ToursPublic,
    TourStart,
    TourSummary,
    TourVisit,
)
from server.db import utcnow
from server.dependencies import DbDep, Reader, StateDep
from server.geoframe import answer_wgs84, not_georeferenced, to_local
from server.mapstore import georef_of
from workers.ferry.planners import PlanningError, plan_tour
from workers.ferry.tour_link import fly_tour
from workers.ferry.tours import Sensor, Tour, Vehicle
from workers.geo import Georef

router = APIRouter(prefix="/api/tours", tags=["tours"])
_ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorBody}, 403: {"model": ErrorBody}}

MAX_PATH_POINTS = 50_000
"""The answer's path is sampled more coarsely than ``path_step_m`` when it would have more points."""


def _problem(field: str, problem: str, kind: str) -> dict:
    return {"field": field, "problem": problem, "type": kind}


def _map_georef(body: TourCreate, conn: sqlite3.Connection) -> Georef | None:
    """The georeference of the tour's ``map_id`` (None without one); 422 ``unknown_map`` for a map not there,
    ``map_not_georeferenced`` when WGS 84 is given without a georeferenced map."""
    georef = None
    if body.map_id is not None:
        row = conn.execute("SELECT id, georef FROM maps WHERE id = ?", (body.map_id,)).fetchone()
        if row is None:
            raise UnprocessableError(
                f"there is no map {body.map_id!r}; GET /api/maps lists the maps (or leave map_id out)",
                code="unknown_map", details=[_problem("map_id", "no such map", "unknown_map")])
        georef = georef_of(row)
    if georef is None:
        wgs84 = (["start"] if body.start.lat is not None else []) + [
            f"sensors.{i}" for i, s in enumerate(body.sensors) if s.lat is not None]
        if wgs84:
            raise not_georeferenced(body.map_id, wgs84[0])
    return georef


def _xy(georef: Georef | None, lon: float, lat: float) -> tuple[float, float]:
    """Map-local x, y of a WGS 84 lon, lat, taken at the height of the local frame's origin (tours are planar)."""
    assert georef is not None  # _map_georef refused WGS 84 without one
    x, y, _z = to_local(georef, [[lon, lat, georef.origin_wgs84()[2]]])[0]
    return round(float(x), 6), round(float(y), 6)


def _start(body: TourCreate, georef: Georef | None) -> TourStart:
    s = body.start
    if s.lat is not None and s.lon is not None:
        x, y = _xy(georef, s.lon, s.lat)
        return TourStart(x=x, y=y, heading=s.heading)
    assert s.x is not None and s.y is not None  # the schema took one pair, whole
    return TourStart(x=s.x, y=s.y, heading=s.heading)


def _sensors(body: TourCreate, conn: sqlite3.Connection, georef: Georef | None = None) -> list[Sensor]:
    """The request's sensors, registered ones resolved; UnprocessableError listing every bad entry."""
    out: list[Sensor] = []
    problems: list[dict] = []
    for i, given in enumerate(body.sensors):
        if given.lat is not None and given.lon is not None:
            x, y = _xy(georef, given.lon, given.lat)
        else:
            assert given.x is not None and given.y is not None  # the schema took one pair, whole
            x, y = given.x, given.y
        out.append(Sensor(given.id if given.id is not None else str(i), x, y, given.data_bytes,
                          given.rate_bps, given.comm_radius_m))
    d = body.sensor_defaults
    for i, sid in enumerate(body.sensor_ids):
        row = conn.execute("SELECT frame, px, py, pz, comm_radius_m, data_bytes, rate_bps FROM sensors WHERE id = ?",
                           (sid,)).fetchone()
        if row is None:
            problems.append(_problem(f"sensor_ids.{i}", f"there is no sensor {sid!r}; GET /api/sensors lists them",
                                     "unknown_sensor"))
            continue
        if row["frame"] != "map_local" and georef is None:
            problems.append(_problem(f"sensor_ids.{i}", f"sensor {sid!r} has a WGS 84 position; tours need "
                                     "map-local x, y, or a georeferenced map_id", "sensor_not_local"))
            continue
        if row["frame"] == "wgs84" and georef is not None:  # stored as (lat, lon, alt)
            x, y, _z = to_local(georef, [[row["py"], row["px"], row["pz"]]])[0]
            sx, sy = round(float(x), 6), round(float(y), 6)
        else:
            sx, sy = float(row["px"]), float(row["py"])
        v = body.sensor_values.get(sid)
        data = next(x for x in (v.data_bytes if v else None, row["data_bytes"], d.data_bytes, DEFAULT_DATA_BYTES)
                    if x is not None)
        rate = next(x for x in (v.rate_bps if v else None, row["rate_bps"], d.rate_bps, DEFAULT_RATE_BPS)
                    if x is not None)
        radius = next(x for x in (v.comm_radius_m if v else None, row["comm_radius_m"], d.comm_radius_m,
                                  DEFAULT_COMM_RADIUS_M) if x is not None)
        out.append(Sensor(sid, sx, sy, float(data), float(rate), float(radius)))
    seen: set[str] = set()
    for s in out:
        if s.id in seen:
            problems.append(_problem("sensors", f"sensor {s.id!r} appears twice", "duplicate_sensor"))
        seen.add(s.id)
        if s.receive_s > MAX_RECEIVE_S:
            problems.append(_problem("sensors", f"sensor {s.id!r} needs {s.receive_s:.0f} s to send its data; "
                                     f"at most {MAX_RECEIVE_S:.0f} s per sensor", "receive_time_too_long"))
    if problems:
        code = problems[0]["type"] if len({p["type"] for p in problems}) == 1 else "validation_error"
        raise UnprocessableError("some sensors cannot be planned; see details", code=code, details=problems)
    return out


def _public(tour: Tour, tour_id: str, created_at: str, body: TourCreate, georef: Georef | None = None) -> TourPublic:
    step = max(body.path_step_m, tour.length_m / MAX_PATH_POINTS)
    pts, times = tour.timed_polyline(step)
    path = [[round(float(x), 3), round(float(y), 3)] for x, y in pts]
    path_wgs84 = None
    if georef is not None and path:  # planar: at the height of the local frame's origin
        lla = answer_wgs84(georef, [[x, y, 0.0] for x, y in path])
        path_wgs84 = [p[:2] for p in lla] if lla is not None else None
    return TourPublic(
        id=tour_id, created_at=created_at, planner=body.planner, vehicle=body.vehicle, start=_start(body, georef),
        map_id=body.map_id, path_wgs84=path_wgs84,
        order=tour.order, path=path, path_t_s=[round(float(t), 4) for t in times], length_m=tour.length_m, duration_s=tour.duration_s,
        visits=[TourVisit(sensor=v.sensor, arrive_s=v.arrive_s, depart_s=v.depart_s, bytes=v.bytes)
                for v in tour.visits],
        loiters=[TourLoiter(sensor=c.sensor, x=c.x, y=c.y, radius_m=c.radius_m) for c in tour.loiters],
        receive_s=tour.receive_s, overhead_s=tour.overhead_s, lower_bound_s=tour.lower_bound_s,
        planning_s=tour.planning_s,
        sensors=[TourSensorPlanned(id=s.id, x=s.x, y=s.y, data_bytes=s.data_bytes, rate_bps=s.rate_bps,
                                   comm_radius_m=s.comm_radius_m) for s in tour.sensors],
    )


@router.post("", response_model=TourPublic, responses={**_ERRORS, 422: {"model": ErrorBody}})
def create_tour(body: TourCreate, db: DbDep, state: StateDep, who: Reader) -> TourPublic:
    """Plan a tour collecting the data of every sensor and store it (``GET /api/tours/{id}`` returns it).

    The visits are measured by simulating the path: each sensor sends while the vehicle is within its
    ``comm_radius_m``, one sensor at a time in ``order``. A fixed-wing vehicle cannot stay in range of a
    sensor whose radius is below its turn radius (422 ``range_below_turn_radius``)."""
    georef = _map_georef(body, db)
    sensors = _sensors(body, db, georef)
    start = _start(body, georef)
    v = body.vehicle
    vehicle = Vehicle(v.kind, v.speed_mps, v.turn_radius_m if v.kind == "fixed_wing" else 0.0)
    try:
        tour = plan_tour((start.x, start.y, start.heading), sensors, vehicle, body.planner, body.seed)
    except PlanningError as exc:
        raise UnprocessableError(str(exc), code="range_below_turn_radius" if "turn radius" in str(exc)
                                 else "unplannable", details=[_problem("sensors", str(exc), "unplannable")]) from exc
    if not all(math.isfinite(x) for x in (tour.length_m, tour.duration_s)):
        raise UnprocessableError("the tour could not be planned with finite length", code="unplannable")
    tour_id = "tour_" + secrets.token_hex(6)
    created_at = utcnow()
    public = _public(tour, tour_id, created_at, body, georef)
    with state.db.transaction() as conn:
        conn.execute(
            "INSERT INTO tours (id, planner, vehicle_kind, sensors, length_m, duration_s, request, tour, "
            "created_by, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (tour_id, body.planner, v.kind, len(sensors), public.length_m, public.duration_s,
             body.model_dump_json(), public.model_dump_json(), who.key_id, created_at))
    return public


@router.get("", response_model=ToursPublic, responses=_ERRORS)
def list_tours(db: DbDep, _who: Reader) -> ToursPublic:
    """Every stored tour, newest first, without paths."""
    rows = db.execute("SELECT id, created_at, planner, vehicle_kind, sensors, length_m, duration_s FROM tours "
                      "ORDER BY created_at DESC, id").fetchall()
    return ToursPublic(tours=[TourSummary(**dict(r)) for r in rows])


@router.get("/{tour_id}", response_model=TourPublic, responses={**_ERRORS, 404: {"model": ErrorBody}})
def get_tour(tour_id: str, db: DbDep, _who: Reader) -> TourPublic:
    row = db.execute("SELECT tour FROM tours WHERE id = ?", (tour_id,)).fetchone()
    if row is None:
        raise NotFoundError(f"there is no tour {tour_id!r}; GET /api/tours lists them", code="tour_not_found")
    return TourPublic.model_validate(json.loads(row["tour"]))


@router.post("/{tour_id}/simulate", response_model=TourSimulation,
             responses={**_ERRORS, 404: {"model": ErrorBody}, 422: {"model": ErrorBody}})
def simulate_tour(tour_id: str, body: TourSimulateRequest, db: DbDep, _who: Reader) -> TourSimulation:
    """Fly the stored tour's timed path through the link model and the ARQ protocol (real frames, XBee
    framing, selective acks, timeouts) and report what each sensor delivered. One sensor at a time in the
    tour's order; a sensor whose file is not complete is left at the contact timeout after its planned
    departure. Seeded: the same request gives the same answer. Nothing is stored."""
    row = db.execute("SELECT tour FROM tours WHERE id = ?", (tour_id,)).fetchone()
    if row is None:
        raise NotFoundError(f"there is no tour {tour_id!r}; GET /api/tours lists them", code="tour_not_found")
    tour = TourPublic.model_validate(json.loads(row["tour"]))
    data = sum(s.data_bytes for s in tour.sensors)
    if len(tour.sensors) > MAX_SIMULATED_SENSORS or data > MAX_SIMULATED_BYTES or tour.duration_s > MAX_SIMULATED_DURATION_S:
        raise UnprocessableError(
            f"the tour is too large to simulate ({len(tour.sensors)} sensors, {data:.0f} bytes, {tour.duration_s:.0f} s); "
            f"the protocol simulation takes at most {MAX_SIMULATED_SENSORS} sensors, {MAX_SIMULATED_BYTES} bytes "
            f"and {MAX_SIMULATED_DURATION_S:.0f} s", code="tour_too_large",
            details=[_problem("tour_id", "too large to simulate", "tour_too_large")])
    if len(tour.path) < 2 or len(tour.path_t_s) != len(tour.path) or not set(tour.order) <= {s.id for s in tour.sensors}:
        raise UnprocessableError("this tour has no timed path to fly (plan it again)", code="tour_not_timed",
                                 details=[_problem("tour_id", "no timed path", "tour_not_timed")])
    by_id = {s.id: Sensor(s.id, s.x, s.y, s.data_bytes, s.rate_bps, s.comm_radius_m) for s in tour.sensors}
    departs = {v.sensor: v.depart_s for v in tour.visits}
    t0 = time.perf_counter()
    got = fly_tour(np.array(tour.path), np.array(tour.path_t_s), [by_id[i] for i in tour.order],
                   [departs[i] for i in tour.order], terrain=body.link, altitude_m=body.altitude_m,
                   chunk_bytes=body.chunk_bytes, seed=body.seed)
    total = sum(d.data_bytes for d in got)
    delivered = sum(d.bytes_delivered for d in got)
    return TourSimulation(
        tour_id=tour_id, link=body.link, altitude_m=body.altitude_m, chunk_bytes=body.chunk_bytes, seed=body.seed,
        sensors=[TourSensorDelivery(
            sensor=d.sensor, data_bytes=d.data_bytes, bytes_delivered=d.bytes_delivered,
            delivered_ratio=d.delivered_ratio, complete=d.complete, session_start_s=d.session_start_s,
            session_end_s=d.session_end_s, planned_depart_s=d.planned_depart_s, completed_s=d.completed_s,
            frames_sent=d.frames_sent, frames_delivered=d.frames_delivered, data_frames_sent=d.data_frames_sent,
            data_frames_delivered=d.data_frames_delivered, effective_kbit_s=d.effective_kbit_s) for d in got],
        data_bytes=total, bytes_delivered=delivered, delivered_ratio=delivered / total if total else 1.0,
        sensors_complete=sum(d.complete for d in got), simulation_s=time.perf_counter() - t0)
