// The planes scenarios of e2e.mjs.
//
// `--scenario planes` (a built map, the demo city by default): the storage panel shows the map's
// report; the meshes are coloured by feature (the same feature in the same colour at every LOD,
// non-planar pieces grey; the canvas really shows several hues, the shaded look none); forcing
// each LOD draws exactly that level's faces and features as the storage report counts them
// (fine > medium > coarse); a click on a plane's projected position shows its descriptor from
// GET /api/maps/{id}/planes (fetched once), highlights it and outlines it; a click on the
// background clears it.
//
// `--scenario planes-real --map-id ID` (an uploaded real cloud): the map is shown with its planes
// coloured; triangles are drawn; screenshots.
import { decodePng } from './png.mjs';

const LEVELS = ['coarse', 'medium', 'fine'];
const BACKGROUND = [0x1b, 0x1f, 0x24];

/** Hue statistics of a canvas screenshot: foreground pixels, the saturated share, hue bins (of 12) holding ≥ 0.3 % of the foreground. */
export function hueStats(img) {
  const p = img.rgba;
  const bins = new Array(12).fill(0);
  let fg = 0;
  let saturated = 0;
  for (let i = 0; i < p.length; i += 4) {
    const r = p[i];
    const g = p[i + 1];
    const b = p[i + 2];
    if (Math.abs(r - BACKGROUND[0]) <= 6 && Math.abs(g - BACKGROUND[1]) <= 6 && Math.abs(b - BACKGROUND[2]) <= 6) continue;
    fg += 1;
    const max = Math.max(r, g, b);
    const min = Math.min(r, g, b);
    if (max < 50 || (max - min) / max < 0.35) continue;
    saturated += 1;
    const d = max - min;
    let h = max === r ? (g - b) / d : max === g ? 2 + (b - r) / d : 4 + (r - g) / d;
    h = ((h / 6) % 1 + 1) % 1;
    bins[Math.min(11, Math.floor(h * 12))] += 1;
  }
  const used = bins.filter((n) => fg > 0 && n >= 0.003 * fg).length;
  return { foreground: fg, saturatedFraction: fg ? saturated / fg : 0, hueBins: used, bins };
}

/** Signed area and centroid of a closed xy polygon ([[x, y, z], ...]). */
function polygonCentroid(ring) {
  let a = 0;
  let cx = 0;
  let cy = 0;
  for (let i = 0, j = ring.length - 1; i < ring.length; j = i, i += 1) {
    const [x0, y0] = ring[j];
    const [x1, y1] = ring[i];
    const c = x0 * y1 - x1 * y0;
    a += c;
    cx += (x0 + x1) * c;
    cy += (y0 + y1) * c;
  }
  a /= 2;
  return Math.abs(a) < 1e-9 ? null : { area: a, x: cx / (6 * a), y: cy / (6 * a) };
}

function insideRing(ring, x, y) {
  let inside = false;
  for (let i = 0, j = ring.length - 1; i < ring.length; j = i, i += 1) {
    const [xi, yi] = ring[i];
    const [xj, yj] = ring[j];
    if (yi > y !== yj > y && x < ((xj - xi) * (y - yi)) / (yj - yi) + xi) inside = !inside;
  }
  return inside;
}

function distanceToRing(ring, x, y) {
  let best = Infinity;
  for (let i = 0, j = ring.length - 1; i < ring.length; j = i, i += 1) {
    const [ax, ay] = ring[j];
    const [bx, by] = ring[i];
    const dx = bx - ax;
    const dy = by - ay;
    const len2 = dx * dx + dy * dy;
    const t = len2 > 0 ? Math.max(0, Math.min(1, ((x - ax) * dx + (y - ay) * dy) / len2)) : 0;
    best = Math.min(best, Math.hypot(ax + t * dx - x, ay + t * dy - y));
  }
  return best;
}

/**
 * Points to click on: roofs (near-horizontal planes) from the highest down, each at its outline's
 * centroid when that lies inside the outline, outside its holes and at least `clearance` metres
 * from every ring, lifted onto the plane (normal · p + offset = 0).
 */
