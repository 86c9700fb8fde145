"""Map versions on the server side (docs/updates.md, "API, tiles and the viewer"): the map answer, the
switch, ``?since=`` cell GLBs, ETags, the change report and its GeoJSON, POST updates' refusals and
stream plans that start from an earlier version.

The versions are real: the fixture builds a small part of the demo city (:func:`small_city`), makes
``versions/2`` by hard-linking version 1, then drops one feature (planes.json, meshes.npz, nav/lod.npz),
moves another feature's mesh by 1 m, re-encodes the cell content with tiles/cells.py (same centre) and
writes the update.json of that change; ``versions/3`` moves the same feature by another 0.5 m.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import open_database
from server.settings import Settings
from server.updates import record_version, switch_link
from tests.conftest import BOOTSTRAP, FAST_NAV_PARAMS, assert_error, make_key, wait_job, wait_nav
from tiles.cells import LEVELS, SetEncoder, covers, load_cell_content, write_cell_content
from tiles.glb import read_glb
from tiles.layout import CONTENT_DIR, UPDATE_FILE, VERSIONS_DIR, MapLayout, version_dir
from tiles.meshes import decode_meshes
from workers.celltiles import content_sets, load_cell_sets
from workers.pipeline import load_meshes

pytestmark = pytest.mark.slow
H = {"Authorization": f"Bearer {BOOTSTRAP}"}
SHIFT = np.array([1.0, 0.0, 0.0])


def _link_tree(src: Path, dst: Path) -> None:
    """``dst`` as a copy of the map directory ``src`` made of hard links (symbolic links recreated as they
    are: they are relative, so they resolve inside ``dst``), without its versions."""
    for root, dirs, files in os.walk(src):
        rel = Path(root).relative_to(src)
        if rel == Path("."):
            dirs[:] = [d for d in dirs if d not in (VERSIONS_DIR, "updates")]
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for name in files:
            if rel == Path(".") and name == UPDATE_FILE:
                continue  # the base's own report
            s, d = Path(root) / name, dst / rel / name
            if s.is_symlink():
                d.symlink_to(os.readlink(s))
            else:
                os.link(s, d)
        for name in list(dirs):
            if (Path(root) / name).is_symlink():
                (dst / rel / name).symlink_to(os.readlink(Path(root) / name))
                dirs.remove(name)


def _save_meshes(meshes: dict, path: Path) -> None:
    """``meshes`` ({lod: {feature: (v, f)}}) as workers.pipeline.save_meshes lays them out, at ``path``
    (a new file: the hard link to the base's is removed first)."""
    arrays = {}
    for lod in LEVELS:
        ms = sorted(meshes[lod].items())
        arrays[f"{lod}_feature"] = np.array([f for f, _ in ms], np.int32)
        arrays[f"{lod}_voff"] = np.concatenate([[0], np.cumsum([len(v) for _, (v, _f) in ms])]).astype(np.int64)
        arrays[f"{lod}_foff"] = np.concatenate([[0], np.cumsum([len(f) for _, (_v, f) in ms])]).astype(np.int64)
        arrays[f"{lod}_vertices"] = np.concatenate([v for _, (v, _f) in ms]).astype(np.float32)
        arrays[f"{lod}_faces"] = np.concatenate([f for _, (_v, f) in ms]).astype(np.int32)
    path.unlink()
    np.savez(path, **arrays)


def _make_version(map_dir: Path, base: int, version: int, drop: int | None, move: int, shift: np.ndarray) -> dict:
    """Version ``version`` of the map from ``base``: feature ``drop`` removed, feature ``move`` moved by
    ``shift``; returns its change report (also written as its update.json)."""
    src, dst = version_dir(map_dir, base), version_dir(map_dir, version)
    partial = dst.with_name(dst.name + ".partial")
    _link_tree(src, partial)
    lay = MapLayout(partial)
    doc = json.loads(lay.planes_file.read_text())
    before_ids = [p["id"] for p in doc["planes"]]
    planes = []
    for p in doc["planes"]:
        if p["id"] == drop:
            continue
        if p["id"] == move:
            p = {**p, "boundary": (np.asarray(p["boundary"]) + shift).tolist(),
                 "offset": float(p["offset"] - np.dot(p["normal"], shift))}
        planes.append(p)
    lay.planes_file.unlink()
    lay.planes_file.write_text(json.dumps({**doc, "planes": planes}))
    meshes = load_meshes(src)
    meshes = {lod: {f: ((v + shift.astype(np.float32)) if f == move else v, fc) for f, (v, fc) in m.items() if f != drop}
              for lod, m in meshes.items()}
    _save_meshes(meshes, lay.meshes_file)
    with np.load(lay.nav_lod) as z:
        lod = {k: z[k] for k in z.files}
    off, feat = lod["offsets"], lod["feature"]
    keep = feat != drop
    counts = np.array([keep[off[c]:off[c + 1]].sum() for c in range(len(off) - 1)])
    new = {"offsets": np.concatenate([[0], np.cumsum(counts)]).astype(off.dtype),
           **{k: v[keep] for k, v in lod.items() if k != "offsets"}}
    lay.nav_lod.unlink()
    np.savez(lay.nav_lod, **new)
    old_index = load_cell_content(MapLayout(src).content)
    encoder = SetEncoder(meshes, center=np.asarray(old_index.center), quantize=old_index.quantized)
    cells = json.loads(lay.nav_cells.read_text())["cells"]
    write_cell_content(lay.content, encoder, content_sets(load_cell_sets(partial), encoder),
                       [c["neighbors"] for c in cells])
    new_index = load_cell_content(lay.content)
    changed = [c for c, (a, b) in enumerate(zip(old_index.cells, new_index.cells, strict=True)) if a.file != b.file]
    features = []
    for fid in sorted(before_ids):
        if fid == drop:
            features.append({"id": fid, "change": "removed"})
        elif fid == move:
            features.append({"id": fid, "change": "moved", "moved_m": float(np.linalg.norm(shift))})
        else:
            features.append({"id": fid, "change": "kept"})
    totals = {k: sum(f["change"] == k for f in features) for k in ("kept", "moved", "reshaped", "removed", "new")}
    report = {"from": base, "to": version, "transform": np.eye(4).tolist(),
              "registration": {"residual_m": 0.0, "planes_matched": len(planes), "points_used": 0},
              "features": features, "cells_changed": changed,
              "cells": {"total": len(cells), "changed": len(changed), "added": 0, "removed": 0},
              "totals": totals, "free_space": {"gained_m3": 0.0, "lost_m3": 0.0}, "timings_s": {"content": 0.1}}
    (partial / UPDATE_FILE).write_text(json.dumps(report))
    partial.parent.mkdir(exist_ok=True)
    partial.rename(dst)
    return report


def _switch(settings: Settings, map_id: str, base: int, version: int, report: dict) -> None:
    """What the update job does once the version's directory is complete: record it, switch, link."""
    db = open_database(settings)
    with db.transaction() as conn:
        record_version(conn, map_id, base, version, None, report, None, None)
    switch_link(settings.maps_dir / map_id, version)


#: the navigation parameters of the small city: conftest's fast ones with 2 m voxels and 16 m aerial cells
SMALL_NAV = {"cells": {**FAST_NAV_PARAMS["cells"], "voxel_m": 2.0, "max_aerial_cell_m": [16.0, 16.0, 16.0]},
             "pvs": FAST_NAV_PARAMS["pvs"]}


@pytest.fixture(scope="module")
def small_city(tmp_path_factory) -> tuple[Path, str]:
    """A data directory with one built map: the middle 50 m x 40 m of the seeded demo city (about 40,000
    points), with navigation cells and cell tiles (about 200 cells)."""
    from workers.democity import CityParams, generate_city
    from workers.io.writers import write_point_cloud

    tmp = tmp_path_factory.mktemp("small-city")
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=SMALL_NAV)
    city = generate_city(CityParams(seed=5, points=100_000, size_m=(100.0, 80.0)))
    mid = (city.xyz.min(axis=0) + city.xyz.max(axis=0)) / 2
    keep = (np.abs(city.xyz[:, 0] - mid[0]) < 25) & (np.abs(city.xyz[:, 1] - mid[1]) < 20)
    cloud = tmp / "city.laz"
    write_point_cloud(cloud, city.xyz[keep], city.rgb[keep])
    with TestClient(create_app(settings)) as c:
        r = c.post("/api/maps", headers=H, files={"file": (cloud.name, cloud.read_bytes())}, data={"name": "small"})
        assert r.status_code == 202, r.text
        m = wait_nav(c, r.json()["map_id"], H, timeout=600)
        assert m["state"] == "ready" and m["job"]["state"] == "succeeded", m
    return settings.data_dir, m["id"]


