"""The running service against its own OpenAPI document (schemas/openapi.json), by schemathesis with all
its checks: no 5xx, every status documented, responses matching their schemas and content types,
``Allow`` on 405s, schema-valid requests accepted and invalid ones rejected, stateful links.

A real map (with cells, PVS and cell tiles), an acoustic sensor with events, an analysed clip and a tour exist
before the run, and their ids are given to every operation that takes them, so the routes are exercised
past their 404s. Bounded here (``NAVTILES_CONFORMANCE_EXAMPLES``, default 15 per operation); ``make
fuzz`` runs more. The live event streams are left to tests/test_reliability.py and tests/test_tak.py
(they never end by themselves).
The per-key rate limits are off here, so every request reaches the route's own checks however many
schemathesis sends (429 and ``Retry-After`` are in the document; tests/test_ratelimit.py answers them).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
import soundfile as sf

from server.settings import Settings
from tests.conftest import BOOTSTRAP, FAST_NAV_PARAMS, ROOT, LiveServer

pytestmark = pytest.mark.slow
ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}
#: operations whose requests the schema cannot fully judge: what a schema-valid request may still lack,
#: and the status it then gets. The positive-data check accepts those statuses here; every other check
#: (and every other operation) keeps its defaults.
SEMANTIC_REJECTIONS = {
    "POST /api/maps": (400, "the file must be a point cloud of a supported format (bytes the schema cannot describe)"),
    "POST /api/sensors/{sensor_id}/audio": (400, "the file must be WAV, FLAC or OGG audio"),
    "GET /api/events": (400, "a cursor must be a next_cursor this server issued for the same filters"),
    "GET /api/events.geojson": (400, "a cursor must be a next_cursor this server issued for the same filters"),
    "GET /api/events.cot": (400, "a cursor must be a next_cursor this server issued for the same filters"),
    "GET /api/maps/{map_id}/cells": (400, "a bbox's minimum must not exceed its maximum"),
    "POST /api/maps/{map_id}/cells/{cell_id}/missing": (422, "the held items come as items or as features and lods, which pair up (equal lengths); ahead names the map's cells"),
    "POST /api/maps/{map_id}/stream-plan": (422, "the path must have a length and meet the map's cells, and be map-local "
                                                "unless the map is georeferenced"),
    "POST /api/reports": (422, "each report's sensor must be registered, with the fields its type needs"),
    "POST /api/sensors": (422, "a map_id must name an existing map"),
    "POST /api/tours": (422, "sensor_ids name registered map-local sensors, a fixed wing's turn radius fits in every "
                             "range, each sensor needs at most 3600 s of receiving, ids are distinct, a map_id "
                             "names a map, georeferenced for WGS 84 positions"),
    "POST /api/tours/{tour_id}/simulate": (422, "the tour is small enough to simulate (sensors, bytes, duration)"),
    "POST /api/maps/{map_id}/localize": (422, "exactly one of planes or points, enough of them to fix a pose"),
    "POST /api/maps/{map_id}/localize/replay": (422, "the path has two distinct consecutive waypoints and a replay "
                                                     "of at most 120 scans"),
    "POST /api/maps/{map_id}/routes": (422, "the start and goal lie in cells of the vehicle's band that connect, a seen "
                                            "point is seen by some cell, a seen event has a position in this map, "
                                            "WGS 84 points need a georeferenced map"),
    "GET /api/maps/{map_id}/visibility": (422, "a point (x, y and z) or a cell, not both"),
    "POST /api/maps/{map_id}/updates": (400, "the file must be a point cloud of a supported format (bytes the schema "
                                             "cannot describe)"),
    "GET /api/maps/{map_id}/changes": (422, "from comes before to, and to is after the map's first version"),
    "GET /api/maps/{map_id}/changes.geojson": (422, "from comes before to, and to is after the map's first version"),
}


def _wait(c: httpx.Client, job_id: str, timeout: float = 400.0) -> dict:
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        job = c.get(f"/api/jobs/{job_id}").json()
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.1)
    pytest.fail(f"job {job_id} did not finish: {job}")


@pytest.fixture(scope="module")
def populated(tmp_path_factory, nav_city_data):
    tmp = tmp_path_factory.mktemp("conformance")
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=FAST_NAV_PARAMS, max_upload_bytes=50 * 1024**2, max_points=2_000_000,
                        rate_reports_per_s=0, rate_audio_per_s=0, rate_uploads_per_s=0)
    data_dir, map_id = nav_city_data  # the built city, copied: this module writes to it
    shutil.copytree(data_dir, settings.data_dir)
    server = LiveServer(settings)
    try:
        with httpx.Client(base_url=server.url, headers=ADMIN, timeout=60) as c:
            m = c.get(f"/api/maps/{map_id}").json()
            assert m["state"] == "ready" and m["job"]["state"] == "succeeded", m
            created = {"map_id": map_id, "job_id": m["job"]["id"]}
            cells = c.get(f"/api/maps/{map_id}/cells").json()["cells"]
            pair = next((cell["id"], n) for cell in cells for n in cell["neighbors"])
            sensor = {"id": "s_ac", "kind": "acoustic+radiation", "position": {"x": 1.0, "y": 2.0, "z": 0.5},
                      "map_id": created["map_id"], "comm_radius_m": 80.0}
            assert c.post("/api/sensors", json=sensor).status_code == 201
            reports = [{"id": f"rep{i}", "sensor_id": "s_ac", "time": f"2026-03-01T10:00:0{i}Z",
                        "type": "radiation", "cpm": 20 + i} for i in range(5)]
            assert c.post("/api/reports", json={"reports": reports}).json()["accepted"] == 5
            rng = np.random.default_rng(2)
            t = np.arange(16_000) / 16_000
            clip = (0.3 * np.sin(2 * np.pi * 900 * t) * (t > 0.3) * (t < 0.6) + 0.01 * rng.standard_normal(t.size))
            wav = io.BytesIO()
            sf.write(wav, clip.astype(np.float32), 16_000, format="WAV", subtype="PCM_16")
            r = c.post("/api/sensors/s_ac/audio", files={"file": ("clip.wav", wav.getvalue(), "audio/wav")})
            assert r.status_code == 202, r.text
            audio = r.json()
            assert _wait(c, audio["job_id"])["state"] == "succeeded"
            r = c.post("/api/tours", json={"start": {"x": 0.0, "y": 0.0, "heading": 0.0}, "sensor_ids": ["s_ac"],
                                           "sensors": [{"id": "t2", "x": 300.0, "y": 100.0, "data_bytes": 20_000.0,
                                                        "rate_bps": 10_000.0, "comm_radius_m": 60.0}],
                                           "vehicle": {"kind": "fixed_wing", "speed_mps": 15.0, "turn_radius_m": 30.0}})
            assert r.status_code == 200, r.text
            tour_id = r.json()["id"]
        yield server, {"map_id": created["map_id"], "cell_id": pair[0], "from_id": pair[0], "to_id": pair[1],
                       "sensor_id": "s_ac", "clip_id": audio["clip_id"], "job_id": created["job_id"],
                       "tour_id": tour_id}, tmp
    finally:
        server.stop()


def _config(ids: dict, path: Path) -> Path:
    lines = ["[parameters]"] + [f'{k} = {v!r}' if isinstance(v, int) else f'{k} = "{v}"' for k, v in ids.items()]
    lines += ["", "[[operations]]", 'include-name = "DELETE /api/maps/{map_id}"',
              'parameters = { map_id = "map_ffffffffffffffff" }']
    for name, (status, _why) in SEMANTIC_REJECTIONS.items():
        lines += ["", "[[operations]]", f'include-name = "{name}"',
                  f'checks.positive_data_acceptance.expected-statuses = ["2xx", "3xx", 401, 403, 404, 409, 429, {status}]']
    path.write_text("\n".join(lines) + "\n")
    return path


LIVE_STREAMS = ("/api/events/stream", "/api/events/cot/stream")
"""Routes that never end by themselves: left out of the run."""


def test_every_route_conforms_to_the_openapi_document(populated):
    server, ids, tmp = populated
    examples = int(os.environ.get("NAVTILES_CONFORMANCE_EXAMPLES", "15"))
    config = _config(ids, tmp / "schemathesis.toml")
    cmd = [str(Path(sys.executable).parent / "schemathesis"), "--config-file", str(config), "run",
           str(ROOT / "schemas" / "openapi.json"), "--url", server.url, "-H", f"Authorization: Bearer {BOOTSTRAP}",
           "--checks", "all", "--max-examples", str(examples), "--seed", "1",
           *(a for path in LIVE_STREAMS for a in ("--exclude-path", path)), "--no-color", "--request-timeout", "60"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=tmp)
    out = run.stdout + run.stderr
    (ROOT / "artifacts").mkdir(exist_ok=True)
    (ROOT / "artifacts" / "schemathesis.txt").write_text(out)
    assert run.returncode == 0, out[-12_000:]
    doc = json.loads((ROOT / "schemas" / "openapi.json").read_text())
    operations = sum(1 for path, item in doc["paths"].items() if path not in LIVE_STREAMS
                     for method in item if method in ("get", "head", "post", "put", "patch", "delete"))
    assert f"Tested: {operations}" in out, out[-3000:]  # every operation but the stream was exercised
