#!/usr/bin/env node
// End-to-end check of the viewer in headless Chromium against a running navtiles server.
//
//   node web/tests/e2e.mjs --url 'http://127.0.0.1:8000/?token=KEY' --out artifacts/browser
//
// Steps: a wrong key is refused with a message; the printed login link logs in (role shown,
// token removed from the address bar); the demo map's job succeeds in the list; its tiles load
// and the canvas shows a non-uniform picture; orbiting changes it; a bad upload shows the
// server's message; reload keeps the login; logout returns to the form. Other scenarios:
// `upload` (a real cloud through the form), `ops` (ops.mjs), `planes` and `planes-real` (planes.mjs),
// `cells` (cells.mjs), `mission` (mission.mjs), `tours` (tours.mjs),
// `localize` (localize.mjs), `routes` (routes.mjs), `globe` (globe.mjs: the map in CesiumJS).
// Prints one JSON summary line on stdout; exits 1 with the step that failed.
import { mkdirSync, writeFileSync } from 'node:fs';
import { join, resolve } from 'node:path';
import { parseArgs } from 'node:util';
import { chromium } from 'playwright-core';
import { runOps } from './ops.mjs';
import { runCells } from './cells.mjs';
import { runGlobe } from './globe.mjs';
import { runLocalize } from './localize.mjs';
import { runMission } from './mission.mjs';
import { runRoutes } from './routes.mjs';
import { runTours } from './tours.mjs';
import { runPlanes, runPlanesReal } from './planes.mjs';
import { changedFraction, decodePng, pixelStats } from './png.mjs';

const { values: args } = parseArgs({
  options: {
    url: { type: 'string' },
    out: { type: 'string', default: 'artifacts/browser' },
    chromium: { type: 'string', default: '/usr/bin/chromium' },
    scenario: { type: 'string', default: 'viewer' },
    upload: { type: 'string' },
    units: { type: 'string' },
    'map-timeout-s': { type: 'string', default: '240' },
    'acoustic-sensor': { type: 'string' },
    'radiation-sensor': { type: 'string' },
    audio: { type: 'string' },
    'tiles-timeout-s': { type: 'string', default: '120' },
    'map-id': { type: 'string' },
    'event-id': { type: 'string' },
    width: { type: 'string', default: '1280' },
    height: { type: 'string', default: '800' },
  },
});

const badOps = args.scenario === 'ops' && (!args['acoustic-sensor'] || !args['radiation-sensor'] || !args.audio);
const badPlanes = ['planes-real', 'cells', 'mission', 'tours', 'localize', 'routes', 'globe'].includes(args.scenario) && !args['map-id'];
const scenarios = ['viewer', 'upload', 'ops', 'planes', 'planes-real', 'cells', 'mission', 'tours', 'localize', 'routes', 'globe'];
if (!args.url || !scenarios.includes(args.scenario) || (args.scenario === 'upload' && !args.upload) || badOps || badPlanes) {
  console.error(
    'usage: e2e.mjs --url http://HOST:PORT/?token=KEY [--out DIR] [--chromium PATH]\n' +
      '               [--scenario viewer | --scenario upload --upload FILE [--units m|ft|us-ft]\n' +
      '                | --scenario ops --acoustic-sensor ID --radiation-sensor ID --audio WAV\n' +
      '                | --scenario planes [--map-id ID] | --scenario planes-real --map-id ID\n' +
      '                | --scenario cells --map-id ID | --scenario mission --map-id ID | --scenario tours --map-id ID\n' +
      '                | --scenario localize --map-id ID | --scenario routes --map-id ID [--event-id ID]\n' +
      '                | --scenario globe --map-id ID]',
  );
  process.exit(2);
}