@pytest.fixture(scope="module")
def world(tmp_path_factory, small_city):
    data_dir, map_id = small_city
    tmp = tmp_path_factory.mktemp("versions")
    shutil.copytree(data_dir, tmp / "data")
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=0, job_poll_s=0.05)
    map_dir = settings.maps_dir / map_id
    content = load_cell_content(MapLayout(map_dir).content)
    sets = load_cell_sets(map_dir)
    # the dropped and the moved features: the two planes seen from the fewest cells together
    seen: dict[int, set[int]] = {}
    for cell, (f, _lev) in enumerate(sets):
        for x in f.tolist():
            if x >= 0:
                seen.setdefault(x, set()).add(cell)
    drop, move = min(((a, b) for a in seen for b in seen if a < b), key=lambda p: (len(seen[p[0]] | seen[p[1]]), p))
    assert len(seen[drop] | seen[move]) < len(sets), "some cells see neither"
    t0 = time.perf_counter()
    report2 = _make_version(map_dir, 1, 2, drop, move, SHIFT)
    made_s = time.perf_counter() - t0
    with TestClient(create_app(settings)) as c:
        # version 1's ETags and bytes of every cell, before anything switches
        v1 = {}
        for cell in range(len(content.cells)):
            r = c.get(f"/tiles/{map_id}/cells/{cell}.glb", headers={**H, "Accept-Encoding": "gzip"})
            assert r.status_code == 200 and r.headers["content-encoding"] == "gzip"
            v1[cell] = (r.headers["etag"], r.content, int(r.headers["content-length"]))  # decoded GLB, gzip size
        yield {"c": c, "settings": settings, "map_id": map_id, "map_dir": map_dir, "drop": drop, "move": move,
               "report2": report2, "v1": v1, "made_s": made_s, "cells": len(content.cells)}


