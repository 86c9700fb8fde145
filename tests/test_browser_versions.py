"""The viewer's Versions panel on a map with a real version 2.

The map is tests/test_map_versions.py's: the middle of the seeded demo city built with navigation
cells, then ``versions/2`` made from it (one plane removed, one moved by 1 m, cell content re-encoded)
and switched to (its ``small_city``, ``world`` and ``switched`` fixtures). A real ``navtiles serve``
runs on that data directory, and headless Chromium (playwright-core, Debian's chromium) opens the
viewer: the slider must offer versions 1 and 2 with 2 chosen, the legend must count what
``GET /changes`` counts, the cells changed and the residual must be the report's, and the footprints
drawn (``window.navtiles.versions().drawn``) must be the changes GeoJSON's, in the after view and
in the before view (the map meshes in neutral grey under them). Screenshots land in artifacts/browser/ (versions-*.png).
"""

from __future__ import annotations

import json
import os
import subprocess
import threading

import httpx
import pytest

from tests.conftest import (
    ARTIFACTS,
    BOOTSTRAP,
    CHROMIUM,
    ROOT,
    WEB,
    Server,
    _pump,
    free_port,
    navtiles_exe,
    node,
    require_browser,
)
from tests.test_map_versions import small_city, switched, world  # noqa: F401  (fixtures: the map and its version 2)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

#: the page's steps, in headless Chromium: log in by link, wait for the tiles and the change report,
#: read the panel after, before and at version 1, with screenshots; prints one JSON object
SCRIPT = r"""
import { chromium } from 'playwright-core';
import { writeFileSync } from 'node:fs';
import { decodePng } from './tests/png.mjs';
const [url, mapId, chromiumPath, outDir] = process.argv.slice(1);
const out = { consoleErrors: [], pageErrors: [], httpErrors: [] };
const browser = await chromium.launch({ executablePath: chromiumPath, headless: true, args: [
  '--headless=new', '--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
  '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-dev-shm-usage'] });
try {
  const page = await (await browser.newContext({ viewport: { width: 1200, height: 760 } })).newPage();
  page.on('console', (m) => { if (m.type() === 'error') out.consoleErrors.push(m.text()); });
  page.on('pageerror', (e) => out.pageErrors.push(String(e)));
  page.on('response', (r) => { if (r.status() >= 400) out.httpErrors.push(`${r.status()} ${r.url()}`); });
  await page.goto(url);
  const wait = (fn, arg, timeout = 120000) => page.waitForFunction(fn, arg, { timeout, polling: 250 });
  await wait((id) => { const n = window.navtiles; return n && n.state === 'viewing' && n.selectedMapId === id && n.tilesLoaded > 0 && n.loadProgress === 1; }, mapId);
  await wait(() => { const v = window.navtiles.versions(); return v.report !== null && !v.loading && v.drawn !== null; }, null);
  await page.waitForTimeout(1000);
  // red (removed) pixels of the 3D view: the before view draws the removed footprint, the after view does not
  const red = async (name) => {
    const img = decodePng(await page.locator('#viewport').screenshot({ path: `${outDir}/${name}`, animations: 'disabled' }));
    let n = 0;
    for (let i = 0; i < img.rgba.length; i += 4) if (img.rgba[i] > 200 && img.rgba[i + 1] < 110 && img.rgba[i + 2] < 110) n += 1;
    return n;
  };
  const panel = () => page.evaluate(() => ({
    hidden: document.querySelector('#versions-panel').hidden,
    slider: (({ min, max, value }) => ({ min, max, value }))(document.querySelector('#versions-slider')),
    ticks: [...document.querySelectorAll('#versions-ticks option')].map((o) => o.value),
    legend: Object.fromEntries([...document.querySelectorAll('#versions-legend tr[data-change]')].map((tr) =>
      [tr.dataset.change, { count: tr.querySelector('.count').textContent, drawn: tr.querySelector('.drawn').textContent }])),
    residual: document.querySelector('#versions-residual')?.textContent ?? null,
    cells: document.querySelector('#versions-cells')?.textContent ?? null,
    status: document.querySelector('#versions-status').textContent,
    note: document.querySelector('#versions-note').textContent,
    snap: window.navtiles.versions(),
  }));
  out.after = await panel();
  out.afterRed = await red('versions-after.png');
  await page.click('#versions-before');
  await wait(() => window.navtiles.versions().view === 'before', null, 10000);
  await page.waitForTimeout(500);
  out.before = await panel();
  out.beforeRed = await red('versions-before.png');
  await page.click('#versions-after');
  await page.locator('#versions-panel').screenshot({ path: `${outDir}/versions-panel.png` });
  await page.evaluate(() => { const s = document.querySelector('#versions-slider'); s.value = s.min; s.dispatchEvent(new Event('input')); });
  await wait(() => window.navtiles.versions().chosen === 1, null, 10000);
  out.first = await panel();
} finally {
  await browser.close();
}
writeFileSync(`${outDir}/summary-versions.json`, JSON.stringify(out, null, 2));
console.log(JSON.stringify(out));
"""


