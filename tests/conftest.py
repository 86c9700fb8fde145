from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient

from server.app import create_app
from server.auth import create_key
from server.db import open_database
from server.settings import Settings
from tests import pg

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
BOOTSTRAP = "nt_test_bootstrap_key_0123456789"
# builds skip the navigation stages unless a test asks for them (Settings(nav=True)); servers and
# workers started by tests inherit this
os.environ.setdefault("NAVTILES_NAV", "false")
os.environ.setdefault("NAVTILES_DEMO_UPDATE", "false")


def require(ok: bool, why: str) -> None:
    """Skip when a prerequisite is missing, except under CI=true where it is a failure."""
    if ok:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{why} (CI=true: this test must run)")
    pytest.skip(why)


def shared_path(rel: str) -> Path:
    """A file of ../shared; skips the test when absent, except under CI=true where that is a failure."""
    path = SHARED / rel
    require(path.exists(), f"{path} is not here (../shared beside the checkout holds the real test data)")
    return path


def free_port() -> int:
    """A loopback TCP port nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05,
                    max_points=2_000_000, max_upload_bytes=200 * 1024**2)


@pytest.fixture(scope="session")
def pg_cluster() -> Iterator[pg.TempCluster]:
    """One PostgreSQL cluster (Debian's package) for the session; tests take a database each."""
    require(pg.bin_dir() is not None, "PostgreSQL is not installed (Debian: apt-get install postgresql)")
    cluster = pg.TempCluster()
    yield cluster
    cluster.stop()


@pytest.fixture(params=["sqlite", "postgres"])
def database_url(request: pytest.FixtureRequest) -> str | None:
    """NAVTILES_DATABASE_URL of a test run against both databases: None (sqlite in the data dir) or a
    fresh PostgreSQL database."""
    if request.param == "sqlite":
        return None
    return request.getfixturevalue("pg_cluster").database()


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def admin() -> dict[str, str]:
    return {"Authorization": f"Bearer {BOOTSTRAP}"}


def make_key(settings: Settings, role: str, sensors: list[str] | None = None) -> dict[str, str]:
    db = open_database(settings)
    db.migrate()
    with db.transaction() as conn:
        key, _ = create_key(conn, role, sensor_ids=sensors)
    return {"Authorization": f"Bearer {key}"}


def wait_job(client: TestClient, job_id: str, headers: dict[str, str], timeout: float = 60.0) -> dict:
    """Poll a job until it ends; returns its last state (fails the test on timeout)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        job = client.get(f"/api/jobs/{job_id}", headers=headers).json()
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    pytest.fail(f"job {job_id} did not finish in {timeout} s: {job}")


def wait_nav(client: TestClient, map_id: str, headers: dict[str, str], timeout: float = 300.0) -> dict:
    """Poll a map until its build_nav job ends (or the map fails); returns the map (fails the test on timeout)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        m = client.get(f"/api/maps/{map_id}", headers=headers).json()
        job = m["job"]
        if m["state"] == "failed" or (job["kind"] == "build_nav" and job["state"] in ("succeeded", "failed")):
            return m
        time.sleep(0.1)
    pytest.fail(f"the navigation job of {map_id} did not finish in {timeout} s: {m}")


def leftovers(settings: Settings) -> dict[str, list]:
    """What a rejected upload must not leave: map and job rows, map directories, temporary files."""
    db = open_database(settings)
    with db.connect() as conn:
        maps = [r[0] for r in conn.execute("SELECT id FROM maps")]
        jobs = [r[0] for r in conn.execute("SELECT id FROM jobs")]
    files = []
    for d in (settings.maps_dir, settings.tmp_dir):
        if d.exists():
            files += [str(p) for p in d.rglob("*") if not scratch_bookkeeping(settings, p)]
    return {"maps": maps, "jobs": jobs, "files": files}


def scratch_bookkeeping(settings: Settings, path: Path) -> bool:
    """A process's scratch directory under tmp_dir, or its lock: there while the process lives."""
    return path.parent == settings.tmp_dir and path.is_dir() and path.name.startswith("p") or path.name == ".lock"


@pytest.fixture(scope="session")
def small_city_nav_input():
    """A seeded 100 m x 80 m demo city: its fine triangles (planes and residual pieces) and points."""
    from tests.data_gen import small_city_triangles

    return small_city_triangles()


#: cheap navigation parameters for tests that need a built map quickly (coarse voxels, few PVS rays)
FAST_NAV_PARAMS = {"cells": {"voxel_m": 1.0, "clearance_m": 1.0, "max_aerial_cell_m": [12.0, 12.0, 12.0]},
                   "pvs": {"uniform_rays": 512, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 1,
                           "coherence_passes": 1, "sample_edge_m": 8.0}}
#: the navigation parameters of the tests that check cells, PVS and streaming on a built map (twice
#: FAST_NAV_PARAMS' rays and adaptive rounds)
NAV_PARAMS = {"cells": FAST_NAV_PARAMS["cells"],
              "pvs": {**FAST_NAV_PARAMS["pvs"], "uniform_rays": 1024, "adaptive_rounds": 2}}


def upload_and_build(client: TestClient, path: Path, headers: dict[str, str], **data: str) -> tuple[dict, dict]:
    """Upload a cloud and wait for its build and navigation jobs; both must succeed, the upload's job naming
    the navigation job. Returns (the upload's job, the map)."""
    with open(path, "rb") as f:
        r = client.post("/api/maps", headers=headers, files={"file": (path.name, f)}, data=data)
    assert r.status_code == 202, r.text
    ids = r.json()
    upload = wait_job(client, ids["job_id"], headers, timeout=400)  # includes the navigation job
    m = wait_nav(client, ids["map_id"], headers)
    assert upload["state"] == "succeeded" and upload["nav_job_id"] == m["job"]["id"], (upload, m["job"])
    return upload, m


def assert_error(r: httpx.Response, status: int, code: str) -> dict:
    """The response is the error envelope ``{"error": {"code", "message"}}`` with that status and code."""
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and body["error"]["code"] == code, body
    assert isinstance(body["error"]["message"], str) and len(body["error"]["message"]) > 10
    return body["error"]


def build_city_map(client: TestClient, tmp: Path) -> dict:
    """Upload the seeded 100 m x 80 m demo city (as LAZ, under ``tmp``) through ``client`` with the bootstrap
    key and wait until it is ready with its cells; returns the map."""
    from workers.democity import CityParams, generate_city
    from workers.io.writers import write_point_cloud

    city = generate_city(CityParams(seed=5, points=100_000, size_m=(100.0, 80.0)))
    cloud = tmp / "city.laz"
    write_point_cloud(cloud, city.xyz, city.rgb)
    headers = {"Authorization": f"Bearer {BOOTSTRAP}"}
    r = client.post("/api/maps", headers=headers, files={"file": (cloud.name, cloud.read_bytes())}, data={"name": "city"})
    assert r.status_code == 202, r.text
    m = wait_nav(client, r.json()["map_id"], headers, timeout=600)
    assert m["state"] == "ready" and m["job"]["state"] == "succeeded", m
    return m


def _built_city_data(tmp_path_factory, name: str, nav_params: dict) -> tuple[Path, str]:
    tmp = tmp_path_factory.mktemp(name)
    settings = Settings(data_dir=tmp / "data", bootstrap_key=BOOTSTRAP, workers=1, job_poll_s=0.05, nav=True,
                        nav_params=nav_params)
    with TestClient(create_app(settings)) as c:
        m = build_city_map(c, tmp)
    return settings.data_dir, m["id"]


@pytest.fixture(scope="session")
def nav_city_data(tmp_path_factory) -> tuple[Path, str]:
    """A data directory holding one ready map with cells and cell tiles (the seeded 100 m x 80 m demo city,
    FAST_NAV_PARAMS), for the bootstrap key BOOTSTRAP; copy it before changing it. Returns (dir, map_id)."""
    return _built_city_data(tmp_path_factory, "nav-city", FAST_NAV_PARAMS)


class LiveServer:
    """``create_app(settings)`` (or any ASGI ``app``) under uvicorn on a free loopback port, in a thread (its
    lifespan runs the embedded workers); ``url`` is its base URL. Stop it with :meth:`stop`."""

    def __init__(self, settings: Settings | None = None, *, app: Any = None, **config: Any):
        if app is None:
            assert settings is not None, "LiveServer needs settings or an app"
            app = create_app(settings)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port,
                                                    log_level="warning", access_log=False, lifespan="on", **config))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        t0 = time.monotonic()
        while not self.server.started:
            assert self.thread.is_alive() and time.monotonic() - t0 < 30, "uvicorn did not start"
            time.sleep(0.02)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(15)


