// The globe scenario of e2e.mjs (`--scenario globe --map-id ID`): a georeferenced map's tileset in
// CesiumJS (globe.html), the second 3D Tiles client next to the viewer's 3d-tiles-renderer.
//
// Logs in through the printed link (the viewer stores the key), checks the map info panel links the
// map to the globe page (when the map's answer carries its CRS), opens globe.html?map=ID and waits for
// the tileset: loaded (tilesLoaded, allTilesLoaded fired), drawn (the last frame's statistics select
// tiles and issue draw commands), no tile failed. Then the same view without the tileset (the empty
// globe) is screenshotted to count the pixels the tileset changes. Every request the context makes
// is recorded; any to another host than the server's is aborted and reported (no Cesium ion, no
// imagery, no terrain). The summary carries the legend, the bounding sphere, the root transform and the
// timings for tests/test_browser_globe.py to check against pyproj.
import { decodePng } from './png.mjs';

/** Fraction of pixels differing by more than `tol` in a channel, and their bounding box (fractions). */
function diff(a, b, tol = 12) {
  let n = 0;
  let x0 = a.width;
  let y0 = a.height;
  let x1 = -1;
  let y1 = -1;
  for (let y = 0; y < a.height; y += 1) {
    for (let x = 0; x < a.width; x += 1) {
      const i = (y * a.width + x) * 4;
      if (Math.abs(a.rgba[i] - b.rgba[i]) > tol || Math.abs(a.rgba[i + 1] - b.rgba[i + 1]) > tol || Math.abs(a.rgba[i + 2] - b.rgba[i + 2]) > tol) {
        n += 1;
        x0 = Math.min(x0, x);
        y0 = Math.min(y0, y);
        x1 = Math.max(x1, x);
        y1 = Math.max(y1, y);
      }
    }
  }
  const bbox = x1 < 0 ? null : { x0: x0 / a.width, y0: y0 / a.height, x1: (x1 + 1) / a.width, y1: (y1 + 1) / a.height };
  return { fraction: n / (a.width * a.height), pixels: n, bbox };
}

