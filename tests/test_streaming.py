"""Cell and delta GLBs of a real (small) map: the content stage, the tile routes, stream plans and
the streaming report. One cropped demo city is uploaded and built with cheap navigation parameters."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from tests.conftest import BOOTSTRAP, make_key, upload_and_build
from tiles.cells import (
    LEVELS,
    SetEncoder,
    content_name,
    covers,
    delta_set,
    load_cell_content,
    missing_set,
    upgrade_set,
)
from tiles.compress import ENCODERS, gzip_bytes
from tiles.meshes import decode_meshes
from tiles.validate import validate_glb
from workers.celltiles import content_dir, force_level, load_cell_sets
from workers.democity import CityParams, generate_city
from workers.io.writers import write_point_cloud
from workers.navmap import load_nav
from workers.pipeline import load_meshes

ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}
#: cheap navigation parameters: a few hundred cells, seconds of PVS
NAV_PARAMS = {"cells": {"voxel_m": 1.0, "clearance_m": 1.0, "max_aerial_cell_m": [12.0, 12.0, 12.0]},
              "pvs": {"uniform_rays": 512, "initial_rays": 1, "adaptive_rays": 1, "adaptive_rounds": 1,
                      "coherence_passes": 1, "sample_edge_m": 8.0}}
CACHE_CONTROL = "private, max-age=0, must-revalidate"


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    """(client, map, map_dir): a 50 m x 44 m cut of a seeded demo city around its main street."""
    tmp = tmp_path_factory.mktemp("stream")
    full = generate_city(CityParams(seed=5, points=120_000, size_m=(100.0, 80.0)))
    rel = full.xyz - full.xyz.min(axis=0)
    keep = (np.abs(rel[:, 0] - 50.0) < 25.0) & (np.abs(rel[:, 1] - 40.0) < 22.0)
    path = tmp / "city.laz"
    write_point_cloud(path, full.xyz[keep], full.rgb[keep])
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=NAV_PARAMS)
    with TestClient(create_app(settings)) as c:
        _, m = upload_and_build(c, path, ADMIN, name="cut", sigma_m="0.03")
        assert m["job"]["state"] == "succeeded", m["job"]
        yield c, m, settings.maps_dir / m["id"]


@pytest.fixture(scope="module")
def store(city):
    """The map's nav, mesh store, cell sets and content index, read from its directory."""
    _c, _m, map_dir = city
    return {"nav": load_nav(map_dir), "meshes": load_meshes(map_dir), "sets": load_cell_sets(map_dir),
            "index": load_cell_content(content_dir(map_dir))}


def _decode(data: bytes) -> dict[tuple[int, str], tuple[np.ndarray, np.ndarray]]:
    out = {}
    for extras, v, f in decode_meshes(data):
        key = (int(extras["feature"]), extras["lod"])
        assert set(extras) == {"feature", "lod"} and key not in out
        out[key] = (v, f)
    return out


def test_content_stage_is_reported(city, store):
    _c, m, map_dir = city
    job = m["job"]
    assert job["stage"] == "content" and job["progress"] == 1.0
    content = m["report"]["nav"]["content"]
    nav, index = store["nav"], store["index"]
    assert content["cells"] == m["cells"] == len(nav.cells) == len(index.cells) >= 50
    assert content["deltas"] == sum(len(c.neighbors) for c in nav.cells) == len(index.deltas)
    stored = list((map_dir / "navtiles" / "content").iterdir())
    assert all(p.name.endswith(".glb.gz") for p in stored)  # only the gzip coding is stored
    assert content["files"] == len(stored)
    assert content["gzip_bytes"] == sum(p.stat().st_size for p in stored)
    assert content["empty_deltas"] == sum(e.features == 0 for e in index.deltas.values())
    assert "content" in m["report"]["timings_s"]
    assert not (map_dir / "navtiles.partial").exists()


def _assert_decodes_to(v: np.ndarray, want: np.ndarray, quantized: bool, what) -> None:
    """Decoded vertices equal the store's: to float32 rounding, or, quantized (the default), within half
    a step of the mesh's own 16-bit grid (its box from the corner floored to 1 mm, over 65535, at most
    1 % more)."""
    w = np.asarray(want, np.float64)
    tol = 2e-5 + (0.5 * 1.01 * ((w.max(axis=0) - w.min(axis=0)).max() + 1e-3) / 65535 if quantized else 0.0)
    assert np.abs(v - w).max() <= tol, (what, np.abs(v - w).max(), tol)


def _content_set(nav, meshes, cell: int) -> set[tuple[int, str]]:
    """The cell's NavMap.lod set with each level replaced by the finest level of the feature whose mesh
    in the store is identical (what the cell GLB sends)."""
    f, _l, lev = nav.lod(cell)
    out = set()
    for a, b in zip(f.tolist(), lev.tolist(), strict=True):
        v, faces = meshes[LEVELS[b]][a]
        k = next(k for k in range(b + 1) if np.array_equal(meshes[LEVELS[k]][a][0], v)
                 and np.array_equal(meshes[LEVELS[k]][a][1], faces))
        out.add((a, LEVELS[k]))
    return out


def test_every_delta_completes_its_target_and_decodes_to_the_store(store):
    """For every ordered neighbour pair: cell(from) ∪ delta(from → to) ⊇ cell(to) as (feature, lod) items,
    the delta holds exactly what from lacks, each cell GLB holds exactly its NavMap.lod set (each level
    taken as the finest with an identical mesh), and every mesh decoded from the GLBs equals the mesh
    store's."""
    nav, meshes, index = store["nav"], store["meshes"], store["index"]
    assert index.quantized  # NavParams.content.quantize defaults to True
    decoded: dict[str, dict] = {}

    def items(entry) -> dict:
        if entry.file not in decoded:
            data = index.read(entry)
            assert len(data) == entry.bytes
            got = _decode(data)
            for (f, lod), (v, faces) in got.items():
                want_v, want_f = meshes[lod][f]
                assert np.array_equal(faces, want_f), (f, lod)
                _assert_decodes_to(v, want_v, index.quantized, (f, lod))
            assert len(got) == entry.features
            decoded[entry.file] = got
        return decoded[entry.file]

    want = []
    relabelled = 0
    for c in nav.cells:
        f, _l, lev = nav.lod(c.id)
        literal = {(int(a), LEVELS[int(b)]) for a, b in zip(f, lev, strict=True)}
        want.append(_content_set(nav, meshes, c.id))
        assert set(items(index.cells[c.id])) == want[-1] and len(want[-1]) == len(literal)
        relabelled += len(literal - want[-1])
    assert relabelled > 0  # the map has medium meshes equal to their fine ones
    pairs = 0
    for c in nav.cells:
        for j in c.neighbors:
            delta = set(items(index.deltas[(c.id, j)]))
            assert delta == want[j] - want[c.id]
            assert want[j] <= want[c.id] | delta
            pairs += 1
    assert pairs == len(index.deltas) > 100


