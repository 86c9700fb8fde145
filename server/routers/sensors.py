from __future__ import annotations

import sqlite3
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Response

from schemas.auth import Identity
from schemas.errors import ConflictError, ErrorBody, ForbiddenError, NotFoundError, UnprocessableError
from schemas.sensors import SensorCreate, SensorPublic, SensorsPublic, SensorStatus
from server.db import utcnow
from server.dependencies import DbDep, Reader, StateDep, require
from server.events import durable_transaction, format_us, position_columns, position_from_columns
from server.geoframe import both_positions, georefs
from workers.geo import Georef

router = APIRouter(prefix="/api/sensors", tags=["sensors"])

Registrar = Annotated[Identity, Depends(require("admin", "ingest"))]
_ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorBody}, 403: {"model": ErrorBody}}


def sensor_public(row: sqlite3.Row, georef: Georef | None = None) -> SensorPublic:
    """A sensor's row as the API shows it; ``georef``, its map's, adds the other frame's position."""
    def t(us: int | None) -> str | None:
        return format_us(us) if us is not None else None

    position = position_from_columns(row["frame"], row["px"], row["py"], row["pz"])
    local, wgs84 = both_positions(position, georef)
    return SensorPublic(
        id=row["id"], kind=row["kind"], position=position, position_local=local, position_wgs84=wgs84,
        frame=row["frame"], map_id=row["map_id"], comm_radius_m=row["comm_radius_m"],
        data_bytes=row["data_bytes"], rate_bps=row["rate_bps"],
        cpm_per_usv_h=row["cpm_per_usv_h"], created_at=row["created_at"],
        status=SensorStatus(
            reports=row["reports"], last_report_time=t(row["last_report_us"]),
            last_received_at=row["last_received_at"], battery_v=row["battery_v"],
            battery_pct=row["battery_pct"], battery_time=t(row["battery_us"]),
        ),
    )


def _same_registration(row: sqlite3.Row, body: SensorCreate) -> bool:
    frame, a, b, c = position_columns(body.position)
    return (row["kind"], row["frame"], row["px"], row["py"], row["pz"], row["map_id"], row["comm_radius_m"],
            row["cpm_per_usv_h"], row["data_bytes"], row["rate_bps"]) == (
        body.kind, frame, a, b, c, body.map_id, body.comm_radius_m, body.cpm_per_usv_h, body.data_bytes, body.rate_bps)


@router.post("", status_code=201, response_model=SensorPublic,
             responses={**_ERRORS, 200: {"model": SensorPublic, "description": "already registered, identically"},
                        409: {"model": ErrorBody}, 422: {"model": ErrorBody}})
def create_sensor(body: SensorCreate, response: Response, state: StateDep, who: Registrar) -> SensorPublic:
    """Register a sensor. Registering it again with the same fields is a no-op (200); with other fields, 409.
    An ingest key registers only sensors it is bound to."""
    if who.role == "ingest" and body.id not in who.sensor_ids:
        raise ForbiddenError(
            f"this ingest key may register only its own sensors ({', '.join(who.sensor_ids)}), not {body.id}",
            code="foreign_sensor", details={"sensor_ids": [body.id], "allowed": who.sensor_ids})
    frame, a, b, c = position_columns(body.position)
    with durable_transaction(state.db) as conn:
        if body.map_id is not None and conn.execute("SELECT 1 FROM maps WHERE id = ?", (body.map_id,)).fetchone() is None:
            raise UnprocessableError(
                f"there is no map {body.map_id!r}; GET /api/maps lists the maps (or leave map_id out)",
                code="unknown_map", details=[{"field": "map_id", "problem": "no such map", "type": "unknown_map"}])
        row = conn.execute("SELECT * FROM sensors WHERE id = ?", (body.id,)).fetchone()
        if row is not None:
            if not _same_registration(row, body):
                raise ConflictError(
                    f"sensor {body.id} is already registered with other fields; choose another id",
                    code="sensor_exists", details={"sensor": sensor_public(row).model_dump()})
            response.status_code = 200
            return sensor_public(row, georefs(conn, [row["map_id"]]).get(row["map_id"]))
        conn.execute(
            "INSERT INTO sensors (id, kind, frame, px, py, pz, map_id, comm_radius_m, cpm_per_usv_h, data_bytes, rate_bps, "
            "created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (body.id, body.kind, frame, a, b, c, body.map_id, body.comm_radius_m, body.cpm_per_usv_h, body.data_bytes,
             body.rate_bps, utcnow()),
        )
        row = conn.execute("SELECT * FROM sensors WHERE id = ?", (body.id,)).fetchone()
        geo = georefs(conn, [body.map_id]).get(row["map_id"])
    return sensor_public(row, geo)


@router.get("", response_model=SensorsPublic, responses=_ERRORS)
def list_sensors(db: DbDep, _who: Reader) -> SensorsPublic:
    """Every sensor with its status: last report time, reports accepted, battery when reported."""
    rows = db.execute("SELECT * FROM sensors ORDER BY id").fetchall()
    geo = georefs(db, [r["map_id"] for r in rows])
    return SensorsPublic(sensors=[sensor_public(r, geo.get(r["map_id"])) for r in rows])


@router.get("/{sensor_id}", response_model=SensorPublic, responses={**_ERRORS, 404: {"model": ErrorBody}})
def get_sensor(sensor_id: str, db: DbDep, _who: Reader) -> SensorPublic:
    row = db.execute("SELECT * FROM sensors WHERE id = ?", (sensor_id,)).fetchone()
    if row is None:
        raise NotFoundError(f"there is no sensor {sensor_id!r}; GET /api/sensors lists them", code="sensor_not_found")
    return sensor_public(row, georefs(db, [row["map_id"]]).get(row["map_id"]))