# --- browser tests: `navtiles serve` in a subprocess, the viewer driven by web/tests/e2e.mjs in Chromium ---
# e2e.mjs launches Debian's Chromium headless with WebGL on SwiftShader (--use-angle=swiftshader
# --enable-unsafe-swiftshader), records the page's console errors, uncaught errors and failed requests in
# its summary, and writes its screenshots into ARTIFACTS.

WEB = ROOT / "web"
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = ROOT / "artifacts" / "browser"
DEMO_POINTS = 150_000
LOGIN_RE = re.compile(r"(http://127\.0\.0\.1:\d+/\?token=(\S+))")
E2E_TIMEOUT_S = 480
T = TypeVar("T")


def node() -> str:
    exe = shutil.which("node")
    require(exe is not None, "node is not on PATH (Node 20 runs web/tests/*.mjs)")
    assert exe is not None
    return exe


def require_browser() -> None:
    """What a browser test needs besides the server: Chromium, the built viewer and playwright-core."""
    require(CHROMIUM.exists(), f"{CHROMIUM} is missing (apt-get install chromium)")
    require((WEB / "dist" / "index.html").exists(), "web/dist is missing: run `npm run build` in web/")
    require((WEB / "node_modules" / "playwright-core").exists(), "web/node_modules is missing: run `npm ci` in web/")


