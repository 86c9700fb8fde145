#!/usr/bin/env node
// End-to-end check of the viewer in headless Chromium against a running navtiles server.
//
//   node web/tests/e2e.mjs --url 'http://127.0.0.1:8000/?token=KEY' --out artifacts/browser
//
// Steps: a wrong key is refused with a message; the printed login link logs in (role shown,
// token removed from the address bar); the demo map's job succeeds in the list; its tiles load
// and the canvas shows a non-uniform picture; orbiting changes it; a bad upload shows the
// server's message; reload keeps the login; logout returns to the form.
// Prints one JSON summary line on stdout; exits 1 with the step that failed.
import { mkdirSync, writeFileSync } from 'node:fs';
import { join, resolve } from 'node:path';
import { parseArgs } from 'node:util';
import { chromium } from 'playwright-core';
import { changedFraction, decodePng, pixelStats } from './png.mjs';

const { values: args } = parseArgs({
  options: {
    url: { type: 'string' },
    out: { type: 'string', default: 'artifacts/browser' },
    chromium: { type: 'string', default: '/usr/bin/chromium' },
    'map-timeout-s': { type: 'string', default: '240' },
    'tiles-timeout-s': { type: 'string', default: '120' },
    width: { type: 'string', default: '1280' },
    height: { type: 'string', default: '800' },
  },
});

if (!args.url) {
  console.error('usage: e2e.mjs --url http://HOST:PORT/?token=KEY [--out DIR] [--chromium PATH]');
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

const summary = { ok: false, origin, steps: [], screenshots: [], consoleErrors: [], pageErrors: [], httpErrors: [] };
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
    await run(browser);
    summary.ok = true;
  } catch (err) {
    if (currentPage) await shot(currentPage, 'failure.png').catch(() => {});
    throw err;
  } finally {
    await browser.close().catch(() => {});
  }
}

async function run(browser) {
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
  const ctx = await browser.newContext({ viewport });
  const page = await ctx.newPage();
  currentPage = page;
  watchConsole(page, 'viewer', new Set([400, 413, 415, 422]));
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

  const map = await page.evaluate(
    async ([id, key]) => {
      const r = await fetch(`/api/maps/${id}`, { headers: { Authorization: `Bearer ${key}` } });
      return r.json();
    },
    [mapId, token],
  );
  check(map.state === 'ready' && typeof map.tileset_url === 'string', `GET /api/maps/${mapId} is not ready: ${JSON.stringify(map)}`);

  // 4. The viewer picks it and draws its tiles.
  const drawn = await waitInPage(
    page,
    'tiles loaded and points drawn for the ready map (navtiles.tilesLoaded > 0, pointsDrawn > 0, renderInfo().points > 0)',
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
  step('tiles drawn', drawn);
  // Let the refinement settle: every requested tile loaded, then two quiet frames.
  await waitInPage(page, 'tile loading to finish (navtiles.loadProgress === 1)', () => window.navtiles.loadProgress === 1, null, tilesTimeout);
  await page.waitForTimeout(1500);
  const settled = await page.evaluate(() => {
    const n = window.navtiles;
    return { tilesLoaded: n.tilesLoaded, pointsDrawn: n.pointsDrawn, render: n.renderInfo(), loadErrors: n.loadErrors };
  });
  check(settled.loadErrors.length === 0, `tile load errors: ${settled.loadErrors.join('; ')}`);
  check(settled.pointsDrawn <= map.points, `drew ${settled.pointsDrawn} points but the map has only ${map.points}`);
  step('tiles settled', settled);

  // 5. The map info panel shows the server's numbers.
  const infoPoints = await page.textContent('#map-info-facts [data-key="points"] dd');
  check(
    infoPoints.replace(/,/g, '') === String(map.points),
    `map info shows ${infoPoints} points, the API says ${map.points}`,
  );

  // 6. The canvas is a real picture of the point cloud.
  const canvas = page.locator('#viewer-canvas');
  const first = decodePng(await shot(page, 'canvas.png', canvas));
  const stats = pixelStats(first);
  await shot(page, 'viewer.png');
  step('canvas pixels', stats);
  check(stats.foregroundFraction >= 0.02, `only ${(stats.foregroundFraction * 100).toFixed(2)} % of canvas pixels differ from the background`);
  check(stats.distinctColors >= 20, `the canvas has only ${stats.distinctColors} distinct colours`);
  const bb = stats.bbox;
  check(
    bb && bb.x1 - bb.x0 >= 0.3 && bb.y1 - bb.y0 >= 0.3,
    `the drawn points cover too small a part of the view (bbox ${JSON.stringify(bb)}): the camera is not framed on the map`,
  );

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
    writeFileSync(join(outDir, 'summary.json'), JSON.stringify(summary, null, 2));
    console.log(JSON.stringify(summary));
  })
  .catch((err) => {
    summary.ok = false;
    summary.error = err instanceof Error ? err.message : String(err);
    summary.elapsed_s = Number(((Date.now() - started) / 1000).toFixed(2));
    try {
      mkdirSync(outDir, { recursive: true });
      writeFileSync(join(outDir, 'summary.json'), JSON.stringify(summary, null, 2));
    } catch {
      // the summary still goes to stdout
    }
    console.log(JSON.stringify(summary));
    console.error(`[e2e] FAILED: ${summary.error}`);
    process.exit(1);
  });