@pytest.fixture(scope="module")
def switched(world):
    """The map switched to version 2 (the tests after it see version 2)."""
    _switch(world["settings"], world["map_id"], 1, 2, world["report2"])
    return world


def test_the_previous_version_serves_until_the_switch(world):
    c, map_id = world["c"], world["map_id"]
    m = c.get(f"/api/maps/{map_id}", headers=H).json()
    assert m["version"] == 1 and [v["version"] for v in m["versions"]] == [1]
    assert (world["map_dir"] / VERSIONS_DIR / "2" / UPDATE_FILE).is_file()  # complete, not switched to
    ids = {p["id"] for p in c.get(f"/api/maps/{map_id}/planes", headers=H).json()["planes"]}
    assert world["drop"] in ids
    assert_error(c.get(f"/api/maps/{map_id}/changes", headers=H), 404, "no_updates")


def test_the_switch_serves_version_2_and_the_map_answer_lists_both(switched):
    c, map_id, map_dir = switched["c"], switched["map_id"], switched["map_dir"]
    m = c.get(f"/api/maps/{map_id}", headers=H).json()
    assert m["version"] == 2
    assert [(v["version"], v["base"]) for v in m["versions"]] == [(1, None), (2, 1)]
    assert m["versions"][1]["totals"] == switched["report2"]["totals"]
    assert m["versions"][1]["cells_changed"] == len(switched["report2"]["cells_changed"])
    listed = c.get("/api/maps", headers=H).json()["maps"][0]
    assert listed["version"] == 2 and len(listed["versions"]) == 2
    ids = {p["id"] for p in c.get(f"/api/maps/{map_id}/planes", headers=H).json()["planes"]}
    assert switched["drop"] not in ids and switched["move"] in ids
    v2 = load_cell_content(MapLayout(version_dir(map_dir, 2)).content)
    changed = set(switched["report2"]["cells_changed"])
    assert changed, "the change is seen from some cells"
    for cell in sorted(changed)[:5]:
        r = c.get(f"/tiles/{map_id}/cells/{cell}.glb", headers={**H, "Accept-Encoding": "gzip"})
        assert r.status_code == 200 and r.content == v2.read(v2.cells[cell])
        assert r.content != switched["v1"][cell][1]
        feats = {int(e["feature"]) for e, _v, _f in decode_meshes(r.content)}
        assert switched["drop"] not in feats
    # unchanged cells keep their bytes: the version 1 ETag is still current (304)
    unchanged = [cell for cell in range(switched["cells"]) if cell not in changed]
    assert unchanged
    for cell in unchanged:
        etag, body, _n = switched["v1"][cell]
        assert v2.read(v2.cells[cell]) == body
        r = c.get(f"/tiles/{map_id}/cells/{cell}.glb", headers={**H, "Accept-Encoding": "gzip", "If-None-Match": etag})
        assert r.status_code == 304, cell
    for cell in sorted(changed)[:5]:
        r = c.get(f"/tiles/{map_id}/cells/{cell}.glb",
                  headers={**H, "Accept-Encoding": "gzip", "If-None-Match": switched["v1"][cell][0]})
        assert r.status_code == 200
    link = map_dir / "current"
    assert link.is_symlink() and os.readlink(link) == "versions/2" and (link / CONTENT_DIR).is_dir()


