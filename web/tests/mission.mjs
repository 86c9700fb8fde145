// The mission-planning scenario of e2e.mjs (`--scenario mission --map-id ID`), on a map whose
// navigation cells are built.
//
// In the Mission panel: points are added by clicking the map canvas (at least three, spread across
// the map, each a mesh hit), the altitude is set to aerial, the path is planned with the
// stream-plan route (its totals and chart shown), then flown at a fast time scale. Every GLB
// request the page makes during the fly-through is recorded with what the server sent (status,
// Content-Encoding, Content-Length, the body's bytes on the wire). The summary carries the path,
// the plan, the panel's totals and live counters, the fly-through's log and held set, and the
// requests, for tests/test_browser_mission.py to check against the API. Then the same path is
// planned and flown (gzip) with upgrade deltas and with cached deltas (the missing route).
const GLB_RE = /^\/(?:tiles\/[^/]+\/cells\/\d+(?:\/(?:to|upgrade)\/\d+)?\.glb|api\/maps\/[^/]+\/cells\/\d+\/missing)$/;

function rows(page, selector) {
  return page.evaluate((sel) => {
    const out = {};
    for (const r of document.querySelectorAll(`${sel} .info-row`)) out[r.dataset.key] = { text: r.querySelector('dd')?.textContent ?? '', value: r.dataset.value ?? null };
    return out;
  }, selector);
}

function insideBox(xy, box, margin = 6) {
  return xy && xy[0] > box.x + margin && xy[1] > box.y + margin && xy[0] < box.x + box.width - margin && xy[1] < box.y + box.height - margin;
}

