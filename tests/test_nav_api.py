"""Cells, locate, LOD and PVS over HTTP: a small demo city uploaded and built with its navigation stages."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from tests.conftest import BOOTSTRAP, NAV_PARAMS, upload_and_build, wait_job
from workers.democity import CityParams, generate_city
from workers.io.writers import write_point_cloud

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}


@pytest.fixture(scope="module")
def nav_map(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nav")
    city = generate_city(CityParams(seed=5, points=120_000, size_m=(100.0, 80.0)))
    path = tmp / "city.laz"
    write_point_cloud(path, city.xyz, city.rgb)
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=NAV_PARAMS)
    with TestClient(create_app(settings)) as c:
        upload, m = upload_and_build(c, path, ADMIN, name="city", sigma_m="0.03")
        assert upload["stage"] == m["job"]["stage"] and upload["progress"] == 1.0
        yield c, m


def test_build_reports_the_navigation_stages(nav_map):
    c, m = nav_map
    job = m["job"]
    assert job["kind"] == "build_nav" and job["state"] == "succeeded", job
    assert job["stage"] == "content" and job["progress"] == 1.0
    assert m["state"] == "ready" and m["cells"] >= 50
    nav = m["report"]["nav"]
    assert nav["cells"] == m["cells"] and nav["kinds"]["ground"] > 0 and nav["kinds"]["aerial"] > 0
    assert nav["triangles"] >= m["faces"]["fine"] and nav["rays"] > 0
    assert {"cells", "pvs", "lod", "content"} <= set(m["report"]["timings_s"])


def test_cells_list_and_bbox(nav_map):
    c, m = nav_map
    cells = c.get(f"/api/maps/{m['id']}/cells", headers=ADMIN).json()["cells"]
    assert len(cells) == m["cells"] and [x["id"] for x in cells] == list(range(len(cells)))
    by_id = {x["id"]: x for x in cells}
    for x in cells:
        assert x["kind"] in ("ground", "aerial") and all(a < b for a, b in zip(x["min"], x["max"], strict=True))
        assert all(x["id"] in by_id[j]["neighbors"] for j in x["neighbors"])
    assert sum(x["pvs_faces"] > 0 for x in cells) >= 0.95 * len(cells)
    box = [20.0, 10.0, 0.0, 40.0, 30.0, 5.0]
    got = c.get(f"/api/maps/{m['id']}/cells", headers=ADMIN, params={"bbox": ",".join(map(str, box))}).json()["cells"]
    want = [x["id"] for x in cells
            if all(x["min"][i] <= box[i + 3] and x["max"][i] >= box[i] for i in range(3))]
    assert [x["id"] for x in got] == want and 0 < len(want) < len(cells)
    for bad in ("1,2,3", "a,b,c,d,e,f", "5,0,0,1,1,1", "nan,0,0,1,1,1"):
        r = c.get(f"/api/maps/{m['id']}/cells", headers=ADMIN, params={"bbox": bad})
        assert r.status_code == 400 and r.json()["error"]["code"] == "invalid_bbox"


def test_locate(nav_map):
    c, m = nav_map
    cells = c.get(f"/api/maps/{m['id']}/cells", headers=ADMIN).json()["cells"]
    rng = np.random.default_rng(0)
    for x in rng.choice(cells, 25, replace=False):
        p = np.array(x["min"]) + rng.uniform(0.05, 0.95, 3) * (np.array(x["max"]) - np.array(x["min"]))
        r = c.get(f"/api/maps/{m['id']}/cells/locate", headers=ADMIN, params=dict(zip("xyz", p.tolist(), strict=True)))
        assert r.status_code == 200 and r.json() == {"cell_id": x["id"]}
    below = np.array(m["bounds"]["min"]) - 50
    r = c.get(f"/api/maps/{m['id']}/cells/locate", headers=ADMIN, params=dict(zip("xyz", below.tolist(), strict=True)))
    assert r.status_code == 404 and r.json()["error"]["code"] == "no_cell"
    r = c.get(f"/api/maps/{m['id']}/cells/locate", headers=ADMIN, params={"x": 1, "y": 2})
    assert r.status_code in (400, 422) and "error" in r.json()


def test_lod_and_pvs_agree(nav_map):
    from workers.lod import l_max

    c, m = nav_map
    cells = c.get(f"/api/maps/{m['id']}/cells", headers=ADMIN).json()["cells"]
    busiest = max(cells, key=lambda x: x["pvs_faces"])
    lod = c.get(f"/api/maps/{m['id']}/cells/{busiest['id']}/lod", headers=ADMIN).json()
    pvs = c.get(f"/api/maps/{m['id']}/cells/{busiest['id']}/pvs", headers=ADMIN).json()
    assert lod["cell_id"] == busiest["id"] and lod["levels"] == ["fine", "medium", "coarse"]
    assert len(pvs["feature"]) == len(pvs["face"]) == len(pvs["l_max"]) == busiest["pvs_faces"]
    per_feature: dict[int, float] = {}
    for f, v in zip(pvs["feature"], pvs["l_max"], strict=True):
        per_feature[f] = max(per_feature.get(f, 0.0), v)
    assert [x["feature"] for x in lod["features"]] == sorted(per_feature)
    t_fine, t_medium = lod["thresholds"]
    levels = set()
    for x in lod["features"]:
        assert x["l_max"] == pytest.approx(per_feature[x["feature"]], rel=1e-5)
        want = "fine" if x["l_max"] >= t_fine else "medium" if x["l_max"] >= t_medium else "coarse"
        assert x["lod"] == want
        levels.add(x["lod"])
    assert len(levels) >= 2
    # the triangles named by the PVS route are the map's fine faces: their L recomputed from the mesh store
    from workers.pipeline import load_meshes

    settings_dir = None
    for p in c.app.state.navtiles.settings.maps_dir.iterdir():
        if p.name == m["id"]:
            settings_dir = p
    fine = load_meshes(settings_dir)["fine"]
    tri = np.array([fine[f][0][fine[f][1][k]] for f, k in zip(pvs["feature"][:200], pvs["face"][:200], strict=True)])
    want = l_max(tri.astype(np.float64), np.array(busiest["min"]), np.array(busiest["max"]))
    assert np.allclose(want, pvs["l_max"][:200], rtol=1e-4)


def test_cell_errors(nav_map):
    c, m = nav_map
    r = c.get(f"/api/maps/{m['id']}/cells/{m['cells']}/lod", headers=ADMIN)
    assert r.status_code == 404 and r.json()["error"]["code"] == "cell_not_found"
    r = c.get(f"/api/maps/{m['id']}/cells/-1/pvs", headers=ADMIN)
    assert r.status_code == 404
    r = c.get("/api/maps/nope/cells", headers=ADMIN)
    assert r.status_code == 404
    assert c.get(f"/api/maps/{m['id']}/cells").status_code == 401


def test_cells_of_a_map_built_without_them_are_409(tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "c.npy"
    np.save(path, np.column_stack([rng.uniform(0, 30, 5000), rng.uniform(0, 30, 5000), rng.normal(0, 0.02, 5000)]))
    with TestClient(create_app(Settings(data_dir=tmp_path / "d", bootstrap_key=BOOTSTRAP, workers=1,
                                        job_poll_s=0.05, nav=False))) as c:
        with open(path, "rb") as f:
            ids = c.post("/api/maps", headers=ADMIN, files={"file": ("c.npy", f)}, data={"name": "c"}).json()
        assert wait_job(c, ids["job_id"], ADMIN)["state"] == "succeeded"
        m = c.get(f"/api/maps/{ids['map_id']}", headers=ADMIN).json()
        assert m["cells"] is None and m["job"]["kind"] == "build_map"
        r = c.get(f"/api/maps/{ids['map_id']}/cells", headers=ADMIN)
        assert r.status_code == 409 and r.json()["error"]["code"] == "cells_not_built"