def _since(c, map_id: str, cell: int, since: int, **headers):
    return c.get(f"/tiles/{map_id}/cells/{cell}.glb?since={since}", headers={**H, **headers})


def test_since_names_the_dropped_feature_and_carries_the_moved_one(switched):
    c, map_id, map_dir = switched["c"], switched["map_id"], switched["map_dir"]
    drop, move = switched["drop"], switched["move"]
    v1_sets = content_sets(load_cell_sets(map_dir), SetEncoder(load_meshes(map_dir)))
    v2_dir = version_dir(map_dir, 2)
    enc2 = SetEncoder(load_meshes(v2_dir))
    v2_sets = content_sets(load_cell_sets(v2_dir), enc2)
    m1, m2 = load_meshes(map_dir), load_meshes(v2_dir)
    sent_bytes = full_bytes = 0
    checked = 0
    for cell in range(switched["cells"]):
        r = _since(c, map_id, cell, 1, **{"Accept-Encoding": "gzip"})
        assert r.status_code == 200 and r.headers["content-encoding"] == "gzip"
        sent_bytes += int(r.headers["content-length"])
        full_bytes += int(c.get(f"/tiles/{map_id}/cells/{cell}.glb",
                                headers={**H, "Accept-Encoding": "gzip"}).headers["content-length"])
        data = r.content
        doc, _bin = read_glb(data)
        assert doc["extras"]["since"] == 1 and doc["extras"]["version"] == 2
        removed = doc["extras"]["removed"]
        held = {int(f) for f in v1_sets[cell][0]}
        want = {int(f) for f in v2_sets[cell][0]}
        decoded = {(int(e["feature"]), e["lod"]): v for e, v, _f in decode_meshes(data)}
        sent = {f for f, _l in decoded}
        assert removed == sorted(held & {drop, move}), (cell, removed)
        assert drop not in sent
        assert (move in sent) == (move in want)  # stale when held, new to the cell otherwise
        if move in held and move in want:
            lod = next(lv for f, lv in decoded if f == move)
            assert np.allclose(decoded[(move, lod)], m1[lod][move][0] + SHIFT, atol=5e-4)
            assert np.allclose(decoded[(move, lod)], m2[lod][move][0], atol=5e-4)
            checked += 1
        # what the client keeps (held minus removed) and what it received covers the cell's set now
        kept_f = np.array([f for f in v1_sets[cell][0] if int(f) not in removed], np.int64)
        kept_l = np.array([lv for f, lv in zip(*v1_sets[cell], strict=True) if int(f) not in removed], np.uint8)
        got_f = np.array([f for f, _l in decoded], np.int64)
        got_l = np.array([LEVELS.index(lv) for _f, lv in decoded], np.uint8)
        assert covers((np.r_[kept_f, got_f], np.r_[kept_l, got_l]), v2_sets[cell])
        if cell not in switched["report2"]["cells_changed"] and not (held & {drop, move}):
            assert not decoded and removed == []
    assert checked > 0
    switched["since_bytes"] = (sent_bytes, full_bytes)
    print(f"\nsince=1 over {switched['cells']} cells: {sent_bytes} B gzip vs refetching every cell "
          f"{full_bytes} B ({100 * sent_bytes / full_bytes:.1f} %); version made in {switched['made_s']:.2f} s")
    assert sent_bytes < full_bytes / 2