@pytest.fixture(scope="module")
def versions_server(switched):  # noqa: F811
    """``navtiles serve`` on the data directory holding the map switched to version 2."""
    require_browser()
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "NAVTILES_BOOTSTRAP_KEY": BOOTSTRAP, "NAVTILES_WORKERS": "0"}
    proc = subprocess.Popen(
        [navtiles_exe(), "serve", "--host", "127.0.0.1", "--port", str(port),
         "--data-dir", str(switched["settings"].data_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, env=env, cwd=ROOT)
    server = Server(proc=proc, port=port, key=BOOTSTRAP, data_dir=switched["settings"].data_dir)
    threading.Thread(target=_pump, args=(server,), daemon=True).start()
    try:
        server.wait_for(lambda: httpx.get(f"{server.base}/api/health", timeout=2).json().get("status") == "ok" or None,
                        120, "GET /api/health ok")
        yield server, switched
    finally:
        server.stop()


def test_versions_panel_shows_what_changed(versions_server):
    server, w = versions_server
    map_id = w["map_id"]
    report = server.get(f"/api/maps/{map_id}/changes?from=1&to=2")
    fc = server.get(f"/api/maps/{map_id}/changes.geojson?from=1&to=2")
    assert report["totals"]["removed"] == 1 and report["totals"]["moved"] == 1
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    run = subprocess.run([node(), "--input-type=module", "-e", SCRIPT, f"{server.base}/?token={server.key}", map_id,
                          str(CHROMIUM), str(ARTIFACTS)], cwd=WEB, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, f"{run.stderr[-3000:]}\n{server.log_tail()}"
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["pageErrors"] == [] and out["consoleErrors"] == [] and out["httpErrors"] == [], out

    after, before, first = out["after"], out["before"], out["first"]
    # the slider: versions 1 and 2, the current one chosen
    assert not after["hidden"]
    assert after["slider"] == {"min": "1", "max": "2", "value": "2"} and after["ticks"] == ["1", "2"]
    assert after["snap"]["versions"] == [1, 2] and after["snap"]["current"] == 2
    assert (after["snap"]["from"], after["snap"]["chosen"]) == (1, 2)
    # the legend counts are the change report's, in the table and in the snapshot
    assert {k: int(v["count"]) for k, v in after["legend"].items()} == report["totals"]
    assert after["snap"]["legend"] == report["totals"]
    assert after["cells"] == f"{report['cells']['changed']} of {report['cells']['total']}"
    assert after["snap"]["cellsChanged"] == len(report["cells_changed"]) > 0
    assert after["residual"] == f"{report['registration']['residual_m'] * 100:.1f} cm"
    assert "current version (v2) only" in after["note"]
    assert after["snap"]["neutralMap"] and before["snap"]["neutralMap"] and not first["snap"]["neutralMap"]
    # the footprints drawn are the GeoJSON's: after, the moved one; before, the removed and the moved one
    by_change: dict[str, list[int]] = {}
    for f in fc["features"]:
        assert f["geometry"] is not None
        by_change.setdefault(f["properties"]["change"], []).append(f["id"])
    assert sorted(by_change) == ["moved", "removed"]
    assert by_change == {"moved": [w["move"]], "removed": [w["drop"]]}
    assert after["snap"]["footprints"] == len(fc["features"]) == 2
    assert after["snap"]["drawn"]["byChange"] == {"moved": 1} and after["snap"]["drawn"]["features"] == [w["move"]]
    assert before["snap"]["view"] == "before"
    assert before["snap"]["drawn"]["byChange"] == {"removed": 1, "moved": 1}
    assert sorted(before["snap"]["drawn"]["features"]) == sorted([w["move"], w["drop"]])
    assert (after["legend"]["moved"]["drawn"], after["legend"]["removed"]["drawn"]) == ("1", "0")
    assert (before["legend"]["moved"]["drawn"], before["legend"]["removed"]["drawn"]) == ("1", "1")
    # the removed footprint is on screen in red only in the before view
    assert out["beforeRed"] > out["afterRed"] + 50, (out["beforeRed"], out["afterRed"])
    # version 1 has nothing before it: nothing drawn, the panel says so
    assert first["snap"]["chosen"] == 1 and first["snap"]["from"] is None
    assert first["snap"]["drawn"]["total"] == 0 and "first version" in first["status"]
    for name in ("versions-after.png", "versions-before.png", "versions-panel.png"):
        assert (ARTIFACTS / name).stat().st_size > 1000, name