const loginUrl = new URL(args.url);
const token = loginUrl.searchParams.get('token');
if (!token) {
  console.error(`--url must carry ?token=KEY, got ${args.url}`);
  process.exit(2);
}
const origin = loginUrl.origin;
const outDir = resolve(args.out);
const mapTimeout = Number(args['map-timeout-s']) * 1000;
const tilesTimeout = Number(args['tiles-timeout-s']) * 1000;
const viewport = { width: Number(args.width), height: Number(args.height) };

const summary = { ok: false, scenario: args.scenario, origin, steps: [], screenshots: [], consoleErrors: [], pageErrors: [], httpErrors: [] };
const started = Date.now();

function step(name, data = {}) {
  const entry = { step: name, t_s: Number(((Date.now() - started) / 1000).toFixed(2)), ...data };
  summary.steps.push(entry);
  console.error(`[e2e] ${entry.t_s.toFixed(1)} s  ${name} ${Object.keys(data).length ? JSON.stringify(data) : ''}`);
}

class E2EError extends Error {}

/** The page the current step drives, screenshotted as failure.png when a step fails. */
let currentPage = null;

function check(cond, message) {
  if (!cond) throw new E2EError(message);
}

/** Wait for `fn` (run in the page) to return a truthy value; on timeout name what was awaited. */
async function waitInPage(page, what, fn, arg, timeout) {
  try {
    const handle = await page.waitForFunction(fn, arg, { timeout, polling: 250 });
    return await handle.jsonValue();
  } catch (err) {
    const state = await page
      .evaluate(() => {
        const n = window.navtiles;
        return n
          ? {
              state: n.state,
              selectedMapId: n.selectedMapId,
              tilesLoaded: n.tilesLoaded,
              pointsDrawn: n.pointsDrawn,
              loadErrors: n.loadErrors,
              list: [...document.querySelectorAll('#map-list li')].map((li) => li.textContent),
            }
          : null;
      })
      .catch(() => null);
    throw new E2EError(
      `timed out after ${(timeout / 1000).toFixed(0)} s waiting for ${what}; viewer state: ${JSON.stringify(state)}` +
        ` (${err instanceof Error ? err.message.split('\n')[0] : err})`,
    );
  }
}

async function shot(page, name, locator) {
  const path = join(outDir, name);
  const buf = await (locator ?? page).screenshot({ path, animations: 'disabled' });
  summary.screenshots.push(path);
  return buf;
}

function watchConsole(page, label, allowedStatuses) {
  page.on('pageerror', (err) => summary.pageErrors.push(`${label}: ${err.message}`));
  page.on('response', (res) => {
    if (res.status() >= 400) summary.httpErrors.push(`${label}: ${res.status()} ${res.request().method()} ${res.url()}`);
  });
  page.on('console', (msg) => {
    if (msg.type() !== 'error') return;
    const text = msg.text();
    const m = /status of (\d{3})/.exec(text);
    if (m && allowedStatuses.has(Number(m[1]))) return;
    summary.consoleErrors.push(`${label}: ${text}`);
  });
}