def _finest(items) -> dict[int, int]:
    out: dict[int, int] = {}
    for f, lod in items:
        out[f] = min(out.get(f, 9), LEVELS.index(lod))
    return out


def _covers(held, want) -> bool:
    finest = _finest(held)
    return all(f in finest and finest[f] <= LEVELS.index(lod) for f, lod in want)


def test_every_upgrade_covers_its_target_and_decodes_to_the_store(store):
    """For every ordered neighbour pair: cell(from) ∪ upgrade(from → to) covers cell(to) (every feature of to
    at its level or finer), the upgrade holds exactly the items of to that from does not cover (a subset of
    the exact delta), and every mesh decoded from it equals the mesh store's."""
    nav, meshes, index = store["nav"], store["meshes"], store["index"]
    assert index.upgrades is not None and set(index.upgrades) == set(index.deltas)
    want = [_content_set(nav, meshes, c.id) for c in nav.cells]
    smaller = 0
    for (a, b), entry in index.upgrades.items():
        data = index.read(entry)
        got = _decode(data)
        assert len(data) == entry.bytes and len(got) == entry.features
        held = _finest(want[a])
        assert set(got) == {(f, lod) for f, lod in want[b] if f not in held or held[f] > LEVELS.index(lod)}
        assert set(got) <= want[b] - want[a] and _covers(want[a] | set(got), want[b])
        for (f, lod), (v, faces) in got.items():
            assert np.array_equal(faces, meshes[lod][f][1])
            _assert_decodes_to(v, meshes[lod][f][0], index.quantized, (f, lod))
        smaller += entry.features < index.deltas[(a, b)].features
    assert smaller > 0  # some pair changes a level to a coarser one: the upgrade skips it


def test_every_cell_and_delta_glb_passes_the_khronos_validator(city, store, tmp_path):
    _c, _m, map_dir = city
    stored = sorted((map_dir / "navtiles" / "content").glob("*.glb.gz"))
    assert len(stored) == store["index"].totals["files"]
    files = []
    for i, gz in enumerate(stored):
        raw = gzip.decompress(gz.read_bytes())
        assert content_name(raw) == gz.name.removesuffix(".glb.gz")  # named by the GLB's hash
        if i < 50:
            assert gz.read_bytes() == gzip_bytes(raw)  # the deterministic coding clients get
        files.append(tmp_path / gz.name.removesuffix(".gz"))
        files[-1].write_bytes(raw)
    for path, report in validate_glb(files).items():
        assert report["errors"] == 0 and report["warnings"] == 0, (path.name, report["messages"][:5])
        assert report["infos"] == 0 and report["hints"] == 0, (path.name, report["messages"][:5])


def _conforms(entity: dict, schema: dict) -> list[str]:
    """Problems of a metadata entity against its class (3D Tiles 1.1 metadata semantics)."""
    cls = schema["classes"][entity["class"]]["properties"]
    problems = [f"unknown property {k}" for k in entity["properties"] if k not in cls]
    problems += [f"missing {k}" for k, p in cls.items() if p.get("required") and k not in entity["properties"]]
    for k, v in entity["properties"].items():
        p = cls.get(k, {})
        values = v if p.get("array") else [v]
        for x in values:
            if p.get("type") == "ENUM":
                ok = x in [e["name"] for e in schema["enums"][p["enumType"]]["values"]]
            elif p.get("type") == "VEC3":
                ok = isinstance(x, list) and len(x) == 3 and all(isinstance(c, float) for c in x)
            elif p.get("type") == "SCALAR" and p["componentType"].startswith("UINT"):
                ok = isinstance(x, int) and 0 <= x < 2**32
            elif p.get("type") == "STRING":
                ok = isinstance(x, str)
            else:
                ok = False
            if not ok:
                problems.append(f"{k}: {x!r} is not a {p.get('type')}")
    return problems


def test_the_tileset_describes_the_cells_with_3d_tiles_metadata(city, store):
    from tests.conftest import SHARED
    from tiles.validate import validate_tileset

    c, m, map_dir = city
    spec = SHARED / "spec" / "3d-tiles-1.1-schema"
    if not spec.is_dir():
        pytest.skip("../shared/spec is not here")
    assert validate_tileset(map_dir / "tiles" / "tileset.json", spec) == []
    doc = c.get(f"/tiles/{m['id']}/tileset.json", headers=ADMIN).json()
    nav, index = store["nav"], store["index"]
    assert doc["metadata"] == {"class": "map", "properties": {
        "cells": len(nav.cells), "cellUri": "cells/{cell}.glb", "deltaUri": "cells/{from}/to/{to}.glb"}}
    assert _conforms(doc["metadata"], doc["schema"]) == []
    assert len(doc["groups"]) == len(nav.cells)
    for cell, group in zip(nav.cells, doc["groups"], strict=True):
        assert _conforms(group, doc["schema"]) == []
        p = group["properties"]
        assert (p["id"], p["kind"], p["min"], p["max"]) == (cell.id, cell.kind, cell.min.tolist(), cell.max.tolist())
        assert p.get("neighbors", []) == cell.neighbors
        assert (p["features"], p["gzipBytes"]) == (index.cells[cell.id].features, index.cells[cell.id].gzip_bytes)
    # the templates resolve, relative to the tileset, to the served cell and delta GLBs
    a, b = _pair(store, adjacent=True)
    base = f"/tiles/{m['id']}/"
    for rel in (doc["metadata"]["properties"]["cellUri"].format(cell=a),
                doc["metadata"]["properties"]["deltaUri"].replace("{from}", str(a)).replace("{to}", str(b))):
        assert c.get(base + rel, headers=ADMIN).status_code == 200


# --------------------------------------------------------------------------- HTTP


def _pair(store, adjacent: bool) -> tuple[int, int]:
    nav = store["nav"]
    for c in nav.cells:
        if adjacent and c.neighbors:
            return c.id, c.neighbors[0]
        if not adjacent:
            far = [j for j in range(len(nav.cells)) if j != c.id and j not in c.neighbors]
            if far:
                return c.id, far[-1]
    raise AssertionError("no such pair")


