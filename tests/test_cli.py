"""The navtiles command as users run it: demo-city, build, worker (as a separate process)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from tests.conftest import BOOTSTRAP, shared_path, wait_job
from tiles.validate import validate_glb, validate_tileset

NAVTILES = str(Path(sys.executable).parent / "navtiles")


def test_demo_city_then_build(tmp_path):
    out = tmp_path / "city.laz"
    r = subprocess.run([NAVTILES, "demo-city", "--out", str(out), "--points", "100000", "--seed", "3", "--json"],
                       capture_output=True, text=True, check=True)
    summary = json.loads(r.stdout)
    assert summary["points"] == 100_000 and summary["planes"] >= 40
    truth = json.loads(Path(summary["truth_path"]).read_text())
    assert len(truth["planes"]) == summary["planes"]

    r = subprocess.run([NAVTILES, "build", str(out), "--out", str(tmp_path / "map"), "--json", "--no-cells"],
                       capture_output=True, text=True, check=True)
    report = json.loads(r.stdout)
    assert report["points"] == 100_000 and report["tiles"] >= 2
    tileset = Path(report["tileset"])
    assert validate_tileset(tileset, shared_path("spec/3d-tiles-1.1-schema")) == []
    glbs = sorted(tileset.parent.rglob("*.glb"))
    results = validate_glb(glbs)
    assert len(results) == len(glbs) and all(v["errors"] == 0 for v in results.values()), results


def test_demo_city_rejects_out_of_range_points(tmp_path):
    r = subprocess.run([NAVTILES, "demo-city", "--out", str(tmp_path / "c.las"), "--points", "50"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "invalid_points" in r.stderr
    assert not (tmp_path / "c.las").exists()


def test_separate_worker_process_runs_the_job(tmp_path):
    data = tmp_path / "data"
    settings = Settings(data_dir=data, bootstrap_key=BOOTSTRAP, workers=0)
    headers = {"Authorization": f"Bearer {BOOTSTRAP}"}
    rng = np.random.default_rng(5)
    cloud = tmp_path / "c.xyz"
    np.savetxt(cloud, rng.uniform(0, 30, size=(4000, 3)), fmt="%.4f")
    with TestClient(create_app(settings)) as c:
        with open(cloud, "rb") as f:
            ids = c.post("/api/maps", headers=headers, files={"file": ("c.xyz", f)}).json()
        worker = subprocess.Popen([NAVTILES, "worker", "--data-dir", str(data)],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            job = wait_job(c, ids["job_id"], headers, timeout=60)
        finally:
            worker.terminate()
            log = worker.communicate(timeout=20)[0]
        assert job["state"] == "succeeded", (job, log)
        assert "claimed by" in log
        assert c.get(f"/api/maps/{ids['map_id']}", headers=headers).json()["state"] == "ready"
