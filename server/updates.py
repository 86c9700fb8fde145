"""Map updates on the server side (docs/updates.md): staging an update's scan, recording and switching
to the version its job built, the change report between any two versions (JSON and GeoJSON) and what
the ``?since=`` cell tiles send.

An update's scan is validated like an upload (server/ingest.py) and brought into the map-local frame
when it arrives: coordinates in the map's input units and CRS (``local = input * unit_scale -
origin``), or in another CRS that pyproj takes to the map's (through WGS 84). It is stored as a cloud
(``workers.pipeline.save_cloud``) in ``{map_dir}/updates/{job_id}/``, which the job reads with the
map build's reader and removes when it succeeds (a failed job keeps it, so it can be retried).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sqlite3
import uuid
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from schemas.errors import ConflictError, InputError, NotFoundError, UnprocessableError
from schemas.updates import CHANGES, UpdateCreated
from server.db import Database, utcnow
from server.jobs import enqueue
from server.mapstore import georef_of, row_version
from server.scratch import pending, scratch_dir
from server.settings import Settings
from tiles.layout import PARTIAL_SUFFIX, UPDATE_FILE, VERSIONS_DIR, MapLayout, version_dir
from workers.ingest import Limits, LocalCloud, column_bounds, prepare_cloud
from workers.io import detect_format, read_point_cloud
from workers.pipeline import save_cloud

#: the staged scans of updates, inside the map directory
UPDATES_DIR = "updates"
#: the link deploy/nginx.conf serves a map's tiles through once it has a version >= 2
CURRENT_LINK = "current"
#: the jobs that write a map's files: while one is queued or running, an update is refused (409)
WRITING_JOBS = ("build_map", "build_nav", "update_map")
#: half the width of the thin polygon a wall's footprint is drawn as, m
WALL_HALF_WIDTH_M = 0.25
#: |normal z| below which a plane is a wall (its footprint a segment)
WALL_NZ = 0.3


def staged_scan(map_dir: Path, job_id: str) -> Path:
    return Path(map_dir) / UPDATES_DIR / job_id


# ----------------------------------------------------------------------------------- the upload


def busy_job(conn: sqlite3.Connection, map_id: str) -> sqlite3.Row | None:
    """The map's queued or running job that writes its files, if any."""
    return conn.execute(
        f"SELECT id, kind, state FROM jobs WHERE map_id = ? AND state IN ('queued', 'running') AND kind IN "
        f"({', '.join('?' * len(WRITING_JOBS))}) ORDER BY created_at LIMIT 1", (map_id, *WRITING_JOBS)).fetchone()


def update_refusal(conn: sqlite3.Connection, row) -> ConflictError | None:
    """The 409 that keeps an update of the map from starting now, or None."""
    if row["state"] != "ready":
        return ConflictError(f"map {row['id']!r} is {row['state']}; an update needs a built map",
                             code="map_not_ready", details={"state": row["state"]})
    job = busy_job(conn, row["id"])
    if job is not None:
        what = "an update" if job["kind"] == "update_map" else "a build"
        return ConflictError(f"map {row['id']!r} has {what} {job['state']} (job {job['id']}); wait for it to end, "
                             "then send the update again", code="map_busy",
                             details={"job_id": job["id"], "kind": job["kind"], "state": job["state"]})
    return None


def scan_to_local(scan: LocalCloud, row) -> np.ndarray:
    """The prepared scan's points in the map-local frame of ``row``'s map (N, 3) float32.

    A scan with a CRS goes to the map's CRS (through WGS 84: pyproj) when the map has another one, or
    is offset to the map's origin when it is the same; a scan without a CRS is taken in the map's
    input frame (its units, its CRS if it has one). UnprocessableError ``map_not_georeferenced`` for a
    scan in a CRS when the map has none."""
    own = scan.xyz.astype(np.float64) + np.asarray(scan.origin, np.float64)  # input * unit scale (metres)
    origin = np.asarray(json.loads(row["origin"]), np.float64)
    target = georef_of(row)
    if scan.georef is not None:
        if target is None:
            raise UnprocessableError(
                f"the scan is in the CRS {scan.georef.crs!r} but map {row['id']!r} is not georeferenced; send it in "
                "the map's own coordinates, without crs", code="map_not_georeferenced",
                details={"crs": scan.georef.crs})
        same = (scan.georef.crs == target.crs and scan.georef.unit_scale == target.unit_scale
                and scan.georef.vertical_unit_scale == target.vertical_unit_scale)
        if same:
            return (own - origin).astype(np.float32)
        try:
            return target.wgs84_to_local(scan.georef.local_to_wgs84(scan.xyz)).astype(np.float32)
        except InputError as e:
            raise UnprocessableError(f"{e.message}: the scan's CRS cannot be taken to the map's",
                                     code=e.code) from e
    if target is not None and scan.unit_scale == target.unit_scale:
        scales = np.array([target.unit_scale, target.unit_scale, target.unit_scale])
        return target.crs_to_local(own / scales).astype(np.float32)
    return (own - origin).astype(np.float32)


