"""The viewer end to end: the real server with the demo city, driven in headless Chromium.

`web/tests/e2e.mjs` does the browser work (login, map list, tiles, canvas pixels, upload error,
logout) and prints a JSON summary; this module starts `navtiles serve --demo`, runs it and checks
the summary. Screenshots land in artifacts/browser/.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parent.parent
WEB = ROOT / "web"
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = ROOT / "artifacts" / "browser"
DEMO_POINTS = 150_000
LOGIN_RE = re.compile(r"(http://127\.0\.0\.1:\d+/\?token=(\S+))")
E2E_TIMEOUT_S = 480


def _require(ok: bool, why: str) -> None:
    """Skip when a prerequisite is missing, except under CI=true where it is a failure."""
    if ok:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{why} (CI=true: the browser test must run)")
    pytest.skip(why)


def _node() -> str:
    node = shutil.which("node")
    _require(node is not None, "node is not on PATH (Node 20 runs web/tests/*.mjs)")
    assert node is not None
    return node


_CORE_COMPILED: list[bool] = []


def run_core_tests(test_file: str, min_pass: int) -> None:
    """Compile the viewer's core (web/tsconfig.core.json, once per session) and run
    ``web/tests/<test_file>`` under ``node --test``: every test passes, and at least ``min_pass`` ran."""
    node = _node()
    _require((WEB / "node_modules" / "typescript").exists(), "web/node_modules is missing: run `npm ci` in web/")
    if not _CORE_COMPILED:
        tsc = subprocess.run(
            [node, str(WEB / "node_modules" / "typescript" / "bin" / "tsc"), "-p", "tsconfig.core.json"],
            cwd=WEB, capture_output=True, text=True, timeout=120,
        )
        assert tsc.returncode == 0, f"tsc -p tsconfig.core.json failed:\n{tsc.stdout}\n{tsc.stderr}"
        _CORE_COMPILED.append(True)
    run = subprocess.run([node, "--test", "--test-reporter=spec", f"tests/{test_file}"],
                         cwd=WEB, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"{test_file} failed:\n{run.stdout[-4000:]}\n{run.stderr[-2000:]}"
    m = re.search(r"pass (\d+)", run.stdout)
    assert m and int(m.group(1)) >= min_pass and re.search(r"fail 0", run.stdout), run.stdout[-2000:]


def _navtiles() -> str:
    here = Path(sys.executable).parent / "navtiles"
    if here.exists():
        return str(here)
    found = shutil.which("navtiles")
    _require(found is not None, "the navtiles command is not installed (pip install -e .)")
    assert found is not None
    return found


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    proc: subprocess.Popen[str]
    port: int
    lines: list[str] = field(default_factory=list)
    login_url: str | None = None

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(self.lines[-n:])


def _pump(server: Server) -> None:
    assert server.proc.stdout is not None
    for line in server.proc.stdout:
        line = line.rstrip("\n")
        server.lines.append(line)
        m = LOGIN_RE.search(line)
        if m and server.login_url is None:
            server.login_url = m.group(1)


@pytest.fixture(scope="module")
def demo_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    _require(CHROMIUM.exists(), f"{CHROMIUM} is missing (apt-get install chromium)")
    _require((WEB / "dist" / "index.html").exists(), "web/dist is missing: run `npm run build` in web/")
    _require((WEB / "node_modules" / "playwright-core").exists(), "web/node_modules is missing: run `npm ci` in web/")
    exe = _navtiles()
    port = _free_port()
    data_dir = tmp_path_factory.mktemp("navtiles-e2e")
    env = {**os.environ, "NAVTILES_DEMO_POINTS": str(DEMO_POINTS), "PYTHONUNBUFFERED": "1"}
    env.pop("NAVTILES_BOOTSTRAP_KEY", None)
    proc = subprocess.Popen(
        [exe, "serve", "--demo", "--host", "127.0.0.1", "--port", str(port), "--data-dir", str(data_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env=env,
        cwd=ROOT,
    )
    server = Server(proc=proc, port=port)
    threading.Thread(target=_pump, args=(server,), daemon=True).start()
    try:
        deadline = time.monotonic() + 120
        healthy = False
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"navtiles serve exited with {proc.returncode} before answering:\n{server.log_tail()}")
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2)
                healthy = r.status_code == 200 and r.json().get("status") == "ok"
            except httpx.HTTPError:
                healthy = False
            if healthy and server.login_url is not None:
                break
            time.sleep(0.25)
        if not healthy:
            pytest.fail(f"GET /api/health did not answer ok within 120 s:\n{server.log_tail()}")
        if server.login_url is None:
            pytest.fail(f"navtiles serve --demo printed no login URL (http://127.0.0.1:PORT/?token=KEY):\n{server.log_tail()}")
        yield server
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def test_viewer_core_units() -> None:
    """The viewer's core (API client, token, polling, state, colours, framing) under node --test."""
    run_core_tests("core.test.mjs", 30)


