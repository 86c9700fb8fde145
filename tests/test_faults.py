"""Faults: a full disk under the data directory, and workers killed (SIGKILL) inside each pipeline stage.

The full disk is a small tmpfs mounted over the data directory (root only; CI runs as root). A request
that cannot be stored answers 507 ``storage_full`` with nothing half-written left behind, every report
acknowledged before stays, and the database passes ``PRAGMA integrity_check`` and takes writes again
once space is freed.
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import Database
from server.settings import Settings
from tests.conftest import BOOTSTRAP, FAST_NAV_PARAMS, ROOT, leftovers

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}


@pytest.fixture
def small_disk(tmp_path):
    """A 16 MB tmpfs at tmp_path/data."""
    data = tmp_path / "data"
    data.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(data)], capture_output=True)
    if mounted.returncode != 0:
        msg = f"cannot mount a tmpfs here ({mounted.stderr.decode().strip()}): the full-disk test needs root"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    try:
        yield data
    finally:
        subprocess.run(["umount", "-l", str(data)], check=False)


def _fill(directory: Path, leave_bytes: int) -> Path:
    """A ballast file that leaves about ``leave_bytes`` free on the file system of ``directory``."""
    st = os.statvfs(directory)
    free = st.f_bavail * st.f_frsize
    ballast = directory / "ballast"
    with open(ballast, "wb") as f:
        f.write(b"\0" * max(0, free - leave_bytes))
    return ballast


def _reports(start: int, n: int) -> list[dict]:
    return [{"id": f"r{start + i:07d}", "sensor_id": "s1", "time": "2026-05-01T12:00:00Z", "type": "acoustic_event",
             "label": "gunshot" + "x" * 40, "confidence": 0.9} for i in range(n)]


def test_a_full_disk_gives_507_keeps_what_was_acknowledged_and_leaves_a_sound_database(small_disk):
    settings = Settings(data_dir=small_disk, bootstrap_key=BOOTSTRAP, workers=0, max_upload_bytes=50 * 1024**2)
    with TestClient(create_app(settings)) as c:
        sensor = {"id": "s1", "kind": "acoustic", "position": {"x": 0, "y": 0, "z": 0}}
        assert c.post("/api/sensors", json=sensor, headers=ADMIN).status_code == 201
        ballast = _fill(small_disk, 256 * 1024)
        # an upload bigger than what is left
        rng = np.random.default_rng(0)
        cloud = "\n".join(" ".join(f"{v:.4f}" for v in p) for p in rng.random((40_000, 3)) * 50).encode()
        r = c.post("/api/maps", headers=ADMIN, files={"file": ("big.xyz", cloud)}, data={"name": "big"})
        assert r.status_code == 507, r.text
        assert r.json()["error"]["code"] == "storage_full"
        left = leftovers(settings)
        assert left["maps"] == [] and left["jobs"] == [] and left["files"] == []
        # reports until the disk is full: every acknowledged one stays, the refused batch stored nothing
        acknowledged, refused, start = 0, None, 0
        for _ in range(400):
            r = c.post("/api/reports", json={"reports": _reports(start, 200)}, headers=ADMIN)
            if r.status_code != 200:
                refused = r
                break
            acknowledged += r.json()["accepted"]
            start += 200
        assert refused is not None and refused.status_code == 507, (acknowledged, refused and refused.text)
        assert refused.json()["error"]["code"] == "storage_full" and acknowledged > 0
    ballast.unlink()
    db = Database(settings.db_path)
    with db.connect() as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        ids = [r[0] for r in conn.execute("SELECT report_id FROM events ORDER BY report_id")]
    assert ids == [f"r{i:07d}" for i in range(acknowledged)]
    with TestClient(create_app(settings)) as c:  # space again: writes work
        r = c.post("/api/reports", json={"reports": _reports(start, 200)}, headers=ADMIN)
        assert r.status_code == 200 and r.json()["accepted"] == 200


# --------------------------------------------------------------------------------------- killed workers

#: coarse cells and few rays: a killed job runs again from its first stage, so each kill repeats the work before it
NAV_PARAMS = {"cells": {**FAST_NAV_PARAMS["cells"], "voxel_m": 2.0},
              "pvs": {**FAST_NAV_PARAMS["pvs"], "uniform_rays": 256, "adaptive_rays": 1}}
#: every stage of the two jobs of an upload, in order (workers/pipeline.py STAGES, NAV_STAGES)
KILL_STAGES = (("build_map", "planes"), ("build_map", "meshes"), ("build_map", "tiles"),
               ("build_nav", "cells"), ("build_nav", "pvs"), ("build_nav", "content"))


def _worker(data: Path) -> subprocess.Popen:
    import json

    env = {**os.environ, "NAVTILES_DATA_DIR": str(data), "NAVTILES_JOB_LEASE_S": "1", "NAVTILES_JOB_POLL_S": "0.05",
           "NAVTILES_JOB_MAX_ATTEMPTS": "20", "NAVTILES_NAV": "true", "NAVTILES_NAV_PROCESSES": "1",
           "NAVTILES_NAV_PARAMS": json.dumps(NAV_PARAMS), "NAVTILES_AUDIO_WORKERS": "0"}
    return subprocess.Popen([sys.executable, "-m", "server.cli", "worker"], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _running(db_path: Path) -> tuple[str, str, str, str | None] | None:
    """(kind, stage, state, lease owner) of the newest build job."""
    conn = sqlite3.connect(db_path, timeout=5)
    try:
        row = conn.execute("SELECT kind, stage, state, lease_owner FROM jobs WHERE kind IN ('build_map', 'build_nav') "
                           "ORDER BY created_at DESC, id DESC LIMIT 1").fetchone()
    finally:
        conn.close()
    return row


@pytest.mark.slow
def test_a_worker_killed_inside_each_stage_leaves_the_job_to_the_next_one_which_finishes_it(tmp_path):
    from workers.democity import CityParams, generate_city
    from workers.io.writers import write_point_cloud

    data = tmp_path / "data"
    settings = Settings(data_dir=data, bootstrap_key=BOOTSTRAP, workers=0, nav=True, nav_params=NAV_PARAMS)
    city = generate_city(CityParams(seed=5, points=100_000, size_m=(100.0, 80.0)))
    cloud = tmp_path / "city.laz"
    write_point_cloud(cloud, city.xyz, city.rgb)
    with TestClient(create_app(settings)) as c:
        r = c.post("/api/maps", headers=ADMIN, files={"file": (cloud.name, cloud.read_bytes())}, data={"name": "city"})
        assert r.status_code == 202, r.text
        map_id = r.json()["map_id"]

    order = {s: i for i, s in enumerate(KILL_STAGES)}
    killed: list[tuple[str, str]] = []
    dead: set[str | None] = set()  # lease owners killed: their job's row says running until it is taken again
    worker = _worker(data)
    try:
        for target in KILL_STAGES:
            t0 = time.monotonic()
            while True:
                assert time.monotonic() - t0 < 300, f"the job never reached {target}: {_running(settings.db_path)}"
                row = _running(settings.db_path)
                if row and row[2] == "running" and row[3] not in dead and (row[0], row[1]) in order:
                    at = order[(row[0], row[1])]
                    if at == order[target]:
                        time.sleep(0.1)  # well inside the stage
                        worker.kill()
                        worker.wait(10)
                        # what the kill hit: a short stage (tiles) can end within the 0.1 s, and its job
                        # with it; a job left running took the kill, anything else lost no attempt
                        hit = _running(settings.db_path)
                        if hit is not None and hit[2] == "running" and hit[3] not in dead:
                            killed.append((hit[0], hit[1]))
                            dead.add(hit[3])
                        worker = _worker(data)
                        break
                    if at > order[target]:
                        break  # the stage passed between two looks: go on to the next
                time.sleep(0.01)
        t0 = time.monotonic()
        while (row := _running(settings.db_path)) is None or row[:1] != ("build_nav",) or row[2] != "succeeded":
            assert time.monotonic() - t0 < 400 and (row is None or row[2] != "failed"), row
            time.sleep(0.1)
    finally:
        worker.kill()
        worker.wait(10)
    # the stages of any length were all hit (the short ones may pass between two looks)
    assert {("build_map", "planes"), ("build_nav", "pvs"), ("build_nav", "content")} <= set(killed), killed
    print("killed inside", killed)
    with TestClient(create_app(settings)) as c:
        m = c.get(f"/api/maps/{map_id}", headers=ADMIN).json()
        assert m["state"] == "ready" and m["cells"] > 0
        tileset = c.get(f"/tiles/{map_id}/tileset.json", headers=ADMIN)
        assert tileset.status_code == 200 and tileset.json()["asset"]["version"] == "1.1"
        for cell in range(m["cells"]):
            g = c.get(f"/tiles/{map_id}/cells/{cell}.glb", headers=ADMIN)
            assert g.status_code == 200 and g.content[:4] == b"glTF"
    map_dir = settings.maps_dir / map_id
    assert not [p for p in map_dir.rglob("*.part*")], "a killed stage's partial output was left behind"
    with Database(settings.db_path).connect() as conn:
        attempts = dict(conn.execute("SELECT kind, attempts FROM jobs"))
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    kills = {k: sum(1 for kind, _ in killed if kind == k) for k in ("build_map", "build_nav")}
    assert attempts == {k: v + 1 for k, v in kills.items()}, (attempts, killed)


# --------------------------------------------------------------------------------------- killed servers

_DIES_BETWEEN_RENAME_AND_COMMIT = """
import os, signal, sys
from pathlib import Path
from server.scratch import pending, scratch_dir
from server.settings import Settings
s = Settings(data_dir=Path(sys.argv[1]))
notes = []
for name in sys.argv[2:]:
    staging = scratch_dir(s) / f"{name}.staging"
    staging.mkdir()
    (staging / "meta.json").write_text("{}")
    (scratch_dir(s) / f"upload_{name}.xyz").write_text("1 2 3")
    s.maps_dir.mkdir(parents=True, exist_ok=True)
    notes.append(pending(s, s.maps_dir / name))
    notes[-1].__enter__()
    staging.rename(s.maps_dir / name)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_process_killed_between_moving_a_map_into_place_and_committing_its_row_leaves_nothing_after_restart(
        settings, admin):
    from server.scratch import scratch_dir

    with TestClient(create_app(settings)) as c:  # a map with its row, named in a dead process's note below
        cloud = "\n".join(f"{x} {y} 0" for x in range(30) for y in range(30)).encode()
        kept = c.post("/api/maps", headers=admin, files={"file": ("flat.xyz", cloud)}).json()["map_id"]
    live = scratch_dir(settings)  # this process's, used by the upload above
    dead = subprocess.run([sys.executable, "-c", _DIES_BETWEEN_RENAME_AND_COMMIT, str(settings.data_dir),
                           "map_orphan1", "map_orphan2"], cwd=ROOT, capture_output=True)
    assert dead.returncode == -9, dead.stderr.decode()
    # the dead process's scratch directory: its staging files, an upload and the notes of both maps
    (dead_dir,) = [p for p in settings.tmp_dir.iterdir() if p.is_dir() and p != live]
    (dead_dir / "pending-kept").write_text(str((settings.maps_dir / kept).resolve()))
    assert sorted(p.name for p in settings.maps_dir.iterdir()) == sorted([kept, "map_orphan1", "map_orphan2"])
    # a live process's own note (this one) must survive the sweep: its lock is held
    (settings.maps_dir / "map_live").mkdir()
    (live / "pending-live").write_text(str((settings.maps_dir / "map_live").resolve()))
    with TestClient(create_app(settings)) as c:
        assert [m["id"] for m in c.get("/api/maps", headers=admin).json()["maps"]] == [kept]
    assert sorted(p.name for p in settings.maps_dir.iterdir()) == sorted([kept, "map_live"])
    assert not dead_dir.exists() and (live / "pending-live").exists()
    assert [p for p in settings.tmp_dir.iterdir()] == [live]