async function main() {
  mkdirSync(outDir, { recursive: true });
  const browser = await chromium.launch({
    executablePath: args.chromium,
    headless: true,
    args: [
      '--headless=new',
      '--no-sandbox',
      '--use-angle=swiftshader',
      '--enable-unsafe-swiftshader',
      '--ignore-gpu-blocklist',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
      '--no-first-run',
      '--disable-dev-shm-usage',
      // playwright starts Chromium with a fresh temporary --user-data-dir of its own.
    ],
  });
  try {
    if (args.scenario === 'upload') await runUpload(browser, resolve(args.upload));
    else if (args.scenario === 'ops') {
      await runOps(browser, {
        args, origin, token, viewport, tilesTimeout, summary, step, check, waitInPage, shot, watchConsole,
        openLoggedIn, waitForTiles, setPage: (p) => { currentPage = p; },
      });
    } else if (args.scenario === 'planes' || args.scenario === 'planes-real') {
      const helpers = { args, origin, token, viewport, tilesTimeout, mapTimeout, summary, step, check, waitInPage, shot, openLoggedIn, waitForTiles, fetchMap };
      await (args.scenario === 'planes' ? runPlanes : runPlanesReal)(browser, helpers);
    } else if (args.scenario === 'cells') {
      await runCells(browser, { args, origin, token, viewport, tilesTimeout, mapTimeout, summary, step, check, waitInPage, shot, openLoggedIn, waitForTiles, fetchMap });
    } else if (args.scenario === 'mission') {
      await runMission(browser, { args, origin, token, viewport, tilesTimeout, mapTimeout, summary, step, check, waitInPage, shot, openLoggedIn, waitForTiles, fetchMap });
    } else if (args.scenario === 'tours') {
      await runTours(browser, { args, origin, token, viewport, tilesTimeout, mapTimeout, summary, step, check, waitInPage, shot, openLoggedIn, waitForTiles, fetchMap });
    } else if (args.scenario === 'routes') {
      await runRoutes(browser, { args, origin, token, viewport, tilesTimeout, mapTimeout, summary, step, check, waitInPage, shot, openLoggedIn, waitForTiles, fetchMap });
    } else if (args.scenario === 'globe') {
      await runGlobe(browser, { args, origin, token, viewport, tilesTimeout, mapTimeout, summary, step, check, waitInPage, shot, openLoggedIn, waitForTiles, fetchMap });
    } else if (args.scenario === 'localize') {
      await runLocalize(browser, { args, origin, token, viewport, tilesTimeout, mapTimeout, summary, step, check, waitInPage, shot, openLoggedIn, waitForTiles, fetchMap });
    } else await runViewer(browser);
    summary.ok = true;
  } catch (err) {
    if (currentPage) await shot(currentPage, 'failure.png').catch(() => {});
    throw err;
  } finally {
    await browser.close().catch(() => {});
  }
}

/**
 * A new browser context logged in through the printed link; checks the role is shown.
 * `beforeGoto(page)` may watch the page before it loads.
 */
async function openLoggedIn(browser, label, allowedStatuses, beforeGoto = null) {
  const ctx = await browser.newContext({ viewport });
  const page = await ctx.newPage();
  currentPage = page;
  watchConsole(page, label, allowedStatuses);
  if (beforeGoto) beforeGoto(page);
  await page.goto(args.url);
  const role = await waitInPage(
    page,
    'the role shown after the token login',
    () => document.querySelector('#role')?.textContent?.trim() || null,
    null,
    30000,
  );
  check(['admin', 'operator', 'ingest'].includes(role), `unexpected role text ${JSON.stringify(role)}`);
  check(!new URL(page.url()).searchParams.has('token'), `the token stayed in the address bar: ${page.url()}`);
  check(
    (await page.evaluate(() => window.localStorage.getItem('navtiles.token'))) === token,
    'the token from the login link was not stored',
  );
  return { ctx, page, role };
}

/** Wait until the shown map has drawn points and all requested tiles arrived; returns the stats. */
async function waitForTiles(page, mapId) {
  const drawn = await waitInPage(
    page,
    `tiles loaded and points drawn for map ${mapId} (navtiles.tilesLoaded > 0, pointsDrawn > 0, renderInfo().points > 0)`,
    (id) => {
      const n = window.navtiles;
      const info = n.renderInfo();
      return n.state === 'viewing' && n.selectedMapId === id && n.tilesLoaded > 0 && n.pointsDrawn > 0 && info && info.points > 0
        ? { tilesLoaded: n.tilesLoaded, pointsDrawn: n.pointsDrawn, renderPoints: info.points }
        : null;
    },
    mapId,
    tilesTimeout,
  );
  // Let the refinement settle: every requested tile loaded, then a quiet moment.
  await waitInPage(page, 'tile loading to finish (navtiles.loadProgress === 1)', () => window.navtiles.loadProgress === 1, null, tilesTimeout);
  await page.waitForTimeout(1500);
  const settled = await page.evaluate(() => {
    const n = window.navtiles;
    return { tilesLoaded: n.tilesLoaded, pointsDrawn: n.pointsDrawn, render: n.renderInfo(), loadErrors: n.loadErrors };
  });
  check(settled.loadErrors.length === 0, `tile load errors: ${settled.loadErrors.join('; ')}`);
  return { drawn, settled };
}