export function clickTargets(planes, clearance) {
  const out = [];
  for (const p of planes) {
    const [nx, ny, nz] = p.normal;
    if (nz < 0.9 || p.boundary.length < 3) continue;
    const c = polygonCentroid(p.boundary);
    if (!c || !insideRing(p.boundary, c.x, c.y)) continue;
    const holes = p.holes ?? [];
    if (holes.some((h) => h.length >= 3 && insideRing(h, c.x, c.y))) continue;
    const clear = Math.min(distanceToRing(p.boundary, c.x, c.y), ...holes.map((h) => distanceToRing(h, c.x, c.y)));
    if (clear < clearance) continue;
    const z = -(nx * c.x + ny * c.y + p.offset) / nz;
    out.push({ id: p.id, point: [c.x, c.y, z], clearance: clear });
  }
  // The highest roofs first: nothing of the map is in front of them seen from above.
  out.sort((a, b) => b.point[2] - a.point[2]);
  return out;
}

/** "296.1 KiB" → bytes (approximately), "812 B" → 812. */
function parseBytes(text) {
  const m = /^([\d.]+)\s*(B|KiB|MiB|GiB)$/.exec(text.trim());
  if (!m) return NaN;
  return Number(m[1]) * 1024 ** ['B', 'KiB', 'MiB', 'GiB'].indexOf(m[2]);
}

function intText(text) {
  return Number(String(text).replace(/,/g, ''));
}

function meshes(page) {
  return page.evaluate(() => ({ m: window.navtiles.meshes(), info: window.navtiles.renderInfo(), loadProgress: window.navtiles.loadProgress }));
}

/** Force one LOD (or auto) and wait until the map draws only that level with every tile loaded. */
async function forceLod(page, h, lod) {
  await page.selectOption('#lod-mode', lod);
  const now = await page.evaluate(() => ({ lodMode: window.navtiles.lodMode, byLod: window.navtiles.meshes()?.byLod, loadProgress: window.navtiles.loadProgress }));
  await h.waitInPage(
    page,
    `the whole map drawn at LOD ${lod} (navtiles.meshes().byLod, loadProgress 1; right after the switch: ${JSON.stringify(now)})`,
    (level) => {
      const n = window.navtiles;
      const m = n.meshes();
      if (!m || n.lodMode !== level || n.loadProgress !== 1 || m.faces === 0) return null;
      if (level === 'auto') return true;
      return Object.entries(m.byLod).every(([k, v]) => (k === level ? v > 0 : v === 0)) ? true : null;
    },
    lod,
    h.tilesTimeout,
  );
  // Let a last frame be drawn with the final set of tiles, then read the numbers twice: they must be stable.
  await page.waitForTimeout(600);
  const a = await meshes(page);
  await page.waitForTimeout(400);
  const b = await meshes(page);
  h.check(a.m.faces === b.m.faces && a.info.triangles === b.info.triangles, `LOD ${lod}: the drawn faces still change (${a.m.faces} → ${b.m.faces})`);
  return b;
}

/** Read the storage table: {row: {col: {text, value}}}. */
function readStorage(page) {
  return page.evaluate(() => {
    const out = {};
    for (const tr of document.querySelectorAll('#storage-table tbody tr')) {
      const row = {};
      for (const td of tr.querySelectorAll('td')) row[td.dataset.col] = { text: td.textContent, value: td.dataset.value ?? null };
      out[tr.dataset.row] = row;
    }
    return out;
  });
}

function checkStorageTable(h, table, storage) {
  const { check } = h;
  const expect = {
    cloud: { elements: storage.cloud.points, bytes: storage.cloud.bytes, faces: null },
    ...Object.fromEntries(LEVELS.map((l) => [l, { elements: storage.lods[l].vertices, faces: storage.lods[l].faces, bytes: storage.lods[l].bytes, gzip_bytes: storage.lods[l].gzip_bytes, reduction: storage.lods[l].reduction }])),
  };
  check(JSON.stringify(Object.keys(table)) === JSON.stringify(['cloud', 'fine', 'medium', 'coarse']), `storage rows ${Object.keys(table)}`);
  for (const [row, want] of Object.entries(expect)) {
    const got = table[row];
    check(intText(got.elements.text) === want.elements, `storage ${row}: shows ${got.elements.text} points/vertices, the report says ${want.elements}`);
    if (want.faces !== null) check(intText(got.faces.text) === want.faces, `storage ${row}: shows ${got.faces.text} faces, the report says ${want.faces}`);
    for (const col of ['bytes', 'gzip_bytes']) {
      if (want[col] === undefined) continue;
      check(Number(got[col].value) === want[col], `storage ${row}.${col}: data-value ${got[col].value}, the report says ${want[col]}`);
      const shown = parseBytes(got[col].text);
      check(Math.abs(shown - want[col]) <= Math.max(0.006 * want[col], 1), `storage ${row}.${col}: shows ${got[col].text} for ${want[col]} bytes`);
    }
    if (want.reduction !== undefined && want.reduction !== null) {
      check(Math.abs(parseFloat(got.reduction.text) - want.reduction) < 0.051, `storage ${row}: shows reduction ${got.reduction.text}, the report says ${want.reduction}`);
    }
  }
}

