"""Signed tile URLs (server/tileurls.py): POST /api/maps/{map_id}/tile-token, the tile routes and fast path
taking its query instead of a key, the token URLs of map answers and stream plans, and Debian's nginx
with deploy/nginx.conf checking the same tokens without calling the API.

The map is a real one (a floor and two walls, built with its navigation stages once per module)."""

from __future__ import annotations

import gzip
import json
import logging
import os
import shutil
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from bench._nginx import deploy_conf, nginx_binary, start_nginx
from server import tileurls
from server.app import create_app
from server.protocol import TileHttpProtocol
from server.settings import Settings
from tests.conftest import (
    BOOTSTRAP,
    ROOT,
    LiveServer,
    assert_error,
    free_port,
    make_key,
    node,
    require,
    run_core_tests,
    wait_job,
    wait_nav,
)
from tests.test_auth_matrix import NAV_PARAMS, _cloud
from tests.test_tile_protocol import _exchange, _request, _Server

SECRET = "s3cret-for-the-tests-0123456789"
ADMIN = {"Authorization": f"Bearer {BOOTSTRAP}"}


@dataclass
class World:
    client: TestClient
    settings: Settings
    map_id: str
    urls: dict[str, str]
    keys: dict[str, dict[str, str]]
    path: list[list[float]]


def _tile_urls(client: TestClient, map_id: str) -> dict[str, str]:
    """One URL of each kind of file under the map's prefix: cell, delta, upgrade, tileset and a tileset content."""
    cells = client.get(f"/api/maps/{map_id}/cells", headers=ADMIN).json()["cells"]
    cell = next(c for c in cells if c["neighbors"])
    tileset = client.get(f"/tiles/{map_id}/tileset.json", headers=ADMIN).json()

    def uris(tile: dict) -> Iterator[str]:
        for c in [tile.get("content", {}), *tile.get("contents", [])]:
            if "uri" in c:
                yield c["uri"]
        for child in tile.get("children", []):
            yield from uris(child)

    content = next(u for u in uris(tileset["root"]) if u.endswith(".glb"))
    m, a, b = map_id, cell["id"], cell["neighbors"][0]
    return {"cell": f"/tiles/{m}/cells/{a}.glb", "delta": f"/tiles/{m}/cells/{a}/to/{b}.glb",
            "upgrade": f"/tiles/{m}/cells/{a}/upgrade/{b}.glb", "tileset": f"/tiles/{m}/tileset.json",
            "content": f"/tiles/{m}/{content}"}


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Iterator[World]:
    tmp = tmp_path_factory.mktemp("signed")
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=NAV_PARAMS, nav_processes=1, tile_url_secret=SECRET)
    cloud = _cloud(tmp / "room.npy", 5000)
    with TestClient(create_app(settings)) as c:
        r = c.post("/api/maps", headers=ADMIN, files={"file": (cloud.name, cloud.read_bytes())}, data={"name": "room"})
        assert r.status_code == 202, r.text
        assert wait_job(c, r.json()["job_id"], ADMIN, timeout=120)["state"] == "succeeded"
        m = wait_nav(c, r.json()["map_id"], ADMIN, timeout=120)
        assert m["state"] == "ready" and m["job"]["state"] == "succeeded", m
        keys = {"operator": make_key(settings, "operator"), "ingest": make_key(settings, "ingest", ["s1"])}
        yield World(c, settings, m["id"], _tile_urls(c, m["id"]), keys, _path(c, m["id"]))


def _path(client: TestClient, map_id: str) -> list[list[float]]:
    """Through the centres of a chain of neighbouring cells (a few transitions), then back to the first."""
    cells = {c["id"]: c for c in client.get(f"/api/maps/{map_id}/cells", headers=ADMIN).json()["cells"]}
    chain = [next(i for i, c in cells.items() if c["neighbors"])]
    while len(chain) < 5:
        step = [n for n in cells[chain[-1]]["neighbors"] if n not in chain]
        if not step:
            break
        chain.append(step[0])
    return [[(a + b) / 2 for a, b in zip(cells[i]["min"], cells[i]["max"], strict=True)] for i in [*chain, chain[0]]]