/** Screenshot the canvas and check it shows a framed, non-uniform picture. */
async function checkCanvas(page, name) {
  const buf = await shot(page, name, page.locator('#viewer-canvas'));
  const img = decodePng(buf);
  const stats = pixelStats(img);
  check(stats.foregroundFraction >= 0.02, `${name}: only ${(stats.foregroundFraction * 100).toFixed(2)} % of canvas pixels differ from the background`);
  check(stats.distinctColors >= 20, `${name}: the canvas has only ${stats.distinctColors} distinct colours`);
  const bb = stats.bbox;
  check(
    bb && bb.x1 - bb.x0 >= 0.3 && bb.y1 - bb.y0 >= 0.3,
    `${name}: the drawn points cover too small a part of the view (bbox ${JSON.stringify(bb)}): the camera is not framed on the map`,
  );
  return { img, stats };
}

/** GET /api/maps/{id} from the test itself (not the page, so it adds nothing to the page's console). */
async function fetchMap(page, mapId) {
  const r = await page.context().request.get(`${origin}/api/maps/${mapId}`, { headers: { Authorization: `Bearer ${token}` } });
  check(r.ok(), `GET /api/maps/${mapId} answered ${r.status()}`);
  return r.json();
}

/** Upload a real point cloud through the form, follow its build, view it, then delete it. */
async function runUpload(browser, file) {
  const { ctx, page, role } = await openLoggedIn(browser, 'upload', new Set());
  check(role === 'admin', `uploading needs an admin key, the login link's key has role ${role}`);
  await waitInPage(page, 'the map list to load', () => window.navtiles.state !== 'login' && document.querySelector('#map-list') !== null, null, 30000);
  const before = await page.$$eval('#map-list li', (els) => els.map((e) => e.dataset.mapId));
  const name = `upload ${file.split('/').pop()}`;
  await page.setInputFiles('#upload-file', file);
  await page.fill('#upload-name', name);
  if (args.units) await page.selectOption('#upload-units', args.units);
  const t0 = Date.now();
  await page.click('#upload-submit');
  step('upload sent', { file, name, units: args.units ?? null });

  // The 202 gives a map id; the new row appears, highlighted, with its job's progress.
  const mapId = await waitInPage(
    page,
    'the uploaded map to appear in the list',
    (known) => {
      const li = [...document.querySelectorAll('#map-list li.highlight')].find((e) => !known.includes(e.dataset.mapId));
      return li ? li.dataset.mapId : null;
    },
    before,
    60000,
  );
  const seen = new Set();
  const timer = setInterval(() => {
    page
      .evaluate(
        (id) => ({
          row: document.querySelector(`#map-list li[data-map-id="${id}"] .job-stage`)?.textContent ?? null,
          form: document.querySelector('#upload-status')?.textContent ?? null,
        }),
        mapId,
      )
      .then((r) => {
        if (r.row) seen.add(r.row);
        if (r.form) seen.add(`form: ${r.form}`);
      })
      .catch(() => {});
  }, 250);
  try {
    await waitInPage(
      page,
      `uploaded map ${mapId} to be ready with its job succeeded`,
      (id) => {
        const li = document.querySelector(`#map-list li[data-map-id="${id}"]`);
        if (li && li.dataset.state === 'failed') return { failed: li.textContent };
        return li && li.dataset.state === 'ready' && li.dataset.jobState === 'succeeded' ? { ok: true } : null;
      },
      mapId,
      mapTimeout,
    ).then((r) => check(!r.failed, `the uploaded map failed to build: ${r.failed}`));
  } finally {
    clearInterval(timer);
  }
  const formStatus = await page.textContent('#upload-status');
  check(/is ready/.test(formStatus), `the upload form does not report the map ready: ${formStatus}`);
  const map = await fetchMap(page, mapId);
  step('upload built', {
    mapId,
    build_s: (Date.now() - t0) / 1000,
    points: map.points,
    units: map.units,
    size_m: [0, 1, 2].map((i) => map.bounds.max[i] - map.bounds.min[i]),
    seen: [...seen],
  });

  // The demo map stays shown until the user picks the new one.
  await page.click(`#map-list li[data-map-id="${mapId}"] .map-name`);
  const tiles = await waitForTiles(page, mapId);
  check(tiles.settled.pointsDrawn <= map.points, `drew ${tiles.settled.pointsDrawn} points of a ${map.points}-point map`);
  const { stats } = await checkCanvas(page, 'upload-canvas.png');
  await shot(page, 'upload-viewer.png');
  const sizeShown = await page.textContent('#map-info-facts [data-key="size"] dd');
  step('upload viewed', { ...tiles.settled, sizeShown, canvas: stats });

  // Height colouring redraws the same points in other colours.
  const before2 = decodePng(await page.locator('#viewer-canvas').screenshot());
  await page.selectOption('#color-mode', 'height');
  await page.waitForTimeout(800);
  const height = await checkCanvas(page, 'upload-canvas-height.png');
  step('height colours', { changedFraction: changedFraction(before2, height.img), canvas: height.stats });

  // Delete: two clicks; the row goes and the view returns to another ready map (or none).
  const del = page.locator(`#map-list li[data-map-id="${mapId}"] .map-delete`);
  await del.click();
  await del.click();
  await waitInPage(page, `map ${mapId} to leave the list after delete`, (id) => !document.querySelector(`#map-list li[data-map-id="${id}"]`), mapId, 30000);
  const after = await page.evaluate(() => ({ state: window.navtiles.state, selected: window.navtiles.selectedMapId }));
  check(after.selected !== mapId, 'the deleted map is still selected');
  const gone = (await ctx.request.get(`${origin}/api/maps/${mapId}`, { headers: { Authorization: `Bearer ${token}` } })).status();
  check(gone === 404, `GET /api/maps/${mapId} answers ${gone} after delete, expected 404`);
  step('upload deleted', after);
  await ctx.close();
  check(summary.pageErrors.length === 0, `uncaught page errors: ${summary.pageErrors.join(' | ')}`);
  check(summary.consoleErrors.length === 0, `console errors: ${summary.consoleErrors.join(' | ')}`);
}

