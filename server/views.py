"""Database rows to wire models."""

from __future__ import annotations

import json
import sqlite3

from schemas.errors import ErrorInfo
from schemas.jobs import JobPublic
from schemas.maps import FaceCounts, MapPublic, MapReport


def job_public(row: sqlite3.Row) -> JobPublic:
    return JobPublic(
        id=row["id"], map_id=row["map_id"], clip_id=row["clip_id"], kind=row["kind"], state=row["state"], stage=row["stage"],
        progress=row["progress"], error=ErrorInfo.model_validate_json(row["error"]) if row["error"] else None,
        attempts=row["attempts"], created_at=row["created_at"], started_at=row["started_at"],
        finished_at=row["finished_at"],
    )


def latest_job(conn: sqlite3.Connection, map_id: str) -> JobPublic | None:
    row = conn.execute(
        "SELECT * FROM jobs WHERE map_id = ? ORDER BY created_at DESC, id DESC LIMIT 1", (map_id,)
    ).fetchone()
    return job_public(row) if row else None


def map_public(conn: sqlite3.Connection, row: sqlite3.Row) -> MapPublic:
    ready = row["state"] == "ready"
    return MapPublic(
        id=row["id"], name=row["name"], state=row["state"], created_at=row["created_at"],
        source_format=row["source_format"], source_bytes=row["source_bytes"], units=row["units"],
        unit_scale=row["unit_scale"], origin=json.loads(row["origin"]), bounds=json.loads(row["bounds"]),
        points=row["points"], dropped_points=row["dropped_points"], planes=row["planes"], cells=row["cells"],
        faces=FaceCounts.model_validate(json.loads(row["faces"])),
        tileset_url=f"/tiles/{row['id']}/tileset.json" if ready else None,
        tileset_bytes=row["tileset_bytes"] if ready else None,
        report=MapReport.model_validate_json(row["report"]) if ready and row["report"] else None,
        job=latest_job(conn, row["id"]),
    )