def _token(w: World, ttl_s: float | None = None, headers: dict[str, str] | None = None) -> dict:
    r = w.client.post(f"/api/maps/{w.map_id}/tile-token", headers=headers or w.keys["operator"],
                      json=None if ttl_s is None else {"ttl_s": ttl_s})
    assert r.status_code == 200, r.text
    return r.json()


OTHER_MAP = "map_0123456789abcdef"


def _bad_queries(w: World) -> dict[str, tuple[str, int, str]]:
    """Queries that must be refused: (query, status, code)."""
    good = tileurls.TileUrls(w.settings).token(w.map_id)
    md5, expires = good.query.split("&")
    md5 = md5.removeprefix("md5=")
    flipped = ("A" if md5[0] != "A" else "B") + md5[1:]
    past = tileurls.TileUrls(w.settings).token(w.map_id, ttl_s=60, now=time.time() - 7200)
    other = tileurls.TileUrls(w.settings).token(OTHER_MAP)
    return {
        "tampered": (f"md5={flipped}&{expires}", 403, "invalid_tile_token"),
        "longer": (f"md5={md5}&expires={good.expires + 3600}", 403, "invalid_tile_token"),
        "no_expires": (f"md5={md5}", 403, "invalid_tile_token"),
        "other_map": (other.query, 403, "invalid_tile_token"),
        "other_secret": (tileurls.TileUrls(Settings(tile_url_secret="another-secret-0123456789")).token(w.map_id).query,
                         403, "invalid_tile_token"),
        "expired": (past.query, 410, "tile_token_expired"),
    }


# --------------------------------------------------------------------------- settings and the token route


def test_unset_settings_are_todays_behaviour(world):
    """No secret: no token route (404 tile_urls_off), plain tileset URLs, and a tile with a token query still
    needs a key."""
    defaults = Settings()
    assert defaults.tile_url_secret is None and defaults.tile_url_base is None
    plain = Settings(data_dir=world.settings.data_dir, bootstrap_key=BOOTSTRAP, workers=0, audio_workers=0)
    query = _token(world)["query"]
    with TestClient(create_app(plain)) as c:
        assert_error(c.post(f"/api/maps/{world.map_id}/tile-token", headers=ADMIN), 404, "tile_urls_off")
        m = c.get(f"/api/maps/{world.map_id}", headers=ADMIN).json()
        assert m["tileset_url"] == f"/tiles/{world.map_id}/tileset.json"
        for url in world.urls.values():
            for _ in range(2):
                assert_error(c.get(f"{url}?{query}"), 401, "missing_key")
            assert c.get(f"{url}?{query}", headers=ADMIN).status_code == 200
        plan = c.post(f"/api/maps/{world.map_id}/stream-plan", headers=ADMIN,
                      json={"path": world.path, "speed_mps": 5}).json()
        assert "error" not in plan, plan
        assert plan["urls_expire_at"] is None and plan["initial_url"] == f"/tiles/{world.map_id}/cells/{plan['cells'][0]}.glb"


def test_settings_are_checked():
    with pytest.raises(ValidationError, match="NAVTILES_TILE_URL_SECRET"):
        Settings(tile_url_base="https://tiles.example.org")
    with pytest.raises(ValidationError, match="at least 16"):
        Settings(tile_url_secret="short")
    with pytest.raises(ValidationError, match="at least 16"):
        Settings(tile_url_secret="has a $variable in it 0123456789")
    with pytest.raises(ValidationError, match="http"):
        Settings(tile_url_secret=SECRET, tile_url_base="tiles.example.org")
    s = Settings(tile_url_secret=SECRET, tile_url_base="https://tiles.example.org/")
    assert s.tile_url_base == "https://tiles.example.org"


def test_the_environment_names_the_settings(monkeypatch):
    monkeypatch.setenv("NAVTILES_TILE_URL_SECRET", SECRET)
    monkeypatch.setenv("NAVTILES_TILE_URL_BASE", "http://127.0.0.1:8080")
    s = Settings()
    assert s.tile_url_secret is not None and s.tile_url_secret.get_secret_value() == SECRET
    assert s.tile_url_base == "http://127.0.0.1:8080"