async function runViewer(browser) {
  // 1. A wrong key: refused with the server's message, the form stays.
  {
    const ctx = await browser.newContext({ viewport });
    const page = await ctx.newPage();
    currentPage = page;
    watchConsole(page, 'bad-login', new Set([401]));
    await page.goto(`${origin}/?token=not-a-valid-key-${Date.now()}`);
    const message = await waitInPage(
      page,
      'the login error for a wrong key',
      () => {
        const e = document.querySelector('#login-error');
        return e && !e.hidden && e.textContent.trim().length > 0 ? e.textContent.trim() : null;
      },
      null,
      30000,
    );
    check(await page.locator('#login-form').isVisible(), 'the login form is not visible after a wrong key');
    check((await page.evaluate(() => window.navtiles.state)) === 'login', 'navtiles.state is not "login" after a wrong key');
    check(!new URL(page.url()).searchParams.has('token'), `the token stayed in the address bar: ${page.url()}`);
    const stored = await page.evaluate(() => window.localStorage.getItem('navtiles.token'));
    check(stored === null, 'a refused key was kept in localStorage');
    await shot(page, 'login-error.png');
    step('wrong key refused', { message });

    // The form itself: typing the right key logs in.
    await page.fill('#login-key', token);
    await page.click('#login-submit');
    const role = await waitInPage(
      page,
      'the role after typing the key into the form',
      () => document.querySelector('#role')?.textContent?.trim() || null,
      null,
      30000,
    );
    step('form login', { role });
    await ctx.close();
  }

  // 2. The printed login link.
  const { ctx, page, role } = await openLoggedIn(browser, 'viewer', new Set([400, 413, 415, 422]));
  step('token login', { role, url: page.url() });

  // 3. The demo map builds: record the stages the list shows on the way.
  const seenStages = new Set();
  const stageTimer = setInterval(() => {
    page
      .evaluate(() => [...document.querySelectorAll('#map-list .job-stage')].map((e) => e.textContent))
      .then((list) => list.forEach((s) => seenStages.add(s)))
      .catch(() => {});
  }, 500);
  let mapId;
  try {
    mapId = await waitInPage(
      page,
      "a map whose job shows 'succeeded' and whose state is 'ready' in the list",
      () => {
        const li = document.querySelector('#map-list li[data-state="ready"][data-job-state="succeeded"]');
        return li ? li.dataset.mapId : null;
      },
      null,
      mapTimeout,
    );
  } finally {
    clearInterval(stageTimer);
  }
  const failed = await page.$$eval('#map-list li[data-state="failed"]', (els) => els.map((e) => e.textContent));
  check(failed.length === 0, `maps failed to build: ${failed.join(' | ')}`);
  step('demo map ready', { mapId, stagesSeen: [...seenStages] });

  const map = await fetchMap(page, mapId);
  check(map.state === 'ready' && typeof map.tileset_url === 'string', `GET /api/maps/${mapId} is not ready: ${JSON.stringify(map)}`);

  // 4. The viewer picks it and draws its tiles.
  const { drawn, settled } = await waitForTiles(page, mapId);
  step('tiles drawn', drawn);
  check(settled.pointsDrawn <= map.points, `drew ${settled.pointsDrawn} points but the map has only ${map.points}`);
  step('tiles settled', settled);

  // 5. The map info panel shows the server's numbers.
  const infoPoints = await page.textContent('#map-info-facts [data-key="points"] dd');
  check(
    infoPoints.replace(/,/g, '') === String(map.points),
    `map info shows ${infoPoints} points, the API says ${map.points}`,
  );

  // 6. The canvas is a real picture of the point cloud, framed on the map.
  const canvas = page.locator('#viewer-canvas');
  const { img: first, stats } = await checkCanvas(page, 'canvas.png');
  await shot(page, 'viewer.png');
  step('canvas pixels', stats);

  // 7. Orbiting redraws a different picture; "Reset view" returns to the framed view.
  const box = await canvas.boundingBox();
  const cx = box.x + box.width / 2;
  const cy = box.y + box.height / 2;
  const frameBefore = (await page.evaluate(() => window.navtiles.renderInfo())).frame;
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  for (let i = 1; i <= 10; i += 1) await page.mouse.move(cx + i * 20, cy + i * 4);
  await page.mouse.up();
  await page.waitForTimeout(1200);
  const orbited = decodePng(await shot(page, 'canvas-orbited.png', canvas));
  const frameAfter = (await page.evaluate(() => window.navtiles.renderInfo())).frame;
  const change = changedFraction(first, orbited);
  step('orbit', { framesDrawn: frameAfter - frameBefore, changedFraction: change });
  check(frameAfter > frameBefore, 'dragging on the canvas drew no new frame');
  check(change >= 0.01, `orbiting changed only ${(change * 100).toFixed(2)} % of the pixels`);
  await page.click('#reset-view');
  await page.waitForTimeout(1200);
  const reset = decodePng(await shot(page, 'canvas-reset.png', canvas));
  const resetChange = changedFraction(first, reset);
  step('reset view', { changedFraction: resetChange });
  check(resetChange < 0.01, `"Reset view" did not return to the framed view (${(resetChange * 100).toFixed(2)} % of pixels differ)`);

  // 7b. Resizing the window resizes the canvas and redraws.
  await page.setViewportSize({ width: 1000, height: 640 });
  const resized = await waitInPage(
    page,
    'the canvas to follow the window size',
    () => {
      const c = document.querySelector('#viewer-canvas');
      const v = document.querySelector('#viewport');
      const dpr = window.devicePixelRatio || 1;
      return c && c.width === Math.round(v.clientWidth * dpr) && c.height === Math.round(v.clientHeight * dpr)
        ? { canvasPx: [c.width, c.height], viewportPx: [v.clientWidth, v.clientHeight] }
        : null;
    },
    null,
    10000,
  );
  await page.waitForTimeout(500);
  const small = await checkCanvas(page, 'canvas-resized.png');
  step('resize', { ...resized, canvas: small.stats });
  await page.setViewportSize(viewport);

  // 8. A file that is not a point cloud: the server's 4xx message is shown.
  if (role === 'admin') {
    await page.setInputFiles('#upload-file', {
      name: 'not-a-cloud.xyz',
      mimeType: 'text/plain',
      buffer: Buffer.from('this is not a point cloud\nat all\n'),
    });
    await page.fill('#upload-name', 'bad upload');
    await page.click('#upload-submit');
    const upload = await waitInPage(
      page,
      "the upload error message (#upload-status[data-status='error'])",
      () => {
        const s = document.querySelector('#upload-status');
        return s && s.dataset.status === 'error' ? { message: s.textContent, code: s.dataset.code ?? null } : null;
      },
      null,
      30000,
    );
    check(upload.code && upload.code !== 'network_error', `the upload failed without a server error code: ${JSON.stringify(upload)}`);
    await shot(page, 'upload-error.png', page.locator('#upload-panel'));
    const names = await page.$$eval('#map-list .map-name', (els) => els.map((e) => e.textContent));
    check(!names.includes('bad upload'), 'a refused upload appeared in the map list');
    step('bad upload refused', upload);
  } else {
    step('bad upload skipped', { reason: `the login link's key has role ${role}, uploads need admin` });
  }

  // 9. Reload: the stored key logs in again without the link.
  await page.goto(`${origin}/`);
  await waitInPage(page, 'the role after a reload (stored key)', () => document.querySelector('#role')?.textContent?.trim() || null, null, 30000);
  await waitInPage(page, 'the map view after a reload', (id) => window.navtiles.state === 'viewing' && window.navtiles.selectedMapId === id, mapId, tilesTimeout);
  step('reload keeps login');

  // 10. Logout returns to the form and forgets the key.
  await page.click('#logout');
  await waitInPage(page, 'the login form after logout', () => window.navtiles.state === 'login' && !document.querySelector('#login').hidden, null, 10000);
  check((await page.evaluate(() => window.localStorage.getItem('navtiles.token'))) === null, 'logout kept the key in localStorage');
  step('logout');
  await ctx.close();

  check(summary.pageErrors.length === 0, `uncaught page errors: ${summary.pageErrors.join(' | ')}`);
  check(summary.consoleErrors.length === 0, `console errors: ${summary.consoleErrors.join(' | ')}`);
}

main()
  .then(() => {
    summary.elapsed_s = Number(((Date.now() - started) / 1000).toFixed(2));
    writeFileSync(join(outDir, `summary-${args.scenario}.json`), JSON.stringify(summary, null, 2));
    console.log(JSON.stringify(summary));
  })
  .catch((err) => {
    summary.ok = false;
    summary.error = err instanceof Error ? err.message : String(err);
    summary.elapsed_s = Number(((Date.now() - started) / 1000).toFixed(2));
    try {
      mkdirSync(outDir, { recursive: true });
      writeFileSync(join(outDir, `summary-${args.scenario}.json`), JSON.stringify(summary, null, 2));
    } catch {
      // the summary still goes to stdout
    }
    console.log(JSON.stringify(summary));
    console.error(`[e2e] FAILED: ${summary.error}`);
    process.exit(1);
  });