def test_cell_tile_headers_etag_and_codings(city, store):
    c, m, _ = city
    cid = max(range(len(store["index"].cells)), key=lambda i: store["index"].cells[i].bytes)
    entry = store["index"].cells[cid]
    url = f"/tiles/{m['id']}/cells/{cid}.glb"
    raw = store["index"].read(entry)

    r = c.get(url, headers={**ADMIN, "Accept-Encoding": "identity"})
    assert r.status_code == 200 and r.content == raw
    assert r.headers["content-type"] == "model/gltf-binary"
    assert r.headers["cache-control"] == CACHE_CONTROL and "accept-encoding" in r.headers["vary"].lower()
    assert "content-encoding" not in r.headers and int(r.headers["content-length"]) == len(raw)
    tag = r.headers["etag"]
    assert tag == f'"{entry.file}"' and not tag.startswith("W/")

    g = c.get(url, headers={**ADMIN, "Accept-Encoding": "gzip"})
    assert g.status_code == 200 and g.headers["content-encoding"] == "gzip" and g.content == raw
    assert int(g.headers["content-length"]) == entry.gzip_bytes
    assert g.headers["etag"] != tag and g.headers["cache-control"] == CACHE_CONTROL
    if "zstd" in ENCODERS:
        z = c.get(url, headers={**ADMIN, "Accept-Encoding": "gzip, zstd"})
        assert z.headers["content-encoding"] == "zstd" and z.content == raw
        assert int(z.headers["content-length"]) < len(raw)

    for inm, enc in ((tag, "identity"), (f"W/{tag}", "identity"), (f'"x", {g.headers["etag"]}', "gzip"), ("*", "gzip")):
        r304 = c.get(url, headers={**ADMIN, "Accept-Encoding": enc, "If-None-Match": inm})
        assert r304.status_code == 304 and r304.content == b"", inm
        assert r304.headers["etag"] == (tag if enc == "identity" else g.headers["etag"])
        assert r304.headers["cache-control"] == CACHE_CONTROL
    assert c.get(url, headers={**ADMIN, "If-None-Match": '"other"'}).status_code == 200
    # a coded representation's tag does not validate the identity one
    assert c.get(url, headers={**ADMIN, "Accept-Encoding": "identity", "If-None-Match": g.headers["etag"]}).status_code == 200

    h = c.head(url, headers={**ADMIN, "Accept-Encoding": "gzip"})
    assert h.status_code == 200 and h.content == b"" and h.headers["etag"] == g.headers["etag"]
    assert int(h.headers["content-length"]) == entry.gzip_bytes and h.headers["content-type"] == "model/gltf-binary"


def test_delta_tile_and_errors(city, store):
    c, m, _ = city
    a, b = _pair(store, adjacent=True)
    entry = store["index"].deltas[(a, b)]
    r = c.get(f"/tiles/{m['id']}/cells/{a}/to/{b}.glb", headers={**ADMIN, "Accept-Encoding": "gzip"})
    assert r.status_code == 200 and r.content == store["index"].read(entry)
    assert int(r.headers["content-length"]) == entry.gzip_bytes and r.headers["cache-control"] == CACHE_CONTROL
    assert c.get(f"/tiles/{m['id']}/cells/{a}/to/{b}.glb",
                 headers={**ADMIN, "If-None-Match": r.headers["etag"], "Accept-Encoding": "gzip"}).status_code == 304
    assert c.head(f"/tiles/{m['id']}/cells/{a}/to/{b}.glb", headers=ADMIN).status_code == 200

    up = store["index"].upgrades[(a, b)]
    r = c.get(f"/tiles/{m['id']}/cells/{a}/upgrade/{b}.glb", headers={**ADMIN, "Accept-Encoding": "gzip"})
    assert r.status_code == 200 and r.content == store["index"].read(up)
    assert int(r.headers["content-length"]) == up.gzip_bytes and r.headers["etag"] == f'"{up.file}.gz"'
    assert r.headers["cache-control"] == CACHE_CONTROL and r.headers["content-type"] == "model/gltf-binary"
    assert c.head(f"/tiles/{m['id']}/cells/{a}/upgrade/{b}.glb", headers=ADMIN).status_code == 200

    x, y = _pair(store, adjacent=False)
    n = len(store["nav"].cells)
    for url, code in ((f"/tiles/{m['id']}/cells/{x}/to/{y}.glb", "delta_not_found"),
                      (f"/tiles/{m['id']}/cells/{x}/upgrade/{y}.glb", "delta_not_found"),
                      (f"/tiles/{m['id']}/cells/{a}/upgrade/{n}.glb", "cell_not_found"),
                      (f"/tiles/{m['id']}/cells/{a}/to/{a}.glb", "delta_not_found"),
                      (f"/tiles/{m['id']}/cells/{n}.glb", "cell_not_found"),
                      (f"/tiles/{m['id']}/cells/-1.glb", "cell_not_found"),
                      (f"/tiles/{m['id']}/cells/{a}/to/{n + 5}.glb", "cell_not_found"),
                      ("/tiles/nope/cells/0.glb", "map_not_found")):
        r = c.get(url, headers=ADMIN)
        assert r.status_code == 404 and r.json()["error"]["code"] == code, (url, r.text)
    assert c.head(f"/tiles/{m['id']}/cells/{n}.glb", headers=ADMIN).status_code == 404

    assert c.get(f"/tiles/{m['id']}/cells/0.glb").status_code == 401
    assert c.get(f"/tiles/{m['id']}/cells/{a}/to/{b}.glb").status_code == 401
    r = c.get(f"/tiles/{m['id']}/cells/0.glb", headers={"Authorization": "Bearer nt_wrong"})
    assert r.status_code == 401 and r.json()["error"]["code"] == "invalid_key"
    settings = c.app.state.navtiles.settings
    assert c.get(f"/tiles/{m['id']}/cells/0.glb", headers=make_key(settings, "operator")).status_code == 200
    assert c.get(f"/tiles/{m['id']}/cells/0.glb", headers=make_key(settings, "ingest", ["s1"])).status_code == 403


def test_cell_tiles_are_409_while_the_nav_job_runs(city):
    c, m, _ = city
    db = c.app.state.navtiles.db
    with db.transaction() as conn:  # a rebuild of the navigation stages, claimed by no worker
        conn.execute("INSERT INTO jobs (id, map_id, kind, state, stage, progress, created_at) "
                     "VALUES ('job_fake_nav', ?, 'build_nav', 'running', 'pvs', 0.5, '9999-01-01T00:00:00.000Z')",
                     (m["id"],))
    try:
        for r in (c.get(f"/tiles/{m['id']}/cells/0.glb", headers=ADMIN),
                  c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN, json={"path": [[0, 0, 0], [1, 1, 1]]})):
            assert r.status_code == 409 and r.json()["error"]["code"] == "cells_not_ready"
    finally:
        with db.transaction() as conn:
            conn.execute("DELETE FROM jobs WHERE id = 'job_fake_nav'")
    assert c.get(f"/tiles/{m['id']}/cells/0.glb", headers=ADMIN).status_code == 200