def test_a_token_is_the_secure_link_hash_of_its_prefix(world):
    before = time.time()
    t = _token(world, ttl_s=120)
    now = time.time()
    assert t["base_url"] == "" and t["tileset_url"] == f"/tiles/{world.map_id}/tileset.json?{t['query']}"
    expires = t["expires"]
    assert expires % tileurls.EXPIRY_STEP_S == 0 and before + 120 <= expires <= now + 120 + tileurls.EXPIRY_STEP_S
    assert t["expires_at"] == time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime(expires)).replace("+00:00", "Z")
    import base64
    import hashlib

    raw = hashlib.md5(f"{expires}/tiles/{world.map_id}/ {SECRET}".encode()).digest()
    assert t["query"] == f"md5={base64.urlsafe_b64encode(raw).decode().rstrip('=')}&expires={expires}"
    # expiry rounded up to the minute: tokens minted within it are the same URL
    urls = tileurls.TileUrls(world.settings)
    assert urls.token(world.map_id, 120, now=1000.0) == urls.token(world.map_id, 120, now=1019.5)
    assert urls.token(world.map_id, 120, now=1000.0).expires == 1140
    assert urls.token(world.map_id, 120, now=1021.0).expires == 1200
    assert _token(world)["expires"] >= before + 3600
    for bad in ({"ttl_s": 0}, {"ttl_s": 7 * 86400 + 1}, {"ttl_s": "60"}, {"ttl": 60}):
        r = world.client.post(f"/api/maps/{world.map_id}/tile-token", headers=ADMIN, json=bad)
        assert r.status_code == 422, (bad, r.text)
    assert_error(world.client.post(f"/api/maps/{OTHER_MAP}/tile-token", headers=ADMIN), 404, "map_not_found")


def test_who_may_mint_a_token(world):
    url = f"/api/maps/{world.map_id}/tile-token"
    assert_error(world.client.post(url), 401, "missing_key")
    assert_error(world.client.post(url, headers=world.keys["ingest"]), 403, "forbidden")
    assert world.client.post(url, headers=world.keys["operator"]).status_code == 200
    assert world.client.post(url, headers=ADMIN).status_code == 200


# --------------------------------------------------------------------------- the tile routes and the fast path


def test_a_token_opens_every_file_of_its_map_without_a_key(world):
    query = _token(world)["query"]
    for kind, url in world.urls.items():
        keyed = world.client.get(url, headers={**world.keys["operator"], "Accept-Encoding": "gzip"})
        assert keyed.status_code == 200, (kind, keyed.text)
        for _ in range(2):  # the second from the fast path (cell, delta, upgrade) once the map is admitted
            r = world.client.get(f"{url}?{query}", headers={"Accept-Encoding": "gzip"})
            assert r.status_code == 200, (kind, r.text)
            assert r.content == keyed.content and r.headers["etag"] == keyed.headers["etag"], kind
            assert r.headers["content-type"] == keyed.headers["content-type"]
        if kind in ("cell", "delta", "upgrade"):  # the routes with a HEAD
            head = world.client.head(f"{url}?{query}")
            assert head.status_code == 200 and head.content == b"", kind
        tag = world.client.get(f"{url}?{query}", headers={"If-None-Match": keyed.headers["etag"],
                                                            "Accept-Encoding": "gzip"})
        assert tag.status_code == 304, kind
    fast = world.client.app.state.navtiles.tile_fast_path
    for kind in ("cell", "delta", "upgrade"):  # answered by the fast path, without routing
        assert fast.entry(world.urls[kind], None, query.encode()) is not None, kind
    # the token decides, not a key sent beside it
    r = world.client.get(f"{world.urls['cell']}?{query}", headers={"Authorization": "Bearer nt_not_a_key"})
    assert r.status_code == 200
    # names case-insensitively, the first of each (as nginx's $arg_md5)
    md5, expires = query.split("&")
    assert world.client.get(f"{world.urls['cell']}?MD5={md5[4:]}&Expires={expires[8:]}&md5=x").status_code == 200


