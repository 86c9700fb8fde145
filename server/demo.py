"""What ``navtiles serve --demo`` adds to the demo city: ground sensors holding data for a ferrying drone.

Five acoustic sensors spread over the demo map, each with its radio range (``comm_radius_m``), the bytes
waiting (``data_bytes``) and its link's delivered rate (``rate_bps``), in the ranges of the dissertation's
simulation (chapter 4: 20-80 kB at 5-20 kbit/s) with ranges of 32-40 m, just above a fixed wing's 30 m turn
radius, so that on the 170 m x 120 m city the ranges leave gaps to fly across. Placed at fractions of the
map's bounds, so the tours of the viewer's Tours panel fly over the city.
"""

from __future__ import annotations

import json

from schemas.sensors import BGEIGIE_CPM_PER_USV_H
from server.db import Database, utcnow

#: (id, fraction of the map's x extent, of its y extent, comm radius m, data bytes, rate bit/s)
DEMO_SENSORS: tuple[tuple[str, float, float, float, float, float], ...] = (
    ("ferry-01", 0.08, 0.15, 36.0, 30_000.0, 12_000.0),
    ("ferry-02", 0.92, 0.10, 38.0, 60_000.0, 16_000.0),
    ("ferry-03", 0.50, 0.55, 32.0, 20_000.0, 8_000.0),
    ("ferry-04", 0.15, 0.90, 40.0, 80_000.0, 20_000.0),
    ("ferry-05", 0.85, 0.85, 35.0, 45_000.0, 10_000.0),
)


def ensure_demo_sensors(db: Database, map_id: str) -> list[str]:
    """Register the demo's sensors on ``map_id`` (map-local positions on its ground) unless a sensor of that
    id exists. Returns the ids registered now."""
    added: list[str] = []
    with db.transaction() as conn:
        row = conn.execute("SELECT bounds FROM maps WHERE id = ?", (map_id,)).fetchone()
        if row is None:
            return added
        bounds = json.loads(row["bounds"])
        lo, hi = bounds["min"], bounds["max"]
        for sid, fx, fy, radius, data, rate in DEMO_SENSORS:
            if conn.execute("SELECT 1 FROM sensors WHERE id = ?", (sid,)).fetchone():
                continue
            x = lo[0] + fx * (hi[0] - lo[0])
            y = lo[1] + fy * (hi[1] - lo[1])
            conn.execute(
                "INSERT INTO sensors (id, kind, frame, px, py, pz, map_id, comm_radius_m, cpm_per_usv_h, data_bytes, "
                "rate_bps, created_at) VALUES (?, 'acoustic', 'map_local', ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (sid, round(x, 2), round(y, 2), round(float(lo[2]), 2), map_id, radius, BGEIGIE_CPM_PER_USV_H, data, rate, utcnow()))
            added.append(sid)
    return added


#: seconds between the demo updater's looks at the demo map
DEMO_UPDATE_POLL_S = 5.0


def demo_update_due(db: Database, map_id: str) -> bool | None:
    """Whether the demo map is ready for its update now (True), later (False), or never (None: it has
    an update, queued, running or done, or its build failed)."""
    from server.updates import busy_job

    with db.connect() as conn:
        row = conn.execute("SELECT state FROM maps WHERE id = ?", (map_id,)).fetchone()
        if row is None or row["state"] == "failed":
            return None
        if conn.execute("SELECT 1 FROM map_updates WHERE map_id = ?", (map_id,)).fetchone():
            return None
        if row["state"] != "ready" or busy_job(conn, map_id) is not None:
            return False
        nav = conn.execute("SELECT state FROM jobs WHERE map_id = ? AND kind = 'build_nav' ORDER BY created_at DESC "
                           "LIMIT 1", (map_id,)).fetchone()
        if nav is None:
            return False
        return True if nav["state"] == "succeeded" else (None if nav["state"] == "failed" else False)


def queue_demo_update(settings, db: Database, map_id: str) -> str:
    """Queue version 2 of the demo map: the same village re-surveyed after a building was removed, one
    added, a wall moved 1 m and a flat roof turned gable (workers.democity.edits), its survey 0.5 m and 1°
    off the map's, so the viewer's
    version slider has a change to show. Returns the update's job id."""
    import tempfile
    from pathlib import Path

    from server.mapstore import georef_of
    from server.scratch import scratch_dir
    from server.updates import create_update_from_file
    from workers.democity import CRS, CityParams
    from workers.democity.edits import generate_edited_city, survey_offset
    from workers.io.writers import write_point_cloud

    edited = generate_edited_city(CityParams(seed=settings.demo_seed, points=settings.demo_points), survey=1)
    xyz, _matrix = survey_offset(edited.city.xyz)  # surveyed from another set-up: 0.5 m and 1° off
    with db.connect() as conn:
        row = conn.execute("SELECT * FROM maps WHERE id = ?", (map_id,)).fetchone()
    with tempfile.TemporaryDirectory(dir=scratch_dir(settings)) as tmp:
        path = Path(tmp) / "demo-city-resurvey.npy"
        write_point_cloud(path, xyz, edited.city.rgb)
        # the village's absolute frame: in its CRS when the map is georeferenced (the demo's is), else as
        # the map's own input coordinates
        created = create_update_from_file(settings, db, row, path, path.name, "m",
                                          CRS if georef_of(row) is not None else None)
    return created.job_id


def run_demo_updater(settings, db: Database, map_id: str, stop) -> None:
    """Wait until the demo map and its cells are built, then queue its update once (a thread of
    ``navtiles serve --demo``; ``stop`` a threading.Event)."""
    import logging

    log = logging.getLogger("navtiles.demo")
    while not stop.wait(DEMO_UPDATE_POLL_S):
        try:
            due = demo_update_due(db, map_id)
            if due is None:
                return
            if due:
                job_id = queue_demo_update(settings, db, map_id)
                print(f"demo update queued: map {map_id} version 2 (a re-survey after four edits), job {job_id}",
                      flush=True)
                return
        except Exception as exc:  # the demo's extra must never take the server down
            log.warning("demo update not queued: %s", exc)
            return