def test_since_etags_and_refusals(switched):
    c, map_id = switched["c"], switched["map_id"]
    cell = switched["report2"]["cells_changed"][0]
    r = _since(c, map_id, cell, 1, **{"Accept-Encoding": "gzip"})
    etag = r.headers["etag"]
    assert etag.startswith('"since-1-2-') and etag.endswith('.gz"')
    assert _since(c, map_id, cell, 1, **{"Accept-Encoding": "gzip", "If-None-Match": etag}).status_code == 304
    plain = c.get(f"/tiles/{map_id}/cells/{cell}.glb", headers={**H, "Accept-Encoding": "gzip"})
    assert plain.headers["etag"] != etag  # per (version, content): not the cell's own
    same = _since(c, map_id, cell, 2, **{"Accept-Encoding": "gzip"})  # the current version: nothing to send
    doc, _ = read_glb(same.content)
    assert doc["extras"]["removed"] == [] and not doc.get("nodes")
    assert_error(_since(c, map_id, cell, 9), 404, "version_not_found")
    assert_error(_since(c, map_id, 10**6, 1), 404, "cell_not_found")
    assert _since(c, map_id, cell, 0).status_code == 422


def test_change_report_and_its_geojson(switched):
    c, map_id = switched["c"], switched["map_id"]
    drop, move = switched["drop"], switched["move"]
    r = c.get(f"/api/maps/{map_id}/changes", headers=H)
    assert r.status_code == 200, r.text
    rep = r.json()
    assert rep["from"] == 1 and rep["to"] == 2 and rep["cells_changed"] == switched["report2"]["cells_changed"]
    assert np.allclose(rep["transform"], np.eye(4))
    changes = {f["id"]: f for f in rep["features"]}
    assert changes[drop]["change"] == "removed" and changes[move] == {"id": move, "change": "moved", "moved_m": 1.0}
    assert {k for k, f in changes.items() if f["change"] != "kept"} == {drop, move}
    assert rep["steps"] == [{"from": 1, "to": 2, "transform": rep["transform"],
                             "registration": switched["report2"]["registration"]}]
    for url in (f"/api/maps/{map_id}/changes.geojson", f"/api/maps/{map_id}/changes?format=geojson"):
        g = c.get(url, headers=H)
        assert g.status_code == 200 and g.headers["content-type"].startswith("application/geo+json")
        doc = g.json()
        assert doc["type"] == "FeatureCollection" and doc["frame"] == "map_local"
        assert {f["id"] for f in doc["features"]} == {drop, move}
        planes1 = {p["id"]: p for p in json.loads(MapLayout(switched["map_dir"]).planes_file.read_text())["planes"]}
        for f in doc["features"]:
            assert f["type"] == "Feature" and f["properties"]["id"] == f["id"]
            ring = np.asarray(f["geometry"]["coordinates"][0])
            assert f["geometry"]["type"] == "Polygon" and ring.shape[1] == 2 and len(ring) >= 4
            assert np.array_equal(ring[0], ring[-1])
            x, y = ring[:-1, 0], ring[:-1, 1]
            assert 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) > 0  # counter-clockwise
            b = np.asarray(planes1[f["id"]]["boundary"])[:, :2] + (SHIFT[:2] if f["id"] == move else 0)
            lo, hi = ring.min(axis=0), ring.max(axis=0)
            assert (b.min(axis=0) >= lo - 0.26).all() and (b.max(axis=0) <= hi + 0.26).all()
    every = c.get(f"/api/maps/{map_id}/changes.geojson?all=true", headers=H).json()
    assert len(every["features"]) == len(rep["features"])
    assert_error(c.get(f"/api/maps/{map_id}/changes?to=5", headers=H), 404, "version_not_found")
    assert_error(c.get(f"/api/maps/{map_id}/changes?from=2&to=2", headers=H), 422, "invalid_version_range")
    assert_error(c.get(f"/api/maps/{map_id}/changes?from=1&to=1", headers=H), 422, "invalid_version_range")