export async function runMission(browser, h) {
  const { step, check, shot } = h;
  const mapId = h.args['map-id'];
  const { ctx, page } = await h.openLoggedIn(browser, 'mission', new Set());
  await h.waitInPage(page, `map ${mapId} ready in the list`, (id) => document.querySelector(`#map-list li[data-map-id="${id}"][data-state="ready"]`) !== null, mapId, h.mapTimeout);
  if ((await page.evaluate(() => window.navtiles.selectedMapId)) !== mapId) await page.click(`#map-list li[data-map-id="${mapId}"] .map-name`);
  const tiles = await h.waitForTiles(page, mapId);
  await h.waitInPage(page, 'the Mission panel offered (the map has cells)', () => window.navtiles.mission().available && !document.querySelector('#mission-panel').hidden, null, h.mapTimeout);
  const map = await h.fetchMap(page, mapId);
  step('mission panel', { tilesLoaded: tiles.settled.tilesLoaded, cells: map.cells });

  // 1. Draw: tick the toggle, click the canvas at spread-out points of the map (a miss adds nothing: try the next spot).
  await page.check('#mission-draw');
  const canvas = page.locator('#viewer-canvas');
  const box = await canvas.boundingBox();
  const { min, max } = map.bounds;
  const targets = [
    [0.18, 0.22],
    [0.5, 0.62],
    [0.82, 0.3],
    [0.35, 0.8],
  ];
  const clicked = [];
  for (const [fx, fy] of targets) {
    const before = (await page.evaluate(() => window.navtiles.mission().clicks.length));
    let ok = false;
    for (const [dx, dy] of [[0, 0], [0.04, 0], [0, 0.04], [-0.04, 0], [0, -0.04], [0.08, 0.08], [-0.08, -0.08]]) {
      const p = [min[0] + (fx + dx) * (max[0] - min[0]), min[1] + (fy + dy) * (max[1] - min[1]), min[2]];
      const xy = await page.evaluate((q) => window.navtiles.project(q), p);
      if (!insideBox(xy, box)) continue;
      await page.mouse.click(xy[0], xy[1]);
      await page.waitForTimeout(150);
      const n = await page.evaluate(() => window.navtiles.mission().clicks.length);
      if (n > before) {
        clicked.push({ target: p, screen: xy });
        ok = true;
        break;
      }
    }
    check(ok, `no click near map fraction (${fx}, ${fy}) hit a mesh`);
  }
  let m = await page.evaluate(() => window.navtiles.mission());
  check(m.clicks.length === targets.length, `${m.clicks.length} path points after ${targets.length} clicks`);
  check(m.pathVertices === m.path.length, `the layer draws ${m.pathVertices} path vertices, the path has ${m.path.length}`);
  // undo takes the last point back, then it is clicked again
  await page.click('#mission-undo');
  m = await page.evaluate(() => window.navtiles.mission());
  check(m.clicks.length === targets.length - 1, `undo left ${m.clicks.length} points`);
  const last = clicked[clicked.length - 1].screen;
  await page.mouse.click(last[0], last[1]);
  await page.waitForTimeout(150);
  m = await page.evaluate(() => window.navtiles.mission());
  check(m.clicks.length === targets.length, `re-clicking after undo gave ${m.clicks.length} points`);

  // 2. Aerial altitude: one height above the highest clicked point.
  await page.selectOption('#mission-altitude', 'aerial');
  await page.fill('#mission-height', '6');
  await page.dispatchEvent('#mission-height', 'change');
  m = await page.evaluate(() => window.navtiles.mission());
  const top = Math.max(...m.clicks.map((p) => p[2]));
  check(m.altitude === 'aerial' && m.heightM === 6, `altitude ${m.altitude} ${m.heightM} m`);
  check(m.path.length === m.clicks.length && m.path.every((p, i) => p[0] === m.clicks[i][0] && p[1] === m.clicks[i][1] && Math.abs(p[2] - (top + 6)) < 1e-9), `the aerial path is not the clicks at ${top} + 6 m: ${JSON.stringify(m.path)}`);
  await page.uncheck('#mission-draw');
  step('mission path', { clicks: m.clicks, path: m.path, clicked });

  // 3. Plan the stream (default speed 20 m/s, LOD auto).
  check((await page.inputValue('#mission-speed')) === '20', 'the speed is not 20 m/s by default');
  await page.click('#mission-plan');
  const planned = await h.waitInPage(page, 'the stream plan in the panel', () => {
    const s = window.navtiles.mission();
    if (s.error) return { error: s.error };
    return s.plan && document.querySelector('#mission-panel').dataset.planned === 'true' && s.cellsHighlighted > 0 ? s : null;
  }, null, 60000);
  check(!planned.error, `planning failed: ${planned.error}`);
  const totals = await rows(page, '#mission-totals');
  const chart = await page.evaluate(() => {
    const c = document.querySelector('#mission-chart');
    return { width: c.width, height: c.height, visible: !document.querySelector('#mission-chart-box').hidden };
  });
  check(chart.visible && chart.width > 100, `the chart is not shown: ${JSON.stringify(chart)}`);
  await shot(page, 'mission-chart.png', page.locator('#mission-chart-box'));
  await shot(page, 'mission-plan.png');
  step('mission plan', { plan: planned.plan, planPath: planned.planPath, totals, cellsHighlighted: planned.cellsHighlighted, chart });

  // 4. Fly it fast, recording every GLB request the page makes.
  let requests = [];
  let pending = [];
  page.on('response', (res) => {
    const url = res.url();
    if (!GLB_RE.test(new URL(url).pathname)) return;
    pending.push(
      (async () => {
        const headers = await res.allHeaders();
        const sizes = await res.request().sizes().catch(() => null);
        requests.push({
          url: new URL(url).pathname,
          method: res.request().method(),
          status: res.status(),
          encoding: headers['content-encoding'] ?? 'identity',
          contentLength: headers['content-length'] !== undefined ? Number(headers['content-length']) : null,
          bodyBytes: sizes ? sizes.responseBodySize : null,
          requestAcceptEncoding: (await res.request().allHeaders())['accept-encoding'] ?? null,
          // the missing route's cells ahead, as the request body named them
          ahead: res.request().method() === 'POST' ? (JSON.parse(res.request().postData() || '{}').ahead ?? []) : null,
          route: res.request().method() === 'POST' ? (JSON.parse(res.request().postData() || '{}').route ?? []) : null,
        });
      })(),
    );
  });
  const flights = {};
  for (const coding of ['browser', 'gzip']) {
    requests = [];
    pending = [];
    if (coding === 'gzip') {
      // the plan counts the bytes sent with Content-Encoding: gzip; ask for exactly that
      await ctx.setExtraHTTPHeaders({ 'Accept-Encoding': 'gzip' });
    }
    flights[coding] = await flyOnce(page, h, coding, () => ({ requests, pending }));
    await page.click('#mission-stop');
    const ended = await page.evaluate(() => window.navtiles.mission());
    check(ended.flight === null && ended.tilesetVisible, `after ending: flight ${JSON.stringify(ended.flight?.state)}, tileset visible ${ended.tilesetVisible}`);
  }
  // 5. The other delta strategies on the same path, still asking for gzip.
  //    Then cached deltas with a 1 s lookahead: every download covers the cells entered within 1 s.
  //    Last, planned: each POST names the cells the path passes after it.
  //    Then planned and buffering: a 2 s lookahead refilled below 0.5 s, no request while the buffer lasts.
  for (const [name, deltas, lookahead, refill] of [['upgrade', 'upgrade', 0, null], ['cached', 'cached', 0, null], ['lookahead', 'cached', 1, null], ['planned', 'planned', 0, null], ['buffered', 'planned', 2, 0.5]]) {
    await page.selectOption('#mission-deltas', deltas);
    const disabled = await page.locator('#mission-lookahead').isDisabled();
    const keeps = deltas === 'cached' || deltas === 'planned';
    check(disabled === !keeps, `the lookahead input is ${disabled ? 'disabled' : 'enabled'} with ${deltas} deltas`);
    check((await page.locator('#mission-refill').isDisabled()) === !keeps, `the refill input follows the lookahead's with ${deltas} deltas`);
    if (keeps) {
      await page.fill('#mission-lookahead', String(lookahead));
      await page.fill('#mission-refill', refill === null ? '' : String(refill));
    }
    await page.click('#mission-plan');
    const p = await h.waitInPage(page, `the ${name} stream plan`, ([d, a, r]) => {
      const s = window.navtiles.mission();
      if (s.error) return { error: s.error };
      return s.plan && s.plan.deltas === d && (s.plan.lookahead_s ?? 0) === a && (s.plan.refill_s ?? null) === r && !s.planning ? s : null;
    }, [deltas, lookahead, refill], 60000);
    check(!p.error, `planning with ${name} deltas failed: ${p.error}`);
    const t = await rows(page, '#mission-totals');
    step(`mission plan ${name}`, { plan: p.plan, planPath: p.planPath, totals: t });
    requests = [];
    pending = [];
    await flyOnce(page, h, name, () => ({ requests, pending }));
    await page.click('#mission-stop');
  }
  step('mission ended', { tilesetVisible: true });
  await ctx.close();
}