def run_e2e(server: Server, url: str, args: list[str], label: str,
            timeout_s: float = E2E_TIMEOUT_S) -> tuple[dict, dict[str, dict], str]:
    """Run ``web/tests/e2e.mjs --url URL ARGS`` in headless Chromium, screenshots into ARTIFACTS.
    Returns its summary, its steps by name and a log context for messages; fails unless it passed."""
    node = _node()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        run = subprocess.run(
            [node, str(WEB / "tests" / "e2e.mjs"), "--url", url, "--out", str(ARTIFACTS),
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


@pytest.mark.browser
@pytest.mark.slow
def test_viewer_shows_demo_city(demo_server: Server) -> None:
    """Log in with the printed link, watch the demo map build, and see its point cloud drawn."""
    assert demo_server.login_url is not None
    summary, steps, context = run_e2e(demo_server, demo_server.login_url, [], "viewer")

    expected = ["wrong key refused", "form login", "token login", "demo map ready", "tiles drawn",
                "tiles settled", "canvas pixels", "orbit", "reload keeps login", "logout"]
    missing = [s for s in expected if s not in steps]
    assert not missing, f"e2e steps missing from the summary: {missing}{context}"
    assert "Login failed" in steps["wrong key refused"]["message"]
    assert steps["token login"]["role"] == "admin", "the demo login link should carry an admin key"
    assert "bad upload refused" in steps, "the admin's bad upload was not checked"
    assert steps["bad upload refused"]["code"], steps["bad upload refused"]

    settled = steps["tiles settled"]
    assert settled["tilesLoaded"] > 0 and settled["pointsDrawn"] > 0
    assert settled["render"]["points"] > 0
    map_points = httpx.get(
        f"http://127.0.0.1:{demo_server.port}/api/maps/{steps['demo map ready']['mapId']}",
        headers={"Authorization": f"Bearer {demo_server.login_url.split('token=', 1)[1]}"},
        timeout=10,
    ).json()["points"]
    assert 0 < settled["pointsDrawn"] <= map_points

    px = steps["canvas pixels"]
    assert px["foregroundFraction"] >= 0.02 and px["distinctColors"] >= 20, px
    assert px["background"] == [0x1B, 0x1F, 0x24], f"the canvas background is not the viewer's: {px['background']}"
    assert steps["orbit"]["changedFraction"] >= 0.01
    for name in ("login-error.png", "canvas.png", "viewer.png", "canvas-orbited.png", "upload-error.png"):
        path = ARTIFACTS / name
        assert path.exists() and path.stat().st_size > 1000, f"screenshot {path} is missing or empty"
    assert summary["pageErrors"] == [] and summary["consoleErrors"] == []


UPLOAD_FILE = "data/realworld/autzen_trim.las"  # 110,000 points with RGB, stored in feet


def _shared_file(rel: str) -> Path:
    """A file of ../shared beside the checkout; skips when absent, fails under CI=true."""
    path = ROOT.parent / "shared" / rel
    _require(path.exists(), f"{path} is not here (../shared beside the checkout holds the real test data)")
    return path


@pytest.mark.browser
@pytest.mark.slow
def test_viewer_uploads_views_and_deletes_real_cloud(demo_server: Server) -> None:
    """Upload Autzen (feet, RGB) through the form, follow its build, view it, recolour it, delete it."""
    cloud = _shared_file(UPLOAD_FILE)
    assert demo_server.login_url is not None
    summary, steps, context = run_e2e(demo_server, demo_server.login_url,
                                      ["--scenario", "upload", "--upload", str(cloud), "--units", "ft"], "viewer upload")

    built = steps["upload built"]
    assert built["points"] == 110_000, built
    assert built["units"] == "ft", built
    # README of the data: 358.9 x 171.5 x 34.8 m once the feet are converted.
    for got, want in zip(built["size_m"], (358.9, 171.5, 34.8), strict=True):
        assert abs(got - want) < 0.2, f"uploaded map size {built['size_m']} m, expected about 358.9 x 171.5 x 34.8"
    assert any(s.startswith("form: Building") for s in built["seen"]), f"the form never showed the build: {built['seen']}"

    viewed = steps["upload viewed"]
    assert viewed["sizeShown"] == "358.9 m × 171.5 m × 34.8 m", viewed["sizeShown"]
    assert viewed["pointsDrawn"] == 110_000, f"a map this small should be drawn whole: {viewed}"
    assert viewed["canvas"]["foregroundFraction"] >= 0.02 and viewed["canvas"]["distinctColors"] >= 20
    # Autzen has RGB: switching to the height ramp recolours many pixels.
    assert steps["height colours"]["changedFraction"] >= 0.02, steps["height colours"]
    assert steps["upload deleted"]["selected"] != built["mapId"]
    assert summary["pageErrors"] == [] and summary["consoleErrors"] == []