def test_a_span_of_updates_is_composed(switched):
    c, map_id, map_dir = switched["c"], switched["map_id"], switched["map_dir"]
    move = switched["move"]
    report3 = _make_version(map_dir, 2, 3, None, move, np.array([0.0, 0.5, 0.0]))
    _switch(switched["settings"], map_id, 2, 3, report3)
    rep = c.get(f"/api/maps/{map_id}/changes?from=1&to=3", headers=H).json()
    changes = {f["id"]: f for f in rep["features"]}
    assert changes[switched["drop"]]["change"] == "removed"
    assert changes[move] == {"id": move, "change": "moved", "moved_m": 1.5}
    assert [(s["from"], s["to"]) for s in rep["steps"]] == [(1, 2), (2, 3)]
    v1 = load_cell_content(MapLayout(map_dir).content)
    v3 = load_cell_content(MapLayout(version_dir(map_dir, 3)).content)
    assert rep["cells_changed"] == [i for i, (a, b) in enumerate(zip(v1.cells, v3.cells, strict=True)) if a.file != b.file]
    assert set(rep["cells_changed"]) >= set(switched["report2"]["cells_changed"]) - set()  # 1→2 changes stay
    assert rep["totals"]["removed"] == 1 and rep["totals"]["moved"] == 1
    default = c.get(f"/api/maps/{map_id}/changes", headers=H).json()
    assert (default["from"], default["to"]) == (2, 3)
    # a client on version 1 moves to 3 in one download per cell: the moved feature at its newest place
    cell = rep["cells_changed"][0]
    data = _since(c, map_id, cell, 1, **{"Accept-Encoding": "gzip"}).content
    assert read_glb(data)[0]["extras"]["version"] == 3
    m3 = load_meshes(version_dir(map_dir, 3))
    for e, v, _f in decode_meshes(data):
        if int(e["feature"]) == move:
            assert np.allclose(v, m3[e["lod"]][move][0], atol=5e-4)
    # the stream plan of a flight whose client holds version 1 along its path
    cells = json.loads(MapLayout(version_dir(map_dir, 3)).nav_cells.read_text())["cells"]
    lo, hi = np.array([cc["min"] for cc in cells]), np.array([cc["max"] for cc in cells])
    aerial = [i for i, cc in enumerate(cells) if cc["kind"] == "aerial"]
    a, b = (lo[aerial[0]] + hi[aerial[0]]) / 2, (lo[aerial[-1]] + hi[aerial[-1]]) / 2
    plan = c.post(f"/api/maps/{map_id}/stream-plan", headers=H,
                  json={"path": [a.tolist(), b.tolist()], "since_version": 1}).json()
    assert plan["since_version"] == 1 and plan["fresh_total_bytes"] > plan["total_bytes"] > 0, plan
    assert all(t["kind"] == "since" for t in plan["transitions"])
    assert plan["initial_url"].endswith(f"/cells/{plan['cells'][0]}.glb?since=1")
    got = _since(c, map_id, plan["cells"][0], 1, **{"Accept-Encoding": "gzip"})
    assert int(got.headers["content-length"]) == plan["initial_bytes"]
    print(f"\nstream plan from version 1: {plan['total_bytes']} B against {plan['fresh_total_bytes']} B fresh")
    bad = c.post(f"/api/maps/{map_id}/stream-plan", headers=H, json={"path": [a.tolist(), b.tolist()],
                                                                     "since_version": 7})
    assert_error(bad, 404, "version_not_found")