def create_update_from_file(settings: Settings, db: Database, row, upload: Path, filename: str,
                            units: str | None, crs: str | None) -> UpdateCreated:
    """Validate the update's scan, stage it in the map-local frame and queue its job (a rejected scan
    leaves nothing). The version it builds is one past the map's newest."""
    fmt = detect_format(filename)
    size = upload.stat().st_size
    cloud = read_point_cloud(upload, fmt=fmt, max_points=settings.max_points, name=filename)
    if units is None and crs is None and not cloud.units and not cloud.crs:
        units = row["units"]  # the map's frame: its units
    scan = prepare_cloud(cloud, units, crs=crs, limits=Limits(max_points=settings.max_points))
    del cloud
    xyz = scan_to_local(scan, row)
    lo, hi = column_bounds(xyz)
    ox, oy, oz = (float(v) for v in json.loads(row["origin"]))
    local = dataclasses.replace(scan, xyz=xyz, origin=(ox, oy, oz), georef=None,
                                bounds_min=(float(lo[0]), float(lo[1]), float(lo[2])),
                                bounds_max=(float(hi[0]), float(hi[1]), float(hi[2])))
    map_dir = settings.maps_dir / row["id"]
    staging = scratch_dir(settings) / f"update_{uuid.uuid4().hex}.staging"
    final: Path | None = None
    try:
        save_cloud(local, staging)
        with ExitStack() as stack:
            with db.transaction() as conn:
                lock = " FOR UPDATE" if db.dialect == "postgres" else ""
                current = conn.execute(f"SELECT * FROM maps WHERE id = ?{lock}", (row["id"],)).fetchone()
                if current is None:
                    raise NotFoundError(f"there is no map {row['id']!r}; GET /api/maps lists the maps",
                                        code="map_not_found")
                refused = update_refusal(conn, current)
                if refused is not None:
                    raise refused
                newest = conn.execute("SELECT MAX(version) FROM map_versions WHERE map_id = ?",
                                      (row["id"],)).fetchone()[0]
                base = row_version(current)
                version = max(base, int(newest or 1)) + 1
                job_id = enqueue(conn, "update_map", row["id"])
                final = staged_scan(map_dir, job_id)
                stack.enter_context(pending(settings, final))
                final.parent.mkdir(parents=True, exist_ok=True)
                staging.rename(final)
                conn.execute("INSERT INTO map_updates (job_id, map_id, base, version, created_at, source_format, "
                             "source_bytes, points) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                             (job_id, row["id"], base, version, utcnow(), scan.source_format, size, len(xyz)))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if final is not None:
            shutil.rmtree(final, ignore_errors=True)
        raise
    return UpdateCreated(job_id=job_id, version=version)


# ----------------------------------------------------------------------------------- the switch


def switch_link(map_dir: Path, version: int) -> None:
    """Point ``{map_dir}/current`` at the version's directory (deploy/nginx.conf serves through it),
    atomically (a new link renamed over the old); version 1 has no link (nginx serves the map directory)."""
    link = Path(map_dir) / CURRENT_LINK
    if int(version) == 1:
        link.unlink(missing_ok=True)
        return
    tmp = Path(map_dir) / f".{CURRENT_LINK}.{uuid.uuid4().hex[:8]}"
    os.symlink(f"{VERSIONS_DIR}/{int(version)}", tmp)
    try:
        os.replace(tmp, link)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def record_version(conn: sqlite3.Connection, map_id: str, base: int, version: int, job_id: str | None,
                   report: dict, planes: int | None, cells: int | None) -> None:
    """Record version ``version`` (its directory complete) and switch the map to it, inside the caller's
    transaction: the one UPDATE of ``maps.version`` the previous version serves until. ConflictError
    ``update_superseded`` when the map no longer serves ``base``."""
    switched = conn.execute(
        "UPDATE maps SET version = ?, planes = COALESCE(?, planes), cells = COALESCE(?, cells) "
        "WHERE id = ? AND version = ?", (version, planes, cells, map_id, base)).rowcount
    if switched != 1:
        raise ConflictError(f"map {map_id!r} switched to another version while this update ran: send the update "
                            "again", code="update_superseded", details={"base": base, "version": version})
    conn.execute("INSERT INTO map_versions (map_id, version, created_at, job_id, report) VALUES (?, ?, ?, ?, ?)",
                 (map_id, version, utcnow(), job_id, json.dumps(report)))


def sync_links(conn: sqlite3.Connection, maps_dir: Path) -> int:
    """Make every map's ``current`` link name its row's version (a process stopped between a switch's
    commit and its link is caught up at the next start); returns the links made."""
    made = 0
    for map_id, version in conn.execute("SELECT id, version FROM maps WHERE version > 1").fetchall():
        map_dir = Path(maps_dir) / map_id
        link = map_dir / CURRENT_LINK
        want = f"{VERSIONS_DIR}/{int(version)}"
        if map_dir.is_dir() and (not link.is_symlink() or os.readlink(link) != want):
            switch_link(map_dir, int(version))
            made += 1
    return made


def remove_partial(map_dir: Path, version: int) -> None:
    shutil.rmtree(Path(map_dir) / VERSIONS_DIR / f"{int(version)}{PARTIAL_SUFFIX}", ignore_errors=True)


def read_report(map_dir: Path, version: int) -> dict:
    """The change report version ``version`` was built with (its ``update.json``)."""
    return json.loads((version_dir(map_dir, version) / UPDATE_FILE).read_text(encoding="utf-8"))


def count_planes(vdir: Path) -> int:
    return len(json.loads(MapLayout(vdir).planes_file.read_text(encoding="utf-8"))["planes"])


def count_cells(vdir: Path) -> int | None:
    cells = MapLayout(vdir).nav_cells
    return len(json.loads(cells.read_text(encoding="utf-8"))["cells"]) if cells.is_file() else None


# ----------------------------------------------------------------------------------- versions


def known_versions(conn: sqlite3.Connection, map_id: str) -> list[int]:
    """The map's versions, ascending: 1 and every update's."""
    return [1, *(int(r[0]) for r in conn.execute("SELECT version FROM map_versions WHERE map_id = ? ORDER BY version",
                                                 (map_id,)))]


def require_version(versions: list[int], version: int, field: str, map_id: str) -> int:
    if version not in versions:
        raise NotFoundError(f"map {map_id!r} has no version {version}; it has {', '.join(map(str, versions))}",
                            code="version_not_found", details={"field": field, "version": version,
                                                               "versions": versions})
    return version


def span(conn: sqlite3.Connection, row, from_: int | None, to: int | None) -> tuple[int, int]:
    """The (from, to) of a changes request: by default the last two versions. 404 ``no_updates`` for a
    map with one version, ``version_not_found``; 422 ``invalid_version_range`` unless from < to."""
    versions = known_versions(conn, row["id"])
    if len(versions) < 2 and from_ is None and to is None:
        raise NotFoundError(f"map {row['id']!r} has a single version: POST /api/maps/{row['id']}/updates makes "
                            "another", code="no_updates", details={"versions": versions})
    to = require_version(versions, versions[-1] if to is None else to, "to", row["id"])
    if from_ is None:
        earlier = [v for v in versions if v < to]
        if not earlier:
            raise UnprocessableError(f"version {to} is the map's first; give to > 1", code="invalid_version_range",
                                     details={"to": to})
        from_ = earlier[-1]
    require_version(versions, from_, "from", row["id"])
    if from_ >= to:
        raise UnprocessableError(f"from ({from_}) must be an earlier version than to ({to})",
                                 code="invalid_version_range", details={"from": from_, "to": to})
    return from_, to


# ----------------------------------------------------------------------------------- change reports

_RANK = {"kept": 0, "moved": 1, "reshaped": 2}


def _planes_by_id(vdir: Path) -> dict[int, dict]:
    path = MapLayout(vdir).planes_file
    return {int(p["id"]): p for p in json.loads(path.read_text(encoding="utf-8"))["planes"]} if path.is_file() else {}


def _cell_files(vdir: Path) -> list[str]:
    path = MapLayout(vdir).content_index
    return list(json.loads(path.read_text(encoding="utf-8"))["cells"]["file"]) if path.is_file() else []


def _same_plane(a: dict, b: dict) -> bool:
    return (np.allclose(a["normal"], b["normal"], atol=1e-9) and abs(a["offset"] - b["offset"]) <= 1e-9
            and np.asarray(a["boundary"]).shape == np.asarray(b["boundary"]).shape
            and np.allclose(a["boundary"], b["boundary"], atol=1e-6))


def _step(rep: dict) -> dict:
    return {"from": rep["from"], "to": rep["to"], "transform": rep.get("transform") or np.eye(4).tolist(),
            "registration": rep.get("registration")}


def compose(map_dir: Path, from_: int, to: int) -> dict:
    """The change report from ``from_`` to ``to``: the update's own (``versions/{to}/update.json``) for
    adjacent versions, else the updates of the span composed (module doc of docs/updates.md, "API").

    Composition, feature by feature along the chain of updates: ``new`` at some step stays ``new``
    (and a feature both added and removed inside the span is left out); ``removed`` at some step is
    ``removed``; otherwise the strongest of the steps' changes (reshaped > moved > kept), ``moved_m`` the
    sum of the moves (an upper bound of the net move), and a feature whose plane is identical in both
    versions is ``kept`` (moved and moved back). ``cells_changed`` compares the two versions' cell
    files (content-addressed, so a differing name is differing content); ``free_space`` and
    ``timings_s`` add up; ``transform`` is the last update's, every update's is in ``steps``."""
    chain = []
    k = to
    while k > from_:
        rep = read_report(map_dir, k)
        if not int(rep["from"]) < k:
            raise ConflictError(f"the report of version {k} says it was built from version {rep['from']}",
                                code="invalid_change_report", details={"version": k, "from": rep["from"]})
        chain.append(rep)
        k = int(rep["from"])
    if k != from_:
        raise UnprocessableError(f"version {from_} is not on the chain of updates that built version {to}",
                                 code="invalid_version_range", details={"from": from_, "to": to})
    chain.reverse()
    if len(chain) == 1:
        out = dict(chain[0])
        out["steps"] = [_step(chain[0])]
        return out
    state: dict[int, dict[str, Any]] = {}
    gone: set[int] = set()
    for rep in chain:
        for f in rep.get("features", []):
            fid, ch = int(f["id"]), str(f["change"])
            if fid in gone:
                continue
            prev = state.get(fid)
            if prev is None:
                state[fid] = {"change": ch, "moved_m": f.get("moved_m") if ch == "moved" else None}
                continue
            if prev["change"] == "new":
                if ch == "removed":
                    del state[fid]
                    gone.add(fid)
                continue
            if prev["change"] == "removed":
                continue
            if ch in ("removed", "new"):
                state[fid] = {"change": "removed", "moved_m": None}
                continue
            moved = (prev["moved_m"] or 0.0) + (float(f["moved_m"]) if ch == "moved" and f.get("moved_m") else 0.0)
            change = max(prev["change"], ch, key=_RANK.__getitem__)
            state[fid] = {"change": change, "moved_m": moved}
    a_dir, b_dir = version_dir(map_dir, from_), version_dir(map_dir, to)
    a_planes, b_planes = _planes_by_id(a_dir), _planes_by_id(b_dir)
    features = []
    for fid in sorted(state):
        s = state[fid]
        change = s["change"]
        if change in ("moved", "reshaped") and fid in a_planes and fid in b_planes \
                and _same_plane(a_planes[fid], b_planes[fid]):
            change = "kept"
        entry: dict[str, Any] = {"id": fid, "change": change}
        if change == "moved":
            entry["moved_m"] = round(float(s["moved_m"] or 0.0), 6)
        features.append(entry)
    a_cells, b_cells = _cell_files(a_dir), _cell_files(b_dir)
    changed = [c for c, name in enumerate(b_cells) if c >= len(a_cells) or a_cells[c] != name]
    totals = dict.fromkeys(CHANGES, 0)
    for f in features:
        totals[f["change"]] += 1
    gained = sum(float((r.get("free_space") or {}).get("gained_m3", 0.0)) for r in chain)
    lost = sum(float((r.get("free_space") or {}).get("lost_m3", 0.0)) for r in chain)
    timings: dict[str, float] = {}
    for r in chain:
        for name, t in (r.get("timings_s") or {}).items():
            if isinstance(t, int | float):
                timings[name] = round(timings.get(name, 0.0) + float(t), 6)
    last = chain[-1]
    return {"from": from_, "to": to, "transform": last.get("transform") or np.eye(4).tolist(),
            "registration": last.get("registration"), "features": features, "cells_changed": changed,
            "cells": {"total": len(b_cells), "changed": len(changed), "added": max(0, len(b_cells) - len(a_cells)),
                      "removed": max(0, len(a_cells) - len(b_cells))},
            "totals": totals, "free_space": {"gained_m3": round(gained, 6), "lost_m3": round(lost, 6)},
            "timings_s": timings, "steps": [_step(r) for r in chain]}


def footprint(plane: dict) -> np.ndarray | None:
    """The plane's footprint as a closed counter-clockwise ring (K, 2) of map-local XY: its outline's
    XY, or for a wall (``|normal z|`` < :data:`WALL_NZ`, or an outline with no area in XY) the XY
    segment it stands on, buffered by :data:`WALL_HALF_WIDTH_M` each side. None without an outline."""
    b = np.asarray(plane.get("boundary") or [], np.float64).reshape(-1, 3)[:, :2]
    if len(b) < 2 or not np.isfinite(b).all():
        return None
    x, y = b[:, 0], b[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    extent = float(np.ptp(b, axis=0).max())
    if abs(float(plane["normal"][2])) < WALL_NZ or len(b) < 3 or abs(area) <= 0.01 * max(extent, 1e-9) ** 2:
        c = b.mean(axis=0)
        _u, _s, vt = np.linalg.svd(b - c, full_matrices=False)
        d = vt[0]
        t = (b - c) @ d
        p0, p1 = c + t.min() * d, c + max(t.max(), t.min() + 1e-3) * d
        e = np.array([-d[1], d[0]]) * WALL_HALF_WIDTH_M
        ring = np.array([p0 - e, p1 - e, p1 + e, p0 + e])
    else:
        ring = b if area > 0 else b[::-1]
    return np.vstack([ring, ring[:1]])


def geojson(report: dict, map_dir: Path, georef, all_features: bool = False) -> dict:
    """The GeoJSON FeatureCollection of a change report: one Feature per changed feature (every one with
    ``all_features``), its footprint (:func:`footprint`) from version ``to`` (a removed one's from
    ``from``), in WGS 84 ``[lon, lat]`` for a georeferenced map, else map-local ``[x, y]`` metres."""
    a_planes = _planes_by_id(version_dir(map_dir, report["from"]))
    b_planes = _planes_by_id(version_dir(map_dir, report["to"]))
    out = []
    for f in report["features"]:
        if f["change"] == "kept" and not all_features:
            continue
        fid = int(f["id"])
        plane = (a_planes if f["change"] == "removed" else b_planes).get(fid) or a_planes.get(fid)
        ring = None if plane is None else footprint(plane)
        geometry = None
        if ring is not None and plane is not None:
            if georef is not None:
                z = float(np.mean(np.asarray(plane["boundary"], np.float64)[:, 2]))
                lonlat = georef.local_to_wgs84(np.column_stack([ring, np.full(len(ring), z)]))[:, :2]
                coords = [[round(float(lon), 10), round(float(lat), 10)] for lon, lat in lonlat]
                coords[-1] = coords[0]
            else:
                coords = [[round(float(x), 6), round(float(y), 6)] for x, y in ring]
            geometry = {"type": "Polygon", "coordinates": [coords]}
        props = {"id": fid, "change": f["change"], "moved_m": f.get("moved_m")}
        out.append({"type": "Feature", "id": fid, "geometry": geometry, "properties": props})
    return {"type": "FeatureCollection", "features": out, "from": report["from"], "to": report["to"],
            "frame": "wgs84" if georef is not None else "map_local"}


def update_progress():
    """The job progress of an update from its stages' ``(stage, fraction)``
    (:func:`workers.mapupdate.progress.update_progress`)."""
    from workers.mapupdate.progress import update_progress as weighted

    return weighted()


# ----------------------------------------------------------------------------------- ?since= tiles


def since_sizes(store, row, content, since: int):
    """What the ``?since=`` cell GLBs of the map's current content ``content`` send a client holding
    version ``since``'s content (``workers.stream.SinceSizes``), kept per (map, since, current)."""
    from workers.stream import SinceSizes, stale_features

    current = row_version(row)

    def load() -> SinceSizes:
        now = content.auto_sizes()
        if since == current:
            return SinceSizes(now.sets, now, set(), since, current)
        held = store.version_content(row, since).auto_sizes()
        return SinceSizes(held.sets, now, stale_features(held.encoder.meshes, now.encoder.meshes), since, current)

    return store.since.get_or_load((row["id"], int(since), current), load)


def require_since(conn: sqlite3.Connection, row, since: int) -> None:
    """404 ``version_not_found`` unless ``since`` is a version of the map up to its current one."""
    versions = [v for v in known_versions(conn, row["id"]) if v <= row_version(row)]
    require_version(versions, int(since), "since", row["id"])
