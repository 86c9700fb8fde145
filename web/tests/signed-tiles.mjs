#!/usr/bin/env node
// The viewer against a server that signs tile URLs, in headless Chromium:
//
//   node web/tests/signed-tiles.mjs --url 'http://127.0.0.1:8000/?token=KEY' --map-id ID [--chromium PATH]
//
// Logs in through the link, waits until the map's tiles are loaded and drawn, and records every
// request of the page: method, URL, whether it sent an Authorization header, and the answer's status.
// Prints one JSON line {ok, tilesLoaded, pointsDrawn, loadErrors, requests, pageErrors}; the checks are the
// caller's (tests/test_signed_tiles.py).
import { parseArgs } from 'node:util';
import { chromium } from 'playwright-core';

const { values: args } = parseArgs({
  options: {
    url: { type: 'string' },
    'map-id': { type: 'string' },
    chromium: { type: 'string', default: '/usr/bin/chromium' },
    'timeout-s': { type: 'string', default: '120' },
  },
});
if (!args.url || !args['map-id']) {
  console.error('usage: signed-tiles.mjs --url http://HOST:PORT/?token=KEY --map-id ID [--chromium PATH]');
  process.exit(2);
}

const summary = { ok: false, requests: [], pageErrors: [], consoleErrors: [] };
const browser = await chromium.launch({
  executablePath: args.chromium,
  args: ['--headless=new', '--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
    '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-dev-shm-usage'],
});
try {
  const page = await (await browser.newContext({ viewport: { width: 1024, height: 700 } })).newPage();
  page.on('pageerror', (err) => summary.pageErrors.push(err.message));
  page.on('console', (msg) => {
    if (msg.type() === 'error') summary.consoleErrors.push(msg.text());
  });
  page.on('response', async (res) => {
    const req = res.request();
    const headers = await req.allHeaders();
    summary.requests.push({ method: req.method(), url: req.url(), auth: 'authorization' in headers, status: res.status() });
  });
  await page.goto(args.url);
  const deadline = Date.now() + Number(args['timeout-s']) * 1000;
  const mapId = args['map-id'];
  for (;;) {
    const state = await page.evaluate((id) => {
      const n = window.navtiles;
      if (!n || n.state !== 'viewing' || n.selectedMapId !== id) return null;
      return n.tilesLoaded > 0 && n.pointsDrawn > 0 && n.loadProgress === 1
        ? { tilesLoaded: n.tilesLoaded, pointsDrawn: n.pointsDrawn, loadErrors: n.loadErrors }
        : null;
    }, mapId);
    if (state) {
      Object.assign(summary, state);
      break;
    }
    if (Date.now() > deadline) throw new Error(`the map's tiles did not load within ${args['timeout-s']} s`);
    await page.waitForTimeout(250);
  }
  await page.waitForTimeout(1000); // requests still arriving (refinement) are recorded too
  summary.ok = true;
} catch (err) {
  summary.error = err instanceof Error ? err.message : String(err);
} finally {
  await browser.close().catch(() => {});
}
console.log(JSON.stringify(summary));
process.exit(summary.ok ? 0 : 1);