/** One fly-through at 10× real time; returns the flight snapshot, live counters and GLB requests. */
async function flyOnce(page, h, coding, recorded) {
  const { step, check, shot } = h;
  const canvas = page.locator('#viewer-canvas');
  await page.selectOption('#mission-timescale', '10');
  await page.click('#mission-fly');
  await h.waitInPage(page, 'the fly-through to download its second GLB', () => (window.navtiles.mission().flight?.glbRequests ?? 0) >= 2, null, 60000);
  const suffix = coding === 'browser' ? '' : `-${coding}`;
  await shot(page, `mission-flight${suffix}.png`);
  const flown = await h.waitInPage(page, 'the fly-through to finish', () => {
    const f = window.navtiles.mission().flight;
    if (f && f.error) return { error: f.error };
    return f && f.state === 'done' && document.querySelector('#mission-panel').dataset.flight === 'done' ? window.navtiles.mission() : null;
  }, null, 120000);
  check(!flown.error, `the fly-through failed: ${flown.error}`);
  await page.waitForTimeout(500);
  const { requests, pending } = recorded();
  await Promise.all(pending);
  const live = await rows(page, '#mission-live');
  await shot(page, `mission-flight-done${suffix}.png`);
  // the whole map framed: only what the fly-through holds is drawn
  await page.click('#reset-view');
  await page.waitForTimeout(800);
  await shot(page, `mission-flight-canvas${suffix}.png`, canvas);
  const render = await page.evaluate(() => window.navtiles.renderInfo());
  check(flown.flight.streamedMeshes > 0 && !flown.tilesetVisible, `streamed meshes ${flown.flight.streamedMeshes}, tileset visible ${flown.tilesetVisible}`);
  step(`mission flight ${coding}`, { flight: flown.flight, live, requests: [...requests], render, tilesetVisible: flown.tilesetVisible });
  return flown;
}