def test_refused_tokens(world):
    fast = world.client.app.state.navtiles.tile_fast_path
    for name, (query, status, code) in _bad_queries(world).items():
        for kind, url in world.urls.items():
            for _ in range(2):
                assert_error(world.client.get(f"{url}?{query}"), status, code)
                # a good key does not rescue a bad token
                assert_error(world.client.get(f"{url}?{query}", headers=ADMIN), status, code)
            if kind in ("cell", "delta", "upgrade"):
                assert fast.entry(url, None, query.encode()) is None, name
    # md5 empty or 0 is no token: the key decides
    for query in ("md5=&expires=1", "md5=0&expires=1", "expires=99999999999"):
        assert_error(world.client.get(f"{world.urls['cell']}?{query}"), 401, "missing_key")
        assert world.client.get(f"{world.urls['cell']}?{query}", headers=ADMIN).status_code == 200


def test_token_urls_in_map_answers_and_stream_plans(world):
    base = "https://tiles.example.org"
    signed = world.settings.model_copy(update={"tile_url_base": base, "workers": 0, "audio_workers": 0})
    with TestClient(create_app(signed)) as c:
        m = c.get(f"/api/maps/{world.map_id}", headers=world.keys["operator"]).json()
        listed = next(x for x in c.get("/api/maps", headers=ADMIN).json()["maps"] if x["id"] == world.map_id)
        for url in (m["tileset_url"], listed["tileset_url"]):
            assert url.startswith(f"{base}/tiles/{world.map_id}/tileset.json?md5=")
            path, query = url.removeprefix(base).split("?")
            assert world.client.get(url.removeprefix(base)).status_code == 200  # good on this server too
        assert c.post(f"/api/maps/{world.map_id}/tile-token", headers=ADMIN).json()["base_url"] == base
        path = world.path
        for deltas in ("exact", "upgrade"):
            plan = c.post(f"/api/maps/{world.map_id}/stream-plan", headers=ADMIN,
                          json={"path": path, "speed_mps": 5, "deltas": deltas}).json()
            assert plan["transitions"] and plan["urls_expire_at"] is not None
            urls = [plan["initial_url"], *(t["url"] for t in plan["transitions"])]
            assert urls[0].startswith(f"{base}/tiles/{world.map_id}/cells/{plan['cells'][0]}.glb?md5=")
            for t, url in zip(plan["transitions"], urls[1:], strict=True):
                rel = {"delta": f"cells/{t['from']}/to/{t['to']}.glb", "upgrade": f"cells/{t['from']}/upgrade/{t['to']}.glb",
                       "cell": f"cells/{t['to']}.glb"}[t["kind"]]
                assert url.startswith(f"{base}/tiles/{world.map_id}/{rel}?md5="), (t, url)
            # each URL's bytes are the ones the plan counts (gzip)
            for url, size in zip(urls, [plan["initial_bytes"], *(t["bytes"] for t in plan["transitions"])],
                                 strict=True):
                r = world.client.get(url.removeprefix(base), headers={"Accept-Encoding": "gzip"})
                assert r.status_code == 200 and int(r.headers["content-length"]) == size, url
        forced = c.post(f"/api/maps/{world.map_id}/stream-plan", headers=ADMIN,
                        json={"path": path, "speed_mps": 5, "lod": "coarse"}).json()
        assert forced["initial_url"] is None and all(t["url"] is None for t in forced["transitions"])
        assert forced["urls_expire_at"] is None