/** The planar feature → colour maps of two LODs agree on every feature both draw. */
function colourMismatches(a, b) {
  return Object.keys(a).filter((k) => k in b && a[k] !== b[k]);
}

function isGrey(hex) {
  const r = (hex >> 16) & 0xff;
  const g = (hex >> 8) & 0xff;
  const b = hex & 0xff;
  return r === g && g === b;
}

async function canvasHues(page, h, name) {
  const img = decodePng(await h.shot(page, name, page.locator('#viewer-canvas')));
  return hueStats(img);
}

async function apiJson(page, h, path) {
  const r = await page.context().request.get(`${h.origin}${path}`, { headers: { Authorization: `Bearer ${h.token}` } });
  h.check(r.ok(), `GET ${path} answered ${r.status()}`);
  return r.json();
}

/** Open the map in the viewer (clicking its row unless it is shown already) and wait for its tiles and meshes. */
async function showMap(page, h, mapId) {
  await h.waitInPage(
    page,
    `map ${mapId} in the list, ready`,
    (id) => document.querySelector(`#map-list li[data-map-id="${id}"][data-state="ready"]`) !== null,
    mapId,
    h.mapTimeout,
  );
  if ((await page.evaluate(() => window.navtiles.selectedMapId)) !== mapId) await page.click(`#map-list li[data-map-id="${mapId}"] .map-name`);
  const tiles = await h.waitForTiles(page, mapId);
  await h.waitInPage(page, 'meshes drawn (navtiles.meshes().faces > 0)', () => (window.navtiles.meshes()?.faces ?? 0) > 0, null, h.tilesTimeout);
  return tiles;
}

/** Click at a page position and wait for the descriptor panel to settle; returns what it shows. */
async function clickAndRead(page, h, xy) {
  await page.mouse.click(xy[0], xy[1]);
  await page.waitForTimeout(150);
  return h.waitInPage(
    page,
    'the feature panel after a click',
    () => {
      const sel = window.navtiles.selectedFeature();
      const panel = document.querySelector('#feature-panel');
      if (!sel) return panel.hidden ? { none: true } : null;
      if (!sel.descriptor || panel.hidden) return null;
      const rows = {};
      for (const r of panel.querySelectorAll('.info-row')) rows[r.dataset.key] = r.querySelector('dd').textContent;
      return { sel, rows, title: panel.querySelector('h3').textContent };
    },
    null,
    15000,
  );
}