def navtiles_exe() -> str:
    here = Path(sys.executable).parent / "navtiles"
    if here.exists():
        return str(here)
    found = shutil.which("navtiles")
    require(found is not None, "the navtiles command is not installed (pip install -e .)")
    assert found is not None
    return found


_CORE_COMPILED: list[bool] = []


def run_core_tests(test_file: str, min_pass: int) -> None:
    """Compile the viewer's core (web/tsconfig.core.json, once per session) and run
    ``web/tests/<test_file>`` under ``node --test``: every test passes, and at least ``min_pass`` ran."""
    exe = node()
    require((WEB / "node_modules" / "typescript").exists(), "web/node_modules is missing: run `npm ci` in web/")
    if not _CORE_COMPILED:
        tsc = subprocess.run(
            [exe, str(WEB / "node_modules" / "typescript" / "bin" / "tsc"), "-p", "tsconfig.core.json"],
            cwd=WEB, capture_output=True, text=True, timeout=120,
        )
        assert tsc.returncode == 0, f"tsc -p tsconfig.core.json failed:\n{tsc.stdout}\n{tsc.stderr}"
        _CORE_COMPILED.append(True)
    run = subprocess.run([exe, "--test", "--test-reporter=spec", f"tests/{test_file}"],
                         cwd=WEB, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"{test_file} failed:\n{run.stdout[-4000:]}\n{run.stderr[-2000:]}"
    m = re.search(r"pass (\d+)", run.stdout)
    assert m and int(m.group(1)) >= min_pass and re.search(r"fail 0", run.stdout), run.stdout[-2000:]


@dataclass
class Server:
    """A running `navtiles serve`: its process, port, bootstrap key (with ``--demo`` and no key of its own:
    the one in ``login_url``), data directory, output lines and the login URL it printed (``--demo``)."""

    proc: subprocess.Popen[str]
    port: int
    key: str | None = None
    data_dir: Path | None = None
    lines: list[str] = field(default_factory=list)
    login_url: str | None = None

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(self.lines[-n:])

    def get(self, path: str) -> dict:
        r = httpx.get(f"{self.base}{path}", headers=self.auth, timeout=30)
        assert r.status_code == 200, f"GET {path}: {r.status_code} {r.text[:300]}"
        return r.json()

    def get_bytes(self, path: str) -> bytes:
        r = httpx.get(f"{self.base}{path}", headers=self.auth, timeout=30)
        assert r.status_code == 200, f"GET {path}: {r.status_code}"
        return r.content

    def post(self, path: str, body: dict) -> dict:
        r = httpx.post(f"{self.base}{path}", json=body, headers=self.auth, timeout=300)
        assert r.status_code == 200, f"POST {path}: {r.status_code} {r.text[:300]}"
        return r.json()

    def wait_for(self, probe: Callable[[], T | None], timeout_s: float, what: str, poll_s: float = 0.25) -> T:
        """Call ``probe`` (an HTTP error counts as None) until it returns something else; fails the test when
        the server exits first or ``timeout_s`` passes (``what`` names the wait)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.proc.poll() is not None:
                pytest.fail(f"navtiles serve exited with {self.proc.returncode} while waiting for {what}:\n{self.log_tail()}")
            try:
                got = probe()
            except httpx.HTTPError:
                got = None
            if got is not None:
                return got
            if time.monotonic() > deadline:
                pytest.fail(f"{what}: not within {timeout_s} s\n{self.log_tail()}")
            time.sleep(poll_s)

    def first_map(self, timeout_s: float, ready: bool = False) -> dict:
        """The first map the server lists (the demo map), once it is listed (and ready, if asked)."""
        def probe() -> dict | None:
            r = httpx.get(f"{self.base}/api/maps", headers=self.auth, timeout=2)
            maps = r.json()["maps"] if r.status_code == 200 else []
            if maps and maps[0]["state"] == "failed":
                pytest.fail(f"the demo map failed: {maps[0].get('job')}\n{self.log_tail()}")
            return maps[0] if maps and (not ready or maps[0]["state"] == "ready") else None
        return self.wait_for(probe, timeout_s, "the demo map" + (" ready" if ready else ""))

    def upload(self, path: Path, name: str, units: str = "m") -> str:
        """Upload a point cloud through the API; returns the new map's id."""
        with path.open("rb") as f:
            r = httpx.post(f"{self.base}/api/maps", headers=self.auth, timeout=60,
                           files={"file": (path.name, f, "application/octet-stream")},
                           data={"name": name, "units": units})
        assert r.status_code == 202, f"uploading {path.name}: {r.status_code} {r.text[:300]}"
        return r.json()["map_id"]

    def wait_ready(self, map_id: str, timeout_s: float) -> dict:
        """The map once it is ready; fails the test if its build fails."""
        def probe() -> dict | None:
            m = httpx.get(f"{self.base}/api/maps/{map_id}", headers=self.auth, timeout=10).json()
            if m.get("state") == "failed":
                pytest.fail(f"map {map_id} failed to build: {m.get('job')}\n{self.log_tail()}")
            return m if m.get("state") == "ready" else None
        return self.wait_for(probe, timeout_s, f"map {map_id} ready")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)