def test_cors_when_configured(city):
    _c, m, _ = city
    base = _c.app.state.navtiles.settings
    settings = Settings(data_dir=base.data_dir, bootstrap_key=BOOTSTRAP, workers=0,
                        cors_origins=["https://viewer.example"])
    with TestClient(create_app(settings)) as c:
        pre = c.options(f"/tiles/{m['id']}/cells/0.glb", headers={
            "Origin": "https://viewer.example", "Access-Control-Request-Method": "GET",
            "Access-Control-Request-Headers": "authorization, if-none-match"})
        assert pre.status_code == 200 and pre.headers["access-control-allow-origin"] == "https://viewer.example"
        r = c.get(f"/tiles/{m['id']}/cells/0.glb", headers={**ADMIN, "Origin": "https://viewer.example"})
        assert r.headers["access-control-allow-origin"] == "https://viewer.example"
        assert "etag" in r.headers["access-control-expose-headers"].lower()
        other = c.get(f"/tiles/{m['id']}/cells/0.glb", headers={**ADMIN, "Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers
    assert "access-control-allow-origin" not in _c.get(
        f"/tiles/{m['id']}/cells/0.glb", headers={**ADMIN, "Origin": "https://viewer.example"}).headers


# --------------------------------------------------------------------------- stream plans


def _chain(store, length: int = 8, seed: int = 3) -> list[int]:
    """A walk through neighbouring cells without repeats."""
    nav = store["nav"]
    rng = np.random.default_rng(seed)
    best: list[int] = []
    for start in rng.permutation(len(nav.cells))[:50]:
        chain = [int(start)]
        while len(chain) < length:
            options = [j for j in nav.cells[chain[-1]].neighbors if j not in chain]
            if not options:
                break
            chain.append(int(rng.choice(options)))
        if len(chain) > len(best):
            best = chain
        if len(best) == length:
            break
    return best


def _through(store, chain: list[int]) -> np.ndarray:
    """Centre of each cell, joined through the middle of the face it shares with the next one."""
    cells = store["nav"].cells
    pts = [(cells[chain[0]].min + cells[chain[0]].max) / 2]
    for a, b in zip(chain, chain[1:], strict=False):
        lo = np.maximum(cells[a].min, cells[b].min)
        hi = np.minimum(cells[a].max, cells[b].max)
        pts += [(lo + hi) / 2, (cells[b].min + cells[b].max) / 2]
    return np.array(pts)


def test_stream_plan_follows_the_cells_and_counts_served_bytes(city, store):
    c, m, _ = city
    chain = _chain(store)
    assert len(chain) >= 4
    path = _through(store, chain)
    r = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN,
               json={"path": path.tolist(), "speed_mps": 20, "lod": "auto"})
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["cells"] == chain and plan["skipped_points"] == 0 and plan["outside_m"] == pytest.approx(0, abs=1e-6)
    head = c.head(f"/tiles/{m['id']}/cells/{chain[0]}.glb", headers={**ADMIN, "Accept-Encoding": "gzip"})
    assert plan["initial_bytes"] == int(head.headers["content-length"])
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    for k, t in enumerate(plan["transitions"]):
        assert (t["from"], t["to"], t["kind"]) == (chain[k], chain[k + 1], "delta")
        served = c.get(f"/tiles/{m['id']}/cells/{t['from']}/to/{t['to']}.glb", headers={**ADMIN, "Accept-Encoding": "gzip"})
        assert t["bytes"] == int(served.headers["content-length"])
        assert t["t_s"] == pytest.approx(s[2 * k + 1] / 20.0, abs=1e-3)  # on the shared face
    assert plan["total_bytes"] == plan["initial_bytes"] + sum(t["bytes"] for t in plan["transitions"])
    assert plan["length_m"] == pytest.approx(s[-1], abs=1e-3)
    assert plan["duration_s"] == pytest.approx(s[-1] / 20.0, abs=1e-3)
    assert plan["mean_bandwidth_bps"] == pytest.approx(plan["total_bytes"] / plan["duration_s"], rel=1e-6)

    # a forced LOD: the same cells, the sizes of the GLBs with every feature at that level
    encoder = SetEncoder(store["meshes"], center=np.asarray(store["index"].center), quantize=store["index"].quantized)
    coarse = force_level(store["sets"], "coarse")
    plan_c = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN,
                    json={"path": path.tolist(), "speed_mps": 10, "lod": "coarse"}).json()
    assert plan_c["cells"] == chain and plan_c["lod"] == "coarse"
    assert plan_c["initial_bytes"] == len(gzip_bytes(encoder.glb(coarse[chain[0]])))
    assert [t["bytes"] for t in plan_c["transitions"]] == [
        len(gzip_bytes(encoder.glb(delta_set(coarse[a], coarse[b])))) for a, b in zip(chain, chain[1:], strict=False)]
    assert plan_c["duration_s"] == pytest.approx(2 * plan["duration_s"], rel=1e-6)

    # upgrades: each transition is the served upgrade GLB
    plan_u = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN,
                    json={"path": path.tolist(), "deltas": "upgrade"}).json()
    assert plan_u["cells"] == chain and plan_u["deltas"] == "upgrade" and plan_u["initial_bytes"] == plan["initial_bytes"]
    for t in plan_u["transitions"]:
        served = c.head(f"/tiles/{m['id']}/cells/{t['from']}/upgrade/{t['to']}.glb",
                        headers={**ADMIN, "Accept-Encoding": "gzip"})
        assert t["kind"] == "upgrade" and t["bytes"] == int(served.headers["content-length"])
    assert plan_u["total_bytes"] <= plan["total_bytes"]


