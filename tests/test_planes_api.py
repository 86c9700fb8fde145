"""GET /api/maps/{id}/planes end to end: the demo city uploaded, built, and its planes scored on ground truth."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from tests.conftest import shared_path, wait_job
from tiles.validate import validate_glb, validate_tileset
from workers.democity import CityParams, generate_city
from workers.evaluate import match_planes
from workers.io.writers import write_point_cloud


def test_demo_city_planes_match_ground_truth(client, admin, settings, tmp_path):
    city = generate_city(CityParams(seed=11, points=300_000))
    path = tmp_path / "city.laz"
    write_point_cloud(path, city.xyz, city.rgb)
    with open(path, "rb") as f:
        r = client.post("/api/maps", headers=admin, files={"file": (path.name, f)},
                        data={"name": "city", "sigma_m": "0.03"})
    assert r.status_code == 202, r.text
    ids = r.json()
    job = wait_job(client, ids["job_id"], admin, timeout=120)
    assert job["state"] == "succeeded", job
    m = client.get(f"/api/maps/{ids['map_id']}", headers=admin).json()
    planes = client.get(f"/api/maps/{ids['map_id']}/planes", headers=admin).json()["planes"]
    assert m["planes"] == len(planes) >= 40
    assert m["report"]["points_on_planes"] == sum(p["inliers"] for p in planes)
    assert set(m["report"]["timings_s"]) == {"planes", "meshes", "tiles"}
    storage = m["report"]["storage"]
    lods = storage["lods"]
    assert m["faces"] == {lod: lods[lod]["faces"] for lod in ("fine", "medium", "coarse")}
    assert lods["fine"]["faces"] >= lods["medium"]["faces"] >= lods["coarse"]["faces"] > 0
    assert lods["fine"]["features"] == m["planes"]
    assert storage["cloud"]["points"] == 300_000 and lods["coarse"]["bytes"] < lods["fine"]["bytes"] < storage["cloud"]["bytes"]
    # the whole map tileset (meshes + the point tileset beside them) is valid 3D Tiles 1.1 and glTF
    tiles_dir = settings.maps_dir / ids["map_id"] / "tiles"
    schema_dir = shared_path("spec/3d-tiles-1.1-schema")
    assert validate_tileset(tiles_dir / "tileset.json", schema_dir) == []
    assert validate_tileset(tiles_dir / "points" / "tileset.json", schema_dir) == []
    glbs = sorted(tiles_dir.rglob("*.glb"))
    report = validate_glb(glbs)
    assert len(report) == len(glbs) > 3 and all(v["errors"] == 0 and v["warnings"] == 0 for v in report.values())
    tileset = client.get(m["tileset_url"], headers=admin).json()
    assert tileset["asset"]["version"] == "1.1" and tileset["root"]["refine"] == "ADD"
    for p in planes:
        n = np.array(p["normal"])
        assert abs(np.linalg.norm(n) - 1) < 1e-9 and p["inliers"] > 0 and p["area"] > 0
        ring = np.array(p["boundary"])
        assert len(ring) >= 3 and np.abs(ring @ n + p["offset"]).max() < 0.01  # the outline lies on its plane
    detected = [SimpleNamespace(id=p["id"], normal=np.array(p["normal"]), offset=p["offset"], area=p["area"],
                                boundary=np.array(p["boundary"]), holes=[np.array(h) for h in p["holes"]])
                for p in planes]
    score = match_planes(detected, city.truth, m["origin"])
    assert score["recall"] >= 0.95 and score["precision"] >= 0.95, score


def test_planes_of_a_map_in_progress_are_409(tmp_path, admin):
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings
    from tests.conftest import BOOTSTRAP

    rng = np.random.default_rng(2)
    path = tmp_path / "c.npy"
    np.save(path, rng.uniform(0, 20, (2000, 3)))
    with TestClient(create_app(Settings(data_dir=tmp_path / "d", bootstrap_key=BOOTSTRAP, workers=0))) as c:
        with open(path, "rb") as f:
            ids = c.post("/api/maps", headers=admin, files={"file": ("c.npy", f)}).json()
        r = c.get(f"/api/maps/{ids['map_id']}/planes", headers=admin)
        assert r.status_code == 409 and r.json()["error"]["code"] == "map_not_ready"
        with open(path, "rb") as f:
            bad = c.post("/api/maps", headers=admin, files={"file": ("c.npy", f)}, data={"sigma_m": "-1"})
        assert bad.status_code == 400 and bad.json()["error"]["code"] == "invalid_sigma"