@pytest.mark.slow
def test_a_server_killed_in_the_middle_of_an_upload_keeps_the_acknowledged_map_and_nothing_of_the_cut_one(tmp_path):
    import threading

    import httpx

    from tests.test_reports_durability import HEADERS, Server

    data = tmp_path / "data"
    server = Server(data, workers=1, env={"NAVTILES_JOB_LEASE_S": "2", "NAVTILES_NAV": "false"})
    try:
        base = server.start()
        rng = np.random.default_rng(3)
        small = "\n".join(" ".join(f"{v:.3f}" for v in p) for p in rng.random((20_000, 3)) * 40).encode()
        r = httpx.post(base + "/api/maps", headers=HEADERS, files={"file": ("small.xyz", small)}, timeout=60)
        assert r.status_code == 202, r.text
        acknowledged = r.json()["map_id"]

        boundary = "navtilesfaultboundary"
        big = b"\n".join(b"%d %d 1.5" % (i % 1000, i // 1000) for i in range(400_000))
        body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.xyz\"\r\n"
                f"Content-Type: application/octet-stream\r\n\r\n").encode() + big + f"\r\n--{boundary}--\r\n".encode()
        half, sent_half, outcome = len(body) // 2, threading.Event(), {}

        def chunks():
            for at in range(0, len(body), 64 * 1024):
                if at >= half:
                    sent_half.set()
                    time.sleep(0.05)
                yield body[at:at + 64 * 1024]

        def upload():
            try:
                outcome["response"] = httpx.post(base + "/api/maps", content=chunks(), timeout=60, headers={
                    **HEADERS, "Content-Type": f"multipart/form-data; boundary={boundary}"})
            except httpx.HTTPError as exc:
                outcome["error"] = exc

        t = threading.Thread(target=upload)
        t.start()
        assert sent_half.wait(30)
        server.proc.kill()
        server.proc.wait(10)
        t.join(30)
        assert "error" in outcome, outcome  # cut short: never acknowledged

        base = server.start()
        deadline = time.monotonic() + 180
        while (m := httpx.get(f"{base}/api/maps/{acknowledged}", headers=HEADERS).json())["state"] != "ready":
            assert m["state"] == "processing" and time.monotonic() < deadline, m
            time.sleep(0.2)
        assert [m["id"] for m in httpx.get(base + "/api/maps", headers=HEADERS).json()["maps"]] == [acknowledged]
        assert [p.name for p in (data / "maps").iterdir()] == [acknowledged]
        assert not [p for p in (data / "tmp").rglob("*") if p.name != ".lock" and not p.is_dir()]
        jobs = httpx.get(f"{base}/api/maps/{acknowledged}", headers=HEADERS).json()
        assert jobs["state"] == "ready"
    finally:
        server.stop()