def _post(c, map_id, content: bytes | None, name="scan.xyz", headers=H, **data):
    files = {"file": (name, content)} if content is not None else None
    return c.post(f"/api/maps/{map_id}/updates", headers=headers, files=files, data=data or None)


def test_post_updates_refusals_and_a_queued_update(world, tmp_path):
    c, map_id, settings = world["c"], world["map_id"], world["settings"]
    rng = np.random.default_rng(3)
    pts = rng.uniform([-20, -20, 0], [20, 20, 10], (500, 3))
    xyz = "\n".join(f"{x:.3f} {y:.3f} {z:.3f}" for x, y, z in pts).encode()
    assert_error(_post(c, map_id, xyz, headers={}), 401, "missing_key")
    assert_error(_post(c, map_id, xyz, headers=make_key(settings, "operator")), 403, "forbidden")
    assert_error(_post(c, "map_0000000000000000", xyz), 404, "map_not_found")
    assert_error(_post(c, map_id, None, units="m"), 400, "missing_file")
    assert_error(_post(c, map_id, xyz, units="furlong"), 400, "unknown_units")
    assert_error(_post(c, map_id, xyz, crs="EPSG:999999"), 400, "unknown_crs")
    assert_error(_post(c, map_id, xyz, crs="EPSG:28992"), 422, "map_not_georeferenced")
    assert_error(_post(c, map_id, b"1 2 3\n4 5 6\n"), 400, "too_few_points")
    updates = settings.maps_dir / map_id / "updates"
    assert not updates.exists() or not any(updates.iterdir()), "a refused scan leaves nothing"
    r = _post(c, map_id, xyz)
    assert r.status_code == 202, r.text
    body = r.json()
    m = c.get(f"/api/maps/{map_id}", headers=H).json()
    assert set(body) == {"job_id", "version"} and body["version"] == max(v["version"] for v in m["versions"]) + 1
    job = c.get(f"/api/jobs/{body['job_id']}", headers=H).json()
    assert job["kind"] == "update_map" and job["state"] == "queued"
    staged = updates / body["job_id"] / "cloud" / "xyz.npy"
    origin = np.array(m["origin"])
    assert np.allclose(np.load(staged), pts - origin, atol=1e-3)  # in the map-local frame
    assert_error(_post(c, map_id, xyz), 409, "map_busy")
    db = open_database(settings)
    with db.transaction() as conn:  # end the queued job (no worker runs in this module)
        conn.execute("DELETE FROM jobs WHERE id = ?", (body["job_id"],))
    shutil.rmtree(updates / body["job_id"])


def test_an_update_job_builds_records_and_switches(small_city, tmp_path):
    """POST updates with a worker: the scan (the map's own points of a 20 m square, in the map's input
    frame) is registered, compared and built into version 2 by workers.mapupdate; the job succeeds, the
    map switches, nothing half-written stays and the staged scan is gone."""
    data_dir, map_id = small_city
    shutil.copytree(data_dir, tmp_path / "data")
    settings = Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05,
                        nav_processes=1)
    map_dir = settings.maps_dir / map_id
    local = np.load(map_dir / "cloud" / "xyz.npy")
    with TestClient(create_app(settings)) as c:
        m = c.get(f"/api/maps/{map_id}", headers=H).json()
        inside = (np.abs(local[:, 0]) < 10) & (np.abs(local[:, 1]) < 10)
        pts = local[inside].astype(np.float64) + np.asarray(m["origin"])
        scan = tmp_path / "scan.npy"
        np.save(scan, pts)
        r = c.post(f"/api/maps/{map_id}/updates", headers=H, files={"file": ("scan.npy", scan.read_bytes())})
        assert r.status_code == 202, r.text
        body = r.json()
        assert body["version"] == 2
        job = wait_job(c, body["job_id"], H, timeout=600)
        assert job["state"] == "succeeded", job
        m = c.get(f"/api/maps/{map_id}", headers=H).json()
        assert m["version"] == 2 and [v["version"] for v in m["versions"]] == [1, 2]
        rep = c.get(f"/api/maps/{map_id}/changes", headers=H).json()
        assert (rep["from"], rep["to"]) == (1, 2) and len(rep["transform"]) == 4
        assert not list((map_dir / VERSIONS_DIR).glob("*.partial"))
        assert not (map_dir / "updates" / body["job_id"]).exists()
        assert os.readlink(map_dir / "current") == "versions/2"
        r = c.get(f"/tiles/{map_id}/cells/0.glb?since=1", headers=H)
        assert r.status_code == 200 and read_glb(r.content)[0]["extras"]["version"] == 2