export async function runPlanes(browser, h) {
  const { step, check, shot } = h;
  const planesRequests = [];
  const watch = (page) =>
    page.on('request', (req) => {
      if (/^\/api\/maps\/[^/]+\/planes$/.test(new URL(req.url()).pathname)) planesRequests.push(req.url());
    });
  const { ctx, page } = await h.openLoggedIn(browser, 'planes', new Set(), watch);
  let mapId = h.args['map-id'];
  if (!mapId) {
    mapId = await h.waitInPage(
      page,
      'a ready map in the list',
      () => document.querySelector('#map-list li[data-state="ready"]')?.dataset.mapId ?? null,
      null,
      h.mapTimeout,
    );
  }
  const map = await h.fetchMap(page, mapId);
  const storage = map.report?.storage;
  check(storage, `GET /api/maps/${mapId} has no report.storage`);
  const { planes } = await apiJson(page, h, `/api/maps/${mapId}/planes`);
  check(planes.length >= 2, `the map has only ${planes.length} planes`);
  const tiles = await showMap(page, h, mapId);
  step('planes map shown', { mapId, planes: planes.length, tilesLoaded: tiles.settled.tilesLoaded, pointsDrawn: tiles.settled.pointsDrawn });

  // 1. The storage panel shows the report's numbers.
  await h.waitInPage(page, 'the storage panel', (id) => document.querySelector(`#storage-panel[data-ready="true"][data-map-id="${id}"]`) !== null, mapId, 15000);
  const table = await readStorage(page);
  checkStorageTable(h, table, storage);
  await shot(page, 'planes-storage.png', page.locator('#storage-panel'));
  step('storage panel', { table: Object.fromEntries(Object.entries(table).map(([k, v]) => [k, Object.fromEntries(Object.entries(v).map(([c, x]) => [c, x.text]))])) });

  // 2. Points off: only the meshes are drawn.
  await page.uncheck('#show-points');
  await h.waitInPage(page, 'the points hidden', () => window.navtiles.pointsDrawn === 0 && window.navtiles.renderInfo().points === 0 ? true : null, null, 10000);

  // 3. Each LOD forced on the whole map: exactly its faces and features, in stable feature colours.
  const perLod = {};
  for (const lod of LEVELS) {
    const { m, info } = await forceLod(page, h, lod);
    const shownFaces = await page.getAttribute('#view-stats [data-key="faces_drawn"]', 'data-value');
    const want = storage.lods[lod];
    check(m.faces === want.faces, `LOD ${lod}: ${m.faces} faces drawn, the storage report counts ${want.faces}`);
    check(m.byLod[lod] === m.faces, `LOD ${lod}: faces of other levels drawn: ${JSON.stringify(m.byLod)}`);
    check(info.triangles === m.faces, `LOD ${lod}: the renderer drew ${info.triangles} triangles, the meshes hold ${m.faces}`);
    check(Number(shownFaces) === m.faces, `LOD ${lod}: the panel shows ${shownFaces} faces drawn, ${m.faces} are`);
    check(m.features === want.features, `LOD ${lod}: ${m.features} planar features drawn, the report has ${want.features}`);
    check(m.residualFaces === want.residual_faces, `LOD ${lod}: ${m.residualFaces} non-planar faces drawn, the report has ${want.residual_faces}`);
    check(m.colorConflicts.length === 0, `LOD ${lod}: features drawn in two colours: ${m.colorConflicts}`);
    check(m.colors >= Math.min(8, m.features), `LOD ${lod}: only ${m.colors} feature colours for ${m.features} features`);
    if (m.residualMeshes > 0) {
      check(m.residualColors.length === 1 && isGrey(m.residualColors[0]), `LOD ${lod}: non-planar pieces are not one grey: ${m.residualColors.map((c) => c.toString(16))}`);
      check(!Object.values(m.featureColors).includes(m.residualColors[0]), `LOD ${lod}: a plane has the non-planar grey`);
    }
    const hues = await canvasHues(page, h, `planes-lod-${lod}.png`);
    check(hues.hueBins >= 4, `LOD ${lod}: the canvas shows only ${hues.hueBins} hues (${JSON.stringify(hues)})`);
    perLod[lod] = { faces: m.faces, features: m.features, colors: m.colors, residualMeshes: m.residualMeshes, triangles: info.triangles, hues, featureColors: m.featureColors };
    step(`lod ${lod}`, { faces: m.faces, features: m.features, colors: m.colors, triangles: info.triangles, residualMeshes: m.residualMeshes, hueBins: hues.hueBins, saturated: Number(hues.saturatedFraction.toFixed(3)) });
  }
  check(perLod.fine.faces > perLod.medium.faces && perLod.medium.faces > perLod.coarse.faces, `faces drawn are not fine > medium > coarse: ${LEVELS.map((l) => perLod[l].faces)}`);
  const mismatch = [...colourMismatches(perLod.coarse.featureColors, perLod.medium.featureColors), ...colourMismatches(perLod.medium.featureColors, perLod.fine.featureColors)];
  check(mismatch.length === 0, `features change colour between LODs: ${mismatch.slice(0, 10)}`);
  const common = Object.keys(perLod.coarse.featureColors).filter((k) => k in perLod.fine.featureColors).length;
  step('lod order', { faces: Object.fromEntries(LEVELS.map((l) => [l, perLod[l].faces])), featuresSameColour: common });

  // 4. The shaded look: the meshes' own materials (one plane colour), no feature hues on the canvas.
  await page.selectOption('#mesh-color', 'natural');
  await h.waitInPage(page, 'the shaded meshes', () => (window.navtiles.meshColorMode === 'natural' && window.navtiles.meshes().colors <= 1 ? true : null), null, 10000);
  await page.waitForTimeout(400);
  const natural = await meshes(page);
  const naturalHues = await canvasHues(page, h, 'planes-natural.png');
  check(natural.m.faces === perLod.fine.faces, `the shaded look drew ${natural.m.faces} faces, not the ${perLod.fine.faces} of fine`);
  check(naturalHues.saturatedFraction < 0.25 * perLod.fine.hues.saturatedFraction, `the shaded look still shows feature hues: ${JSON.stringify(naturalHues)}`);
  await page.selectOption('#mesh-color', 'feature');
  await h.waitInPage(page, 'the feature colours again', () => (window.navtiles.meshColorMode === 'feature' && window.navtiles.meshes().colors > 1 ? true : null), null, 10000);
  step('shaded look', { colors: natural.m.colors, saturated: Number(naturalHues.saturatedFraction.toFixed(4)), featureSaturated: Number(perLod.fine.hues.saturatedFraction.toFixed(4)) });

  // 4b. Close up (the camera inside the tiles' boxes): a forced level still holds everywhere, while
  // auto refines to fine there.
  const canvasBox = await page.locator('#viewer-canvas').boundingBox();
  await forceLod(page, h, 'coarse');
  await page.mouse.move(canvasBox.x + canvasBox.width / 2, canvasBox.y + canvasBox.height / 2);
  for (let i = 0; i < 8; i += 1) await page.mouse.wheel(0, -400);
  await page.waitForTimeout(800);
  const cam = await page.evaluate(() => window.navtiles.camera());
  const inside = [0, 1, 2].every((i) => cam.position[i] > map.bounds.min[i] && cam.position[i] < map.bounds.max[i]);
  check(inside, `the wheel did not bring the camera into the map's box: camera ${cam.position.map((v) => v.toFixed(1))}, bounds ${JSON.stringify(map.bounds)}`);
  const closeCoarse = await forceLod(page, h, 'coarse');
  check(closeCoarse.m.byLod.medium === 0 && closeCoarse.m.byLod.fine === 0 && closeCoarse.m.faces > 0, `close up, forced coarse drew ${JSON.stringify(closeCoarse.m.byLod)}`);
  const closeAuto = await forceLod(page, h, 'auto');
  check(closeAuto.m.byLod.fine > 0, `close up, auto drew no fine faces: ${JSON.stringify(closeAuto.m.byLod)}`);
  await shot(page, 'planes-close-auto.png', page.locator('#viewer-canvas'));
  await page.click('#reset-view');
  step('close up', { camera: cam.position.map((v) => Number(v.toFixed(2))), coarse: closeCoarse.m.byLod, auto: closeAuto.m.byLod });

  // 5. Clicks on known planes (under a forced LOD each): the descriptor shows the plane, the clicked LOD.
  const byId = new Map(planes.map((p) => [p.id, p]));
  const targets = clickTargets(planes, 3.0);
  check(targets.length >= 2, `only ${targets.length} roofs to click on`);
  const picked = [];
  for (const lod of ['coarse', 'fine']) {
    await forceLod(page, h, lod);
    const misses = [];
    let hit = null;
    for (const t of targets.filter((x) => !picked.some((p) => p.id === x.id)).slice(0, 4)) {
      const xy = await page.evaluate((p) => window.navtiles.project(p), t.point);
      if (!xy) continue;
      const panel = await page.locator('#feature-panel').boundingBox();
      const under = panel && xy[0] >= panel.x - 4 && xy[0] <= panel.x + panel.width + 4 && xy[1] >= panel.y - 4 && xy[1] <= panel.y + panel.height + 4;
      if (under || xy[0] < canvasBox.x + 2 || xy[1] < canvasBox.y + 2 || xy[0] > canvasBox.x + canvasBox.width - 2 || xy[1] > canvasBox.y + canvasBox.height - 2) continue;
      const got = await clickAndRead(page, h, xy);
      if (got.sel && got.sel.feature === t.id) {
        hit = { ...t, xy, got };
        break;
      }
      misses.push({ id: t.id, got: got.sel?.feature ?? null });
    }
    check(hit, `LOD ${lod}: no click on a roof showed that roof's descriptor (tried ${JSON.stringify(misses)})`);
    const plane = byId.get(hit.id);
    const { rows, sel } = hit.got;
    check(intText(rows.id) === plane.id, `descriptor id ${rows.id}, expected ${plane.id}`);
    check(intText(rows.inliers) === plane.inliers, `descriptor inliers ${rows.inliers}, the API says ${plane.inliers}`);
    const normal = rows.normal.split(',').map(Number);
    check(normal.every((v, i) => Math.abs(v - plane.normal[i]) < 1e-4), `descriptor normal ${rows.normal}, the API says ${plane.normal}`);
    check(Math.abs(parseFloat(rows.offset) - plane.offset) < 1e-3, `descriptor offset ${rows.offset}, the API says ${plane.offset}`);
    check(Math.abs(intText(rows.area.replace(/\s*m²$/, '')) - plane.area) < 0.051, `descriptor area ${rows.area}, the API says ${plane.area}`);
    check(rows.lod === lod && sel.lod === lod, `descriptor LOD ${rows.lod} (${sel.lod}) under forced ${lod}`);
    check(sel.highlighted === 1, `${sel.highlighted} meshes highlighted for plane ${plane.id} at one forced LOD, expected its 1 mesh`);
    const ringVertices = plane.boundary.length + (plane.holes ?? []).reduce((n, r) => n + r.length, 0);
    check(sel.outlineVertices === ringVertices, `outline has ${sel.outlineVertices} vertices, the plane's rings ${ringVertices}`);
    await shot(page, `planes-picked-${lod}.png`);
    picked.push({ id: plane.id, lod, inliers: plane.inliers, area: plane.area, xy: hit.xy.map((v) => Math.round(v)), clearance_m: Number(hit.clearance.toFixed(2)), misses, rows });
    step(`pick ${lod}`, picked[picked.length - 1]);
  }

  // 6. A click on the background clears the selection.
  const empty = [canvasBox.x + canvasBox.width - 6, canvasBox.y + 6];
  const cleared = await clickAndRead(page, h, empty);
  check(cleared.none === true, `a click on the background left ${JSON.stringify(cleared)} selected`);
  check((await meshes(page)).m.highlighted === 0, 'the highlight stayed after the selection was cleared');
  step('pick background', { xy: empty });

  // 7. Back to auto with the points: the renderer picks the levels by distance again.
  await page.check('#show-points');
  const auto = await forceLod(page, h, 'auto');
  check(LEVELS.every((l) => auto.m.byLod[l] <= storage.lods[l].faces), `auto draws more faces of a level than it has: ${JSON.stringify(auto.m.byLod)}`);
  check(auto.info.points > 0, 'the points did not come back');
  await shot(page, 'planes.png');
  step('lod auto', { byLod: auto.m.byLod, points: auto.info.points });

  check(planesRequests.length === 1, `GET /api/maps/${mapId}/planes was sent ${planesRequests.length} times, expected once`);
  step('planes fetched once', { requests: planesRequests.length });
  await ctx.close();
  check(h.summary.pageErrors.length === 0, `uncaught page errors: ${h.summary.pageErrors.join(' | ')}`);
  check(h.summary.consoleErrors.length === 0, `console errors: ${h.summary.consoleErrors.join(' | ')}`);
}