def test_a_cached_flight_downloads_what_the_missing_route_sends(city, store):
    """A client that keeps everything: along a walk (and back to its start), each transition of a
    ``deltas: cached`` plan is the gzip size of the missing route's answer for what the client holds, the
    answer holds exactly the items it does not cover, and after it the client covers the cell."""
    c, m, _ = city
    nav, meshes = store["nav"], store["meshes"]
    chain = _chain(store)
    path = _through(store, chain + chain[-2::-1])
    plan = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN,
                  json={"path": path.tolist(), "deltas": "cached"}).json()
    assert plan["cells"] == chain + chain[-2::-1] and plan["deltas"] == "cached"
    first = c.get(f"/tiles/{m['id']}/cells/{chain[0]}.glb", headers={**ADMIN, "Accept-Encoding": "gzip"})
    assert plan["initial_bytes"] == int(first.headers["content-length"])
    held = set(_decode(first.content))
    for t in plan["transitions"]:
        body = {"features": [f for f, _ in sorted(held)], "lods": [lod for _, lod in sorted(held)]}
        r = c.post(f"/api/maps/{m['id']}/cells/{t['to']}/missing", headers={**ADMIN, "Accept-Encoding": "gzip"},
                   json=body)
        assert r.status_code == 200 and r.headers["content-encoding"] == "gzip"
        assert r.headers["content-type"] == "model/gltf-binary" and r.headers["cache-control"] == "no-store"
        assert t["kind"] == "missing" and t["bytes"] == int(r.headers["content-length"])
        got = _decode(r.content)
        want = _content_set(nav, meshes, t["to"])
        assert set(got) == {item for item in want if not _covers(held, {item})}
        for (fid, lod), (v, faces) in got.items():
            assert np.array_equal(faces, meshes[lod][fid][1])
            _assert_decodes_to(v, meshes[lod][fid][0], store["index"].quantized, (fid, lod))
        held |= set(got)
        assert _covers(held, want)
    back = plan["transitions"][len(chain) - 1:]
    assert back and all(t["bytes"] == plan["transitions"][-1]["bytes"] for t in back)  # all empty on the way back
    # the same set logic in the library: after the walk the client covers every cell it crossed
    sets = store["sets"]
    h = sets[chain[0]]
    for x in chain[1:]:
        need = missing_set(h, sets[x])
        assert len(need[0]) <= len(upgrade_set(sets[chain[chain.index(x) - 1]], sets[x])[0])
        h = (np.r_[h[0], need[0]], np.r_[h[1], need[1]])
    assert all(covers(h, sets[x]) for x in chain) and len(missing_set(h, sets[chain[0]])[0]) == 0
    url = f"/api/maps/{m['id']}/cells/{chain[0]}/missing"
    r = c.post(url, headers=ADMIN, json={"features": [1, 2], "lods": ["fine"]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_held_set"
    r = c.post(url, headers=ADMIN, json={"features": [1], "lods": ["ultra"]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "validation_error"
    r = c.post(f"/api/maps/{m['id']}/cells/{len(nav.cells)}/missing", headers=ADMIN, json={"features": [], "lods": []})
    assert r.status_code == 404 and r.json()["error"]["code"] == "cell_not_found"
    assert c.post(url, json={"features": [], "lods": []}).status_code == 401
    whole = c.post(url, headers={**ADMIN, "Accept-Encoding": "identity"}, json={"features": [], "lods": []})
    assert "content-encoding" not in whole.headers
    assert whole.content == store["index"].read(store["index"].cells[chain[0]])  # nothing held: the cell


def test_the_missing_route_takes_the_held_items_as_objects_or_as_parallel_arrays(city, store):
    """``items: [{feature, lod}]`` and the parallel ``features`` and ``lods`` name the same held set: the
    answers are byte for byte the same and hold exactly the items the held set does not cover. A request
    sends one form, and the schema checks each item (no other keys, a known level, an integer feature)."""
    c, m, _ = city
    nav, meshes = store["nav"], store["meshes"]
    cell = _chain(store)[0]
    url = f"/api/maps/{m['id']}/cells/{cell}/missing"
    identity = {**ADMIN, "Accept-Encoding": "identity"}
    whole = sorted(_decode(c.get(f"/tiles/{m['id']}/cells/{cell}.glb", headers=ADMIN).content))
    assert len(whole) >= 2
    held = whole[::2]  # every other item of the cell: the answer is the rest
    pairs = {"features": [f for f, _ in held], "lods": [lod for _, lod in held]}
    items = {"items": [{"feature": f, "lod": lod} for f, lod in held]}
    a = c.post(url, headers=identity, json=pairs)
    b = c.post(url, headers=identity, json=items)
    assert a.status_code == b.status_code == 200 and a.content == b.content
    got = set(_decode(b.content))
    assert got and got == {item for item in _content_set(nav, meshes, cell) if not _covers(set(held), {item})}
    nothing = c.post(url, headers=identity, json={"items": []})
    assert nothing.status_code == 200 and nothing.content == store["index"].read(store["index"].cells[cell])
    for body in ({}, {"features": [1]}, {"lods": ["fine"]}, {**pairs, **items}, {"items": [], "features": [], "lods": []},
                 {"items": [], "lods": []}, {"items": [{"feature": 1}]}, {"items": [{"lod": "fine"}]},
                 {"items": [{"feature": 1, "lod": "ultra"}]}, {"items": [{"feature": 1.5, "lod": "fine"}]},
                 {"items": [{"feature": True, "lod": "fine"}]}, {"items": [{"feature": 1, "lod": "fine", "l_max": 2.0}]},
                 {"items": [[1, "fine"]]}, {"items": {"feature": 1, "lod": "fine"}}):
        r = c.post(url, headers=ADMIN, json=body)
        assert r.status_code == 422 and r.json()["error"]["code"] == "validation_error", body
    r = c.post(url, headers=ADMIN, json={"features": [1, 2], "lods": ["fine"]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_held_set"


def _post_missing(c, map_id: str, cell: int, held: set, **cells: list[int]):
    """The missing route's gzip answer for a client holding the (feature, lod) items ``held``, with ``ahead``
    or ``route`` cells."""
    body = {"features": [f for f, _ in sorted(held)], "lods": [lod for _, lod in sorted(held)], **cells}
    r = c.post(f"/api/maps/{map_id}/cells/{cell}/missing", headers={**ADMIN, "Accept-Encoding": "gzip"}, json=body)
    assert r.status_code == 200 and r.headers["content-encoding"] == "gzip", r.text
    return r


def test_a_lookahead_flight_downloads_what_the_missing_route_sends_for_the_cells_ahead(city, store):
    """With ``lookahead_s``: each download covers the cell entered and every cell entered within
    lookahead_s after it, each feature once at the finest level any of them wants; ``ahead`` (and
    ``initial_ahead``) name exactly the window's cells no earlier download covered; its bytes are the
    missing route's answer with that ``ahead``; and it sends a subset of the items the cached flight
    without lookahead sends."""
    c, m, _ = city
    nav, meshes = store["nav"], store["meshes"]
    chain = _chain(store)
    path = _through(store, chain + chain[-2::-1])
    url = f"/api/maps/{m['id']}/stream-plan"
    cached = c.post(url, headers=ADMIN, json={"path": path.tolist(), "deltas": "cached"}).json()
    horizon = cached["transitions"][2]["t_s"] + 1e-3  # the first download covers the first four cells
    plan = c.post(url, headers=ADMIN, json={"path": path.tolist(), "deltas": "cached",
                                            "lookahead_s": horizon}).json()
    assert plan["cells"] == cached["cells"] and plan["lookahead_s"] == horizon
    times = [0.0] + [t["t_s"] for t in plan["transitions"]]
    visits = plan["cells"]
    assert plan["initial_ahead"] == visits[1:4]

    def window(k: int) -> list[int]:  # visits k+1.. entered within the horizon of visit k
        return [j for j in range(k + 1, len(visits)) if times[j] <= times[k] + horizon]

    done = 3  # each transition names the window's cells no earlier download covered
    for k, t in enumerate(plan["transitions"], start=1):
        new = [j for j in window(k) if j > done]
        assert t["ahead"] == [visits[j] for j in new], k
        done = max([done, k, *new])
    assert len(plan["initial_ahead"]) + sum(len(t["ahead"]) for t in plan["transitions"]) <= len(visits)
    assert all(t["ahead"] == [] for t in cached["transitions"]) and cached["initial_ahead"] == []

    def missing(cell: int, held: set, ahead: list[int]):
        return _post_missing(c, m["id"], cell, held, ahead=ahead)

    first = missing(visits[0], set(), plan["initial_ahead"])
    assert plan["initial_bytes"] == int(first.headers["content-length"])
    held = set(_decode(first.content))
    sent = set(held)
    for k, t in enumerate(plan["transitions"], start=1):
        r = missing(t["to"], held, t["ahead"])
        assert t["kind"] == "missing" and t["bytes"] == int(r.headers["content-length"])
        got = _decode(r.content)
        wants = [_content_set(nav, meshes, visits[j]) for j in [k, *window(k)]]  # the whole window
        finest = _finest(set().union(*wants))
        assert set(got) == {(f, LEVELS[lv]) for f, lv in finest.items() if not _covers(held, {(f, LEVELS[lv])})}
        for (fid, lod), (v, faces) in got.items():
            assert np.array_equal(faces, meshes[lod][fid][1])
            _assert_decodes_to(v, meshes[lod][fid][0], store["index"].quantized, (fid, lod))
        assert not (set(got) & sent)
        held |= set(got)
        sent |= set(got)
        assert all(_covers(held, w) for w in wants)
    # every item it sends, the flight without lookahead sends too
    sent_cached = set(_decode(c.get(f"/tiles/{m['id']}/cells/{visits[0]}.glb", headers=ADMIN).content))
    h = set(sent_cached)
    for t in cached["transitions"]:
        got = set(_decode(missing(t["to"], h, []).content))
        h |= got
        sent_cached |= got
    assert sent <= sent_cached
    # checked input
    for body, code in (({"lookahead_s": -1, "deltas": "cached"}, "validation_error"),
                       ({"lookahead_s": 1}, "invalid_lookahead"),
                       ({"lookahead_s": 1, "deltas": "upgrade"}, "invalid_lookahead")):
        r = c.post(url, headers=ADMIN, json={"path": path.tolist(), **body})
        assert r.status_code == 422 and r.json()["error"]["code"] == code, body
    r = c.post(f"/api/maps/{m['id']}/cells/{visits[0]}/missing", headers=ADMIN,
               json={"features": [], "lods": [], "ahead": [visits[1], len(nav.cells) + 5]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_ahead"
    assert r.json()["error"]["details"]["cells"] == [len(nav.cells) + 5]


def test_a_planned_flight_sends_the_paths_union_once_through_the_missing_route(city, store):
    """With ``deltas: planned`` a client that knows its path asks on entering each cell for its items at
    the finest level the rest of the path wants (the missing route's ``route``): the bytes are those
    answers', every item is sent once, and what the flight receives is exactly the path's union (each
    feature at the finest level any visited cell wants)."""
    c, m, _ = city
    nav, meshes = store["nav"], store["meshes"]
    chain = _chain(store)
    path = _through(store, chain + chain[-2::-1])
    url = f"/api/maps/{m['id']}/stream-plan"
    plan = c.post(url, headers=ADMIN, json={"path": path.tolist(), "deltas": "planned"}).json()
    cached = c.post(url, headers=ADMIN, json={"path": path.tolist(), "deltas": "cached"}).json()
    visits = plan["cells"]
    assert plan["deltas"] == "planned" and visits == cached["cells"]

    def missing(cell: int, held: set, route: list[int]):
        return _post_missing(c, m["id"], cell, held, route=route)

    first = missing(visits[0], set(), visits[1:])
    assert plan["initial_bytes"] == int(first.headers["content-length"])
    held = set(_decode(first.content))
    sent = list(held)
    for k, t in enumerate(plan["transitions"], start=1):
        r = missing(t["to"], held, visits[k + 1:])
        assert t["kind"] == "missing" and t["bytes"] == int(r.headers["content-length"]), k
        got = _decode(r.content)
        for (fid, lod), (v, faces) in got.items():
            assert np.array_equal(faces, meshes[lod][fid][1])
            _assert_decodes_to(v, meshes[lod][fid][0], store["index"].quantized, (fid, lod))
        held |= set(got)
        sent += list(got)
        assert _covers(held, _content_set(nav, meshes, visits[k]))
    union = _finest(set().union(*(_content_set(nav, meshes, v) for v in visits)))
    assert sorted(sent) == sorted((f, LEVELS[lv]) for f, lv in union.items())  # each item once, at its finest
    assert plan["total_bytes"] <= cached["total_bytes"]
    assert plan["strategies"]["path_union"] <= plan["total_bytes"]
    r = c.post(f"/api/maps/{m['id']}/cells/{visits[0]}/missing", headers=ADMIN,
               json={"features": [], "lods": [], "route": [visits[1], len(nav.cells) + 5]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_route"


def test_a_buffered_planned_flight_downloads_only_when_its_buffer_runs_low(city, store):
    """With ``refill_s`` the client downloads only when what it holds covers less than refill_s seconds
    of the path ahead, and then fills it to lookahead_s: between downloads the cells are ``held``
    (0 bytes, no request); every download is the missing route's answer for the route and the window's
    new cells; the flight never enters a cell it lacks, receives the path's union once, in fewer files
    than the same client downloading on every cell; refill_s = lookahead_s is that client minus its
    empty downloads."""
    c, m, _ = city
    nav, meshes = store["nav"], store["meshes"]
    chain = _chain(store)
    path = _through(store, chain + chain[-2::-1])
    url = f"/api/maps/{m['id']}/stream-plan"

    def plan(**body):
        r = c.post(url, headers=ADMIN, json={"path": path.tolist(), "deltas": "planned", **body})
        assert r.status_code == 200, r.text
        return r.json()

    every = plan()
    times = [0.0] + [t["t_s"] for t in every["transitions"]]
    visits = every["cells"]
    lookahead = times[6] + 1e-3  # the first download covers the first seven visits
    refill = times[2] + 1e-3
    buffered = plan(lookahead_s=lookahead, refill_s=refill)
    unbuffered = plan(lookahead_s=lookahead)
    assert buffered["cells"] == visits and buffered["refill_s"] == refill
    kinds = [t["kind"] for t in buffered["transitions"]]
    assert set(kinds) == {"held", "missing"} and kinds.count("missing") >= 1
    assert all(t["bytes"] == 0 and t["ahead"] == [] and t["url"] is None
               for t in buffered["transitions"] if t["kind"] == "held")
    # fly it: the held set before each visit's download, the buffer's invariant after it
    first = _post_missing(c, m["id"], visits[0], set(), ahead=buffered["initial_ahead"], route=visits[1:])
    assert buffered["initial_bytes"] == int(first.headers["content-length"])
    assert buffered["initial_ahead"] == visits[1:7]
    held = set(_decode(first.content))
    sent = list(held)
    covered = 6
    for k, t in enumerate(buffered["transitions"], start=1):
        low = covered < k or any(times[j] <= times[k] + refill for j in range(covered + 1, len(visits)))
        assert (t["kind"] == "missing") == low, k
        if t["kind"] == "missing":
            window = [j for j in range(covered + 1, len(visits)) if times[j] <= times[k] + lookahead]
            assert t["ahead"] == [visits[j] for j in window if j != k], k
            r = _post_missing(c, m["id"], t["to"], held, ahead=t["ahead"], route=visits[k + 1:])
            assert t["bytes"] == int(r.headers["content-length"]), k
            got = _decode(r.content)
            assert not (set(got) & held)
            held |= set(got)
            sent += list(got)
            covered = max([covered, k, *window])
        assert _covers(held, _content_set(nav, meshes, visits[k])), k
        assert all(_covers(held, _content_set(nav, meshes, visits[j]))
                   for j in range(k, len(visits)) if times[j] <= times[k] + refill), k
    union = _finest(set().union(*(_content_set(nav, meshes, v) for v in visits)))
    assert sorted(sent) == sorted((f, LEVELS[lv]) for f, lv in union.items())
    downloads = 1 + kinds.count("missing")
    assert downloads < 1 + len(unbuffered["transitions"])
    assert buffered["total_bytes"] < unbuffered["total_bytes"]
    assert buffered["strategies"]["path_union"] <= buffered["total_bytes"]
    # refill at the lookahead: the same downloads, less the empty ones of cells already covered
    same = plan(lookahead_s=lookahead, refill_s=lookahead)
    assert {a["kind"] for a in same["transitions"]} == {"held", "missing"}
    for a, b in zip(same["transitions"], unbuffered["transitions"], strict=True):
        if a["kind"] == "held":
            assert b["ahead"] == [] and b["bytes"] == sizes_of_empty(c, m["id"], b["to"], visits), b
        else:
            assert (a["bytes"], a["ahead"]) == (b["bytes"], b["ahead"])
    assert same["initial_bytes"] == unbuffered["initial_bytes"]
    for body, code in (({"refill_s": 1}, "invalid_refill"), ({"lookahead_s": 1, "refill_s": 2}, "invalid_refill"),
                       ({"lookahead_s": 1, "refill_s": -1}, "validation_error")):
        r = c.post(url, headers=ADMIN, json={"path": path.tolist(), "deltas": "planned", **body})
        assert r.status_code == 422 and r.json()["error"]["code"] == code, body


def sizes_of_empty(c, map_id: str, cell: int, visits: list[int]) -> int:
    """The gzip size of the missing route's answer when nothing is missing (an empty GLB): a client holding
    the whole path's content asks for ``cell``."""
    held: set = set()
    for v in dict.fromkeys(visits):
        held |= set(_decode(_post_missing(c, map_id, v, held).content))
    return int(_post_missing(c, map_id, cell, held).headers["content-length"])


def test_stream_plan_outside_and_invalid(city, store):
    c, m, _ = city
    url = f"/api/maps/{m['id']}/stream-plan"
    chain = _chain(store, 3)
    path = _through(store, chain)
    far = np.array(m["bounds"]["min"]) - 100.0
    r = c.post(url, headers=ADMIN, json={"path": [far.tolist(), path[0].tolist(), *path[1:].tolist()]})
    assert r.status_code == 200
    plan = r.json()
    assert plan["cells"][-len(chain):] == chain and plan["skipped_points"] >= 1 and plan["outside_m"] > 0
    r = c.post(url, headers=ADMIN, json={"path": [far.tolist(), (far - 5).tolist()]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "path_outside_cells"
    for body in ({"path": [[0, 0, 0]]}, {"path": [[0, 0, 0], [1, 1, 1]], "speed_mps": 0},
                 {"path": [[0, 0, 0], [1, 1, 1]], "lod": "ultra"}, {"path": [[0, 0], [1, 1]]},
                 {"path": [[0, 0, 0], [1, 1, 1]], "extra": 1}):
        r = c.post(url, headers=ADMIN, json=body)
        assert r.status_code == 422 and r.json()["error"]["code"] == "validation_error", body
    r = c.post(url, headers=ADMIN, json={"path": [path[0].tolist(), path[0].tolist()]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_path"
    assert c.post(url, json={"path": path.tolist()}).status_code == 401


# --------------------------------------------------------------------------- report


def test_report_stream_writes_figures_and_tables(city, store, tmp_path):
    from server.cli import main

    c, m, map_dir = city
    out = tmp_path / "report"
    assert main(["report", "stream", str(map_dir), "--out", str(out), "--json"]) == 0
    for name in ("figure_5_9_roof.png", "figure_5_9_ground.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    table = json.loads((out / "table_5_2.json").read_text())
    rows = {(r["path"], r["strategy"]): r for r in table["rows"]}
    strategies = {"whole_map", "full_pvs", "full_pvs_fine", "delta_fine", "delta_coarse", "delta_auto",
                  "upgrade_auto", "cached_fine", "cached_auto", "lookahead_auto", "planned_auto", "path_union"}
    assert set(rows) == {(p, s) for p in ("roof", "ground") for s in strategies}
    md = (out / "table_5_2.md").read_text()
    assert md.count("\n| roof |") == 12 and md.count("\n| ground |") == 12
    nav = store["nav"]
    paths = json.loads((out / "paths.json").read_text())
    for name, kind in (("roof", "aerial"), ("ground", "ground")):
        p = paths[name]
        assert p["outside_m"] <= 0.05 * p["length_m"] and p["length_m"] > 20
        plan = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN, json={"path": p["points"]}).json()
        assert sum(nav.cells[x].kind == kind for x in plan["cells"]) >= 0.9 * len(plan["cells"])
        auto = rows[(name, "delta_auto")]
        assert auto["total_bytes"] == plan["total_bytes"] and auto["cells"] == len(plan["cells"])
        assert auto["mean_bandwidth_bps"] == pytest.approx(plan["mean_bandwidth_bps"], rel=1e-6)
        full = rows[(name, "full_pvs")]
        assert full["initial_bytes"] == auto["initial_bytes"] and full["total_bytes"] >= auto["total_bytes"]
        assert rows[(name, "delta_coarse")]["total_bytes"] <= rows[(name, "delta_fine")]["total_bytes"]
        assert rows[(name, "whole_map")]["in_flight_bytes"] == 0
        assert rows[(name, "full_pvs_fine")]["total_bytes"] >= rows[(name, "delta_fine")]["total_bytes"]
        for mode in ("upgrade", "cached"):
            other = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN,
                           json={"path": p["points"], "deltas": mode}).json()
            assert rows[(name, f"{mode}_auto")]["total_bytes"] == other["total_bytes"]
        assert (rows[(name, "cached_auto")]["total_bytes"] <= rows[(name, "upgrade_auto")]["total_bytes"]
                <= auto["total_bytes"])
        assert rows[(name, "cached_fine")]["total_bytes"] <= rows[(name, "delta_fine")]["total_bytes"]
        ahead = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN,
                       json={"path": p["points"], "deltas": "cached", "lookahead_s": 2.0}).json()
        assert rows[(name, "lookahead_auto")]["total_bytes"] == ahead["total_bytes"]
        # the path's union and the whole map are the plan's prices; the union is the automatic rows' bound
        union = rows[(name, "path_union")]
        assert union["total_bytes"] == ahead["strategies"]["path_union"] == union["initial_bytes"]
        assert rows[(name, "whole_map")]["total_bytes"] == ahead["strategies"]["whole_map"]
        for s in ("full_pvs", "delta_auto", "upgrade_auto", "cached_auto", "lookahead_auto", "whole_map"):
            assert union["total_bytes"] <= rows[(name, s)]["total_bytes"], (name, s)
        assert table["lookahead_s"] == 2.0


def test_stream_plans_price_the_whole_map_and_the_paths_union(city, store):
    """Every plan also prices its path two more ways, at its own LOD, fetched before take-off:
    whole_map is one GLB of every feature of the map (fine for lod auto, else the forced level),
    path_union one GLB of the union of the visited cells' sets as sent, each feature at the finest
    level any of them wants. The union is at most every strategy's bytes on the same path and LOD
    (exact, upgrade, cached, lookahead; and at most the whole map), and cheapest is the argmin."""
    from workers.celltiles import content_sets
    from workers.stream import auto_paths

    c, m, _ = city
    nav, meshes, index = store["nav"], store["meshes"], store["index"]
    encoder = SetEncoder(meshes, center=np.asarray(index.center), quantize=index.quantized)
    lo = np.array([cell.min for cell in nav.cells], np.float64)
    hi = np.array([cell.max for cell in nav.cells], np.float64)
    paths = {"walk": _through(store, _chain(store)),
             **auto_paths(lo, hi, [cell.kind for cell in nav.cells])}
    everything = np.array(sorted(meshes["fine"]), np.int32)
    sets_by_lod = {"auto": content_sets(store["sets"], encoder), "fine": force_level(store["sets"], "fine"),
                   "coarse": force_level(store["sets"], "coarse")}
    whole = {lod: len(gzip_bytes(encoder.glb((everything, np.full(len(everything), LEVELS.index(level), np.uint8)))))
             for lod, level in (("auto", "fine"), ("fine", "fine"), ("coarse", "coarse"))}
    assert whole["coarse"] < whole["fine"]
    modes = [("exact", 0.0), ("upgrade", 0.0), ("cached", 0.0), ("cached", 2.0)]
    for name, path in paths.items():
        for lod in ("auto", "fine", "coarse"):
            union = None
            for deltas, ahead in modes:
                if deltas == "upgrade" and lod != "auto":
                    continue
                plan = c.post(f"/api/maps/{m['id']}/stream-plan", headers=ADMIN,
                              json={"path": np.asarray(path).tolist(), "lod": lod, "deltas": deltas,
                                    "lookahead_s": ahead}).json()
                s = plan["strategies"]
                assert set(s) == {"stream", "path_union", "whole_map"}, plan
                assert s["stream"] == plan["total_bytes"]
                assert s["whole_map"] == whole[lod]
                want = _finest_items({(f, lev) for cell in set(plan["cells"])
                                for f, lev in zip(*(x.tolist() for x in sets_by_lod[lod][cell]), strict=True)})
                assert s["path_union"] == len(gzip_bytes(encoder.glb(want))), (name, lod, deltas)
                assert union is None or s["path_union"] == union  # the same path, the same union
                union = s["path_union"]
                assert s["path_union"] <= s["stream"], (name, lod, deltas, ahead, s)
                assert s["path_union"] <= s["whole_map"], (name, lod, s)
                best = min(s.values())
                assert s[plan["cheapest"]] == best
                assert plan["cheapest"] == next(k for k in ("stream", "path_union", "whole_map") if s[k] == best)


def _finest_items(items: set[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Each feature of ``items`` (level indices) once, at its finest (smallest) level, in ascending features."""
    best: dict[int, int] = {}
    for f, lev in items:
        best[f] = min(lev, best.get(f, lev))
    f = np.array(sorted(best), np.int32)
    return f, np.array([best[x] for x in f.tolist()], np.uint8)


def test_on_demand_encoding_prices_the_served_files_byte_for_byte(city, store):
    """What the district bench prices a map without a content stage with: the content stage's encoder
    (no index), encoding cell, delta and upgrade GLBs on demand, gives the served files' gzip sizes."""
    from workers.celltiles import content_sets
    from workers.stream import EncodedSizes, IndexSizes

    nav, index = store["nav"], store["index"]
    encoder = SetEncoder(store["meshes"], quantize=index.quantized)  # the centre as the content stage takes it
    assert np.allclose(encoder.center, index.center, atol=0.0005)
    encoded = EncodedSizes(encoder, content_sets(store["sets"], encoder), [c.neighbors for c in nav.cells])
    served = IndexSizes(index)
    assert [encoded.cell(c) for c in range(len(nav.cells))] == [served.cell(c) for c in range(len(nav.cells))]
    pairs = sorted(index.deltas)
    rng = np.random.default_rng(11)
    for k in rng.choice(len(pairs), size=min(300, len(pairs)), replace=False):
        a, b = pairs[int(k)]
        assert encoded.delta(a, b) == served.delta(a, b) and encoded.upgrade(a, b) == served.upgrade(a, b), (a, b)