def test_the_raw_protocol_answers_good_tokens_as_the_app_does(world, monkeypatch):
    """``navtiles serve``'s protocol (server/protocol.py) answers a good token in its parser callback with the
    bytes the app's routes send; refused tokens go to the app (its 403 and 410)."""
    monkeypatch.setattr(logging.getLogger("uvicorn.access"), "hasHandlers", lambda: False)
    quiet = world.settings.model_copy(update={"workers": 0, "audio_workers": 0})
    fast, plain = _Server(create_app(quiet), TileHttpProtocol), _Server(create_app(quiet), "httptools")
    try:
        query = _token(world)["query"]
        for kind in ("cell", "delta", "upgrade"):
            req = ("GET", _request("GET", f"{world.urls[kind]}?{query}", {"Accept-Encoding": "gzip"}))
            _exchange(fast, [req])  # the map admitted, the bytes cached
            before = fast.app.http
            got = _exchange(fast, [req])
            assert fast.app.http == before, f"{kind}: not answered in the parser callback"
            assert got[0][9:12] == b"200" and got == _exchange(plain, [req]), kind
        for name, (bad, status, code) in _bad_queries(world).items():
            before = fast.app.http
            got = _exchange(fast, [("GET", _request("GET", f"{world.urls['cell']}?{bad}"))])
            assert int(got[0][9:12]) == status and code.encode() in got[0], (name, got[0][:300])
            assert fast.app.http == before + 1, name
    finally:
        fast.stop()
        plain.stop()


# --------------------------------------------------------------------------- Debian's nginx with deploy/nginx.conf


def _nginx() -> str | None:
    """Debian's nginx; installed here when it is missing and this is root with apt-get (CI installs it with
    `make system`)."""
    found = nginx_binary()
    if found is None and os.geteuid() == 0 and shutil.which("apt-get"):
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        install = ["apt-get", "install", "-y", "--no-install-recommends", "nginx"]
        if subprocess.run(install, env=env, capture_output=True, timeout=300).returncode != 0:
            subprocess.run(["apt-get", "update"], env=env, capture_output=True, timeout=300)
            subprocess.run(install, env=env, capture_output=True, timeout=300)
        found = nginx_binary()
    return found


class _Counting:
    """The API app, counting the /tiles/ requests it is asked (nginx should answer good tokens alone)."""

    def __init__(self, app):
        self.app = app
        self.state = app.state
        self.tiles = 0

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["path"].startswith("/tiles/"):
            self.tiles += 1
        await self.app(scope, receive, send)