export async function runGlobe(browser, h) {
  const { args, origin, tilesTimeout, step, check, waitInPage, shot, openLoggedIn, fetchMap } = h;
  const mapId = args['map-id'];
  const server = new URL(origin);
  const requests = { local: 0, leaving: [], failed: [], cancelled: [] };
  const { ctx, page } = await openLoggedIn(browser, 'globe', new Set());
  const isLocal = (url) => {
    if (url.startsWith('data:') || url.startsWith('blob:')) return true;
    const u = new URL(url);
    return u.hostname === '127.0.0.1' && u.port === server.port;
  };
  // Abort (and report) anything addressed elsewhere: this machine is offline, a stray request is a bug.
  await ctx.route(
    (url) => !isLocal(url.href),
    (route) => {
      requests.leaving.push(route.request().url());
      return route.abort('blockedbyclient');
    },
  );
  ctx.on('request', (req) => {
    if (isLocal(req.url())) requests.local += 1;
    else if (!requests.leaving.includes(req.url())) requests.leaving.push(req.url());
  });
  // CesiumJS cancels the requests of tiles a moving camera no longer needs (net::ERR_ABORTED): those
  // are counted apart; any other failure is one.
  ctx.on('requestfailed', (req) => {
    const why = req.failure()?.errorText ?? '';
    if (isLocal(req.url()) && why === 'net::ERR_ABORTED') requests.cancelled.push(req.url());
    else requests.failed.push(`${req.url()}: ${why}`);
  });

  const map = await fetchMap(page, mapId);
  check(map.state === 'ready', `map ${mapId} is ${map.state}`);

  // The viewer's map info links a georeferenced map to the globe page.
  await page.click(`#map-list li[data-map-id="${mapId}"] .map-name`);
  await waitInPage(page, `map ${mapId} shown in the map info panel`, (id) => document.querySelector('#map-info')?.dataset.mapId === id, mapId, 30000);
  const link = await page.evaluate(() => {
    const a = document.querySelector('#globe-link');
    const row = (k) => document.querySelector(`#map-info-facts [data-key="${k}"] dd`)?.textContent ?? null;
    return { href: a ? a.getAttribute('href') : null, crs: row('crs'), wgs84: row('origin_wgs84') };
  });
  const georeferenced = typeof map.crs === 'string' && Array.isArray(map.origin_wgs84);
  if (georeferenced) {
    check(link.href === `/globe.html?map=${encodeURIComponent(mapId)}`, `the viewer's globe link is ${link.href}`);
    check(link.crs === map.crs, `the map info shows CRS ${link.crs}, the API ${map.crs}`);
  } else {
    check(link.href === null, `a map without a CRS got a globe link ${link.href}`);
  }
  step('globe link', { ...link, georeferenced });

  // The globe page, opened as the link does (the key comes from the viewer's storage).
  const t0 = Date.now();
  await page.goto(`${origin}/globe.html?map=${encodeURIComponent(mapId)}`);
  const ready = await waitInPage(
    page,
    'the globe page to fly to the tileset and load its tiles (state ready, tilesLoaded, allTilesLoaded fired)',
    () => {
      const g = window.navtilesGlobe;
      if (!g) return null;
      if (g.state === 'error') return { error: g.error };
      return g.state === 'ready' && g.tilesLoaded && g.allTilesLoadedCount > 0 ? { frames: g.frames, firstAllTilesLoadedMs: g.firstAllTilesLoadedMs } : null;
    },
    null,
    tilesTimeout,
  );
  check(!ready.error, `the globe page failed: ${ready.error}`);
  const loadS = (Date.now() - t0) / 1000;
  const frame = await page.evaluate(() => window.navtilesGlobe.renderOnce());
  const drawn = await page.evaluate(() => {
    const g = window.navtilesGlobe;
    return { stats: g.stats(), tileErrors: g.tileErrors, tilesLoaded: g.tilesLoaded, frames: g.frames,
      allTilesLoadedCount: g.allTilesLoadedCount, boundingSphere: g.boundingSphere(), rootTransform: g.rootTransform(), transformOrigin: g.transformOrigin() };
  });
  check(drawn.tileErrors.length === 0, `tiles failed: ${drawn.tileErrors.join('; ')}`);
  check(drawn.stats.selected > 0 && drawn.stats.numberOfCommands > 0,
    `the tileset drew nothing in frame ${frame}: ${JSON.stringify(drawn.stats)}`);
  step('globe tiles', { load_s: loadS, frame, ...ready, ...drawn });

  // What the tileset adds to the picture: the same view with and without it.
  const canvas = page.locator('#globe canvas');
  const withTiles = decodePng(await shot(page, 'globe-canvas.png', canvas));
  await page.evaluate(() => window.navtilesGlobe.setTilesetShown(false));
  const empty = decodePng(await shot(page, 'globe-empty.png', canvas));
  await page.evaluate(() => window.navtilesGlobe.setTilesetShown(true));
  const again = decodePng(await shot(page, 'globe-canvas-again.png', canvas));
  const tilesetPixels = diff(withTiles, empty);
  const repeat = diff(withTiles, again);
  step('globe pixels', { tileset: tilesetPixels, repeat, size: [withTiles.width, withTiles.height] });
  check(tilesetPixels.fraction >= 0.01, `the tileset changes only ${(tilesetPixels.fraction * 100).toFixed(2)} % of the globe's pixels`);

  const legend = await page.evaluate(() => Object.fromEntries(
    [...document.querySelectorAll('#globe-facts .info-row')].map((r) => [r.dataset.key, r.querySelector('dd').textContent])));
  const status = await page.evaluate(() => document.querySelector('#globe-status')?.textContent ?? null);
  await shot(page, 'globe.png');
  step('globe legend', { legend, status, title: await page.title() });

  step('globe requests', requests);
  check(requests.leaving.length === 0, `requests left the machine: ${requests.leaving.join(', ')}`);
  check(requests.failed.length === 0, `requests failed: ${requests.failed.join(', ')}`);
  await ctx.close();
  check(h.summary.pageErrors.length === 0, `uncaught page errors: ${h.summary.pageErrors.join(' | ')}`);
  check(h.summary.consoleErrors.length === 0, `console errors: ${h.summary.consoleErrors.join(' | ')}`);
}