def test_the_demo_updater_queues_one_update_once_the_map_and_its_cells_are_built(small_city, tmp_path):
    """``navtiles serve --demo``'s updater (server/demo.py): due once the map is ready and its build_nav job
    succeeded with nothing else writing the map; queues one update (a re-survey of the demo village after
    its four edits, staged in the map-local frame) and is never due again."""
    from server.db import open_database
    from server.demo import demo_update_due, queue_demo_update

    data_dir, map_id = small_city
    shutil.copytree(data_dir, tmp_path / "data")
    settings = Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=0, demo_points=100_000)
    db = open_database(settings)
    db.migrate()
    assert demo_update_due(db, "map_0000000000000000") is None
    with db.transaction() as conn:
        nav = conn.execute("SELECT id FROM jobs WHERE map_id = ? AND kind = 'build_nav'", (map_id,)).fetchone()["id"]
        conn.execute("UPDATE jobs SET state = 'running' WHERE id = ?", (nav,))
    assert demo_update_due(db, map_id) is False  # its cells are still being built
    with db.transaction() as conn:
        conn.execute("UPDATE jobs SET state = 'succeeded' WHERE id = ?", (nav,))
    assert demo_update_due(db, map_id) is True
    job_id = queue_demo_update(settings, db, map_id)
    with db.connect() as conn:
        job = conn.execute("SELECT kind, state, map_id FROM jobs WHERE id = ?", (job_id,)).fetchone()
        upd = conn.execute("SELECT base, version, points FROM map_updates WHERE job_id = ?", (job_id,)).fetchone()
    assert (job["kind"], job["state"], job["map_id"]) == ("update_map", "queued", map_id)
    assert (upd["base"], upd["version"]) == (1, 2) and 90_000 < upd["points"] <= 100_000
    staged = np.load(settings.maps_dir / map_id / "updates" / job_id / "cloud" / "xyz.npy")
    assert len(staged) == upd["points"] and np.abs(staged).max() < 200  # map-local metres, not UTM
    assert demo_update_due(db, map_id) is None


def test_an_updates_progress_follows_its_stages_weights():
    """The job's progress through an update: 0 → 1 over the stages in their order, each stage's share
    its weight (the PVS the largest), monotone even when a stage reports a smaller fraction again."""
    from workers.mapupdate.progress import STAGE_WEIGHTS, UPDATE_STAGES, update_progress

    overall = update_progress()
    assert abs(sum(STAGE_WEIGHTS.values()) - 1.0) < 1e-9 and max(STAGE_WEIGHTS, key=STAGE_WEIGHTS.get) == "pvs"
    seen = [overall(s, f) for s in UPDATE_STAGES for f in (0.0, 0.5, 1.0)]
    assert seen == sorted(seen) and seen[0] == 0.0 and seen[-1] == 1.0
    pvs_start = sum(STAGE_WEIGHTS[s] for s in UPDATE_STAGES[:UPDATE_STAGES.index("pvs")])
    fresh = update_progress()
    assert fresh("pvs", 0.5) == pvs_start + STAGE_WEIGHTS["pvs"] / 2
    assert fresh("pvs", 0.1) == pvs_start + STAGE_WEIGHTS["pvs"] / 2  # never backwards
    assert fresh("unknown", 1.0) == pvs_start + STAGE_WEIGHTS["pvs"] / 2