def _fetch(port: int, url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(f"http://127.0.0.1:{port}{url}", headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, {k.lower(): v for k, v in r.headers.items()}, r.read()
    except urllib.error.HTTPError as e:
        return e.code, {k.lower(): v for k, v in e.headers.items()}, e.read()


def _decoded(headers: dict[str, str], body: bytes) -> bytes:
    return gzip.decompress(body) if headers.get("content-encoding") == "gzip" else body


@pytest.mark.slow
def test_nginx_checks_the_tokens_the_api_hands_out(world, tmp_path):
    nginx = _nginx()
    require(nginx is not None, "nginx is not installed and could not be installed (make system installs it)")
    app = _Counting(create_app(world.settings.model_copy(update={"workers": 0, "audio_workers": 0})))
    api = LiveServer(app=app)
    port = free_port()
    proc = None
    try:
        proc = start_nginx(nginx, tmp_path, deploy_conf(tmp_path, port=port, api_port=api.port,
                                                        maps=world.settings.maps_dir, secret=SECRET))
        t0 = time.monotonic()
        while True:
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            try:
                _fetch(port, "/api/health")
                break
            except OSError:
                assert time.monotonic() - t0 < 20, "nginx did not answer"
                time.sleep(0.1)
        query = _token(world)["query"]
        for kind, url in world.urls.items():
            for enc in ("gzip", "identity"):
                s, h, body = _fetch(port, url, {**world.keys["operator"], "Accept-Encoding": enc})  # through the API
                assert s == 200, (kind, s, body[:200])
                mine = _decoded(h, body)
                before = app.tiles
                s, h, body = _fetch(port, f"{url}?{query}", {"Accept-Encoding": enc})
                assert s == 200, (kind, s, body[:200])
                assert app.tiles == before, f"{kind}: nginx asked the API"
                assert _decoded(h, body) == mine, kind
                assert h["cache-control"] == "private, max-age=0, must-revalidate"
                if kind in ("cell", "delta", "upgrade"):
                    assert h.get("content-encoding") == ("gzip" if enc == "gzip" else None), (kind, enc, h)
                    assert h["content-type"] == "model/gltf-binary"
        for name, (bad, status, code) in _bad_queries(world).items():
            for kind, url in world.urls.items():
                before = app.tiles
                s, h, body = _fetch(port, f"{url}?{bad}", world.keys["operator"])
                assert s == status and json.loads(body)["error"]["code"] == code, (name, kind, s, body[:200])
                assert app.tiles == before, f"{name} {kind}: nginx asked the API"
        # a good token for a file that is not there: the API's 404
        s, _h, body = _fetch(port, f"/tiles/{world.map_id}/cells/999999.glb?{query}")
        assert s == 404 and json.loads(body)["error"]["code"] == "cell_not_found", body
        # the keyed path keeps its checks: no key 401, an ingest key 403, from the API's bodies
        s, _h, body = _fetch(port, world.urls["cell"])
        assert s == 401 and json.loads(body)["error"]["code"] == "missing_key"
        s, _h, body = _fetch(port, world.urls["cell"], world.keys["ingest"])
        assert s == 403 and json.loads(body)["error"]["code"] == "forbidden"
        # a token path outside the map's files is never served from disk
        s, _h, _b = _fetch(port, f"/_signed/tiles/{world.map_id}/tileset.json?{query}")
        assert s == 404
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(10)
        api.stop()


# --------------------------------------------------------------------------- the viewer


def test_viewer_core_signs_tile_urls() -> None:
    """web/src/core/tileAccess.ts: which URLs carry a token, the token put on every URL of the map, renewal."""
    run_core_tests("tileaccess.test.mjs", 8)


@pytest.mark.browser
@pytest.mark.slow
def test_the_viewer_fetches_every_tile_with_the_token(navtiles_server, tmp_path) -> None:
    """The viewer on a server that signs tile URLs: it asks for a token and every tile request, the tileset's
    relative content URIs (3d-tiles-renderer drops the tileset URL's query when it resolves them) and the
    external point tileset's included, carries it and no key."""
    server = navtiles_server("signed", env={"NAVTILES_TILE_URL_SECRET": SECRET})
    cloud = _cloud(tmp_path / "room.npy", 5000)
    r = httpx.post(f"{server.base}/api/maps", headers=server.auth, files={"file": (cloud.name, cloud.read_bytes())},
                   data={"name": "room"}, timeout=60)
    assert r.status_code == 202, r.text
    map_id = r.json()["map_id"]
    server.wait_for(lambda: server.get(f"/api/maps/{map_id}")["state"] == "ready" or None, 120, "the map built")
    assert tileurls.token_args(server.get(f"/api/maps/{map_id}")["tileset_url"].split("?", 1)[1]) is not None
    run = subprocess.run([node(), str(ROOT / "web" / "tests" / "signed-tiles.mjs"), "--url",
                          f"{server.base}/?token={server.key}", "--map-id", map_id, "--chromium", "/usr/bin/chromium"],
                         capture_output=True, text=True, timeout=240, cwd=ROOT / "web")
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith("{")]
    assert lines, run.stderr[-3000:]
    summary = json.loads(lines[-1])
    assert run.returncode == 0 and summary["ok"], (summary.get("error"), run.stderr[-3000:], server.log_tail())
    assert summary["pageErrors"] == [] and summary["loadErrors"] == [], summary
    tiles = [q for q in summary["requests"] if f"/tiles/{map_id}/" in q["url"]]
    tokens = [q for q in summary["requests"] if q["url"].endswith(f"/api/maps/{map_id}/tile-token")]
    assert tokens and all(q["method"] == "POST" and q["status"] == 200 and q["auth"] for q in tokens)
    assert len(tiles) >= 3 and summary["tilesLoaded"] > 0 and summary["pointsDrawn"] > 0, summary
    for q in tiles:
        path, _, query = q["url"].partition("?")
        assert tileurls.token_args(query) is not None and not q["auth"] and q["status"] in (200, 304), q
    # relative URIs of a tileset below the map's root (the point cloud's external tileset and its content)
    assert any("/points/" in q["url"] for q in tiles), [q["url"] for q in tiles]