def _pump(server: Server) -> None:
    assert server.proc.stdout is not None
    for line in server.proc.stdout:
        line = line.rstrip("\n")
        server.lines.append(line)
        m = LOGIN_RE.search(line)
        if m and server.login_url is None:
            server.login_url = m.group(1)


@pytest.fixture(scope="module")
def navtiles_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[..., Server]]:
    """A factory of browser-test servers, stopped at the end of the module:
    ``start(name, demo=False, key=None, env={...})`` checks the browser prerequisites, runs
    ``navtiles serve [--demo]`` on a free loopback port with a fresh data directory, the bootstrap key
    ``nt_<name>_e2e_<random>`` (``key=""``: none, the demo's own) and the environment ``env`` (settings as
    NAVTILES_* variables), the data directory a copy of ``data_from`` if given, and returns once /api/health answers ok (and, with ``--demo``, the login URL
    is printed)."""
    started: list[Server] = []

    def start(name: str, *, demo: bool = False, key: str | None = None, env: dict[str, str] | None = None,
              health_timeout_s: float = 120, data_from: Path | None = None) -> Server:
        require_browser()
        exe = navtiles_exe()
        port = free_port()
        key = f"nt_{name}_e2e_{secrets.token_hex(16)}" if key is None else key
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        full_env.pop("NAVTILES_BOOTSTRAP_KEY", None)
        if key:
            full_env["NAVTILES_BOOTSTRAP_KEY"] = key
        data_dir = tmp_path_factory.mktemp(f"navtiles-{name}-e2e")
        if data_from is not None:
            shutil.copytree(data_from, data_dir, dirs_exist_ok=True)
        proc = subprocess.Popen(
            [exe, "serve", *(["--demo"] if demo else []), "--host", "127.0.0.1", "--port", str(port),
             "--data-dir", str(data_dir)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, env=full_env, cwd=ROOT,
        )
        server = Server(proc=proc, port=port, key=key or None, data_dir=data_dir)
        started.append(server)
        threading.Thread(target=_pump, args=(server,), daemon=True).start()

        def healthy() -> bool | None:
            r = httpx.get(f"{server.base}/api/health", timeout=2)
            ok = r.status_code == 200 and r.json().get("status") == "ok"
            return True if ok and (server.login_url is not None or not demo) else None
        server.wait_for(healthy, health_timeout_s, "GET /api/health ok" + (" and a login URL" if demo else ""))
        if server.key is None and server.login_url is not None:
            server.key = server.login_url.split("token=", 1)[1]
        return server

    try:
        yield start
    finally:
        for server in started:
            server.stop()


def run_e2e(server: Server, url: str, args: list[str], label: str,
            timeout_s: float = E2E_TIMEOUT_S) -> tuple[dict, dict[str, dict], str]:
    """Run ``web/tests/e2e.mjs --url URL ARGS`` in headless Chromium, screenshots into ARTIFACTS.
    Returns its summary, its steps by name and a log context for messages; fails unless it passed."""
    exe = node()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        run = subprocess.run(
            [exe, str(WEB / "tests" / "e2e.mjs"), "--url", url, "--out", str(ARTIFACTS),
             "--chromium", str(CHROMIUM), *args],
            cwd=WEB, capture_output=True, text=True, timeout=timeout_s,
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"e2e.mjs ran longer than {timeout_s} s; its log:\n{exc.stderr}\nserver:\n{server.log_tail()}")
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"e2e.mjs printed no JSON summary (exit {run.returncode}):\n{run.stderr[-4000:]}"
    summary = json.loads(lines[-1])
    context = f"\n--- e2e log ---\n{run.stderr[-4000:]}\n--- server log ---\n{server.log_tail()}"
    assert run.returncode == 0 and summary["ok"], f"{label} e2e failed: {summary.get('error')}{context}"
    return summary, {s["step"]: s for s in summary["steps"]}, context


def assert_page_clean(summary: dict, context: object = "", http: bool = False) -> None:
    """The page logged no uncaught error and no console error (and, with ``http``, no failed request)."""
    assert summary["pageErrors"] == [] and summary["consoleErrors"] == [], context
    if http:
        assert summary["httpErrors"] == [], context


def assert_screenshots(*names: str) -> None:
    """Each screenshot the e2e run was to take is in ARTIFACTS and not empty."""
    for name in names:
        path = ARTIFACTS / name
        assert path.exists() and path.stat().st_size > 1000, f"screenshot {path} is missing or empty"