export async function runPlanesReal(browser, h) {
  const { step, check, shot } = h;
  const mapId = h.args['map-id'];
  const { ctx, page } = await h.openLoggedIn(browser, 'planes-real', new Set());
  const map = await h.fetchMap(page, mapId);
  const tiles = await showMap(page, h, mapId);
  const withPoints = await meshes(page);
  await shot(page, 'planes-real.png');
  await page.uncheck('#show-points');
  await h.waitInPage(page, 'the points hidden', () => (window.navtiles.renderInfo().points === 0 ? true : null), null, 10000);
  await page.waitForTimeout(400);
  const { m, info } = await meshes(page);
  const hues = await canvasHues(page, h, 'planes-real-meshes.png');
  check(info.triangles > 0, 'no triangles drawn for the real map');
  check(info.triangles === m.faces, `the renderer drew ${info.triangles} triangles, the meshes hold ${m.faces}`);
  check(m.features >= 2 && m.colors >= 2, `the real map draws ${m.features} features in ${m.colors} colours`);
  check(m.colorConflicts.length === 0, `features drawn in two colours: ${m.colorConflicts}`);
  check(hues.hueBins >= 3, `the canvas shows only ${hues.hueBins} hues: ${JSON.stringify(hues)}`);
  step('real map planes', {
    mapId,
    name: map.name,
    points: map.points,
    planes: map.planes,
    tilesLoaded: tiles.settled.tilesLoaded,
    pointsDrawn: tiles.settled.pointsDrawn,
    trianglesWithPoints: withPoints.info.triangles,
    triangles: info.triangles,
    faces: m.faces,
    byLod: m.byLod,
    features: m.features,
    colors: m.colors,
    residualMeshes: m.residualMeshes,
    hueBins: hues.hueBins,
  });
  await ctx.close();
  check(h.summary.pageErrors.length === 0, `uncaught page errors: ${h.summary.pageErrors.join(' | ')}`);
  check(h.summary.consoleErrors.length === 0, `console errors: ${h.summary.consoleErrors.join(' | ')}`);
}
