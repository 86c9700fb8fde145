// The navigation-cells scenario of e2e.mjs (`--scenario cells --map-id ID`), on a map whose
// build_nav job may still be running when the page opens.
//
// While the job runs, the map list shows it (kind, stage, progress) and the cells panel says so;
// once `cells` is set the viewer fetches the cells by itself. Then: the boxes drawn equal the API's
// cells (per kind under the filter, also as counted by the renderer: 12 segments per box); the
// neighbour graph draws one segment per undirected neighbour pair; a click on a cell's projected
// centre selects that cell (panel: id, kind, neighbours, pvs_faces, LOD counts from the lod
// route); its PVS is painted on the fine meshes (forced fine): as many faces as the PVS has on
// planes, colours whose lightness grows with l_max, the rest dimmed or hidden (then the renderer
// draws exactly those faces); the legend carries the lod route's thresholds; a typed id and a
// surface located through /cells/locate select cells too; × restores the LOD switch's choice.
import { decodePng } from './png.mjs';
import { clickTargets, hueStats } from './planes.mjs';

const BOX_SEGMENTS = 12;
const DIM = 0x50565e;

function relLuminance(hex) {
  const lin = (c) => {
    const v = c / 255;
    return v <= 0.04045 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4;
  };
  return 0.2126 * lin((hex >> 16) & 0xff) + 0.7152 * lin((hex >> 8) & 0xff) + 0.0722 * lin(hex & 0xff);
}

/** Undirected neighbour pairs among the cells of a kind filter, each once. */
export function undirectedPairs(cells, filter = 'both') {
  const shown = new Set(cells.filter((c) => filter === 'both' || c.kind === filter).map((c) => c.id));
  const pairs = new Set();
  for (const c of cells) {
    if (!shown.has(c.id)) continue;
    for (const n of c.neighbors) if (n !== c.id && shown.has(n)) pairs.add(c.id < n ? `${c.id}:${n}` : `${n}:${c.id}`);
  }
  return pairs.size;
}

async function api(page, h, path) {
  const r = await page.context().request.get(`${h.origin}${path}`, { headers: { Authorization: `Bearer ${h.token}` } });
  h.check(r.ok(), `GET ${path} answered ${r.status()}`);
  return r.json();
}

function cellsNow(page) {
  return page.evaluate(() => ({ c: window.navtiles.cells(), info: window.navtiles.renderInfo() }));
}

/** Wait until the cells layer draws `boxes` boxes and `segments` graph segments, and the renderer's last frame agrees. */
async function waitDrawn(page, h, what, want) {
  try {
    return await waitDrawnOnce(page, h, what, want);
  } catch (err) {
    const seen = await page.evaluate(() => window.__navtilesLastDrawn ?? null).catch(() => null);
    err.message += ` last seen: ${JSON.stringify(seen)}`;
    throw err;
  }
}

async function waitDrawnOnce(page, h, what, want) {
  return h.waitInPage(
    page,
    `${what}: ${JSON.stringify(want)} (navtiles.cells(), renderInfo().lines)`,
    (w) => {
      const n = window.navtiles;
      const c = n.cells();
      const info = n.renderInfo();
      const sel = c.selected === null ? 0 : 12;
      const shown = Number(document.querySelector('#cells-stats [data-key="boxes_drawn"]')?.dataset.value);
      window.__navtilesLastDrawn = { boxes: c.boxes, byKind: c.boxesByKind, segments: c.segments, lines: info?.lines, shown, selected: c.selected };
      if (c.boxes !== w.boxes || c.segments !== w.segments) return null;
      if (w.kinds && (c.boxesByKind.ground !== w.kinds.ground || c.boxesByKind.aerial !== w.kinds.aerial)) return null;
      if (!info || info.lines !== 12 * w.boxes + w.segments + sel) return null;
      return shown === w.boxes ? { boxes: c.boxes, byKind: c.boxesByKind, segments: c.segments, lines: info.lines } : null;
    },
    want,
    15000,
  );
}

/** Wait until the selected cell is `id`, its PVS painted on the fine meshes in view; returns the snapshot. */
async function waitPainted(page, h, id) {
  return h.waitInPage(
    page,
    `cell ${id} selected with its PVS painted on the fine meshes (navtiles.selectedCell().painted, loadProgress 1)`,
    (cellId) => {
      const n = window.navtiles;
      const s = n.selectedCell();
      const m = n.meshes();
      if (!s || s.id !== cellId || s.loading || s.error || !s.painted || n.loadProgress !== 1 || !m) return s?.error ? { error: s.error } : null;
      if (s.lodMode !== 'fine' || m.byLod.coarse !== 0 || m.byLod.medium !== 0 || m.byLod.fine === 0) return null;
      if (s.painted.missing !== 0 || s.painted.faces !== (s.painted.residualNamed ? s.planFaces : s.planPlaneFaces)) return null;
      const panel = document.querySelector('#cell-panel');
      if (!panel || panel.hidden || panel.dataset.cellId !== String(cellId) || panel.dataset.ready !== 'true') return null;
      const rows = {};
      for (const r of panel.querySelectorAll('.info-row')) rows[r.dataset.key] = { text: r.querySelector('dd').textContent, value: r.dataset.value ?? null };
      return { s, rows, byLod: m.byLod };
    },
    id,
    h.tilesTimeout,
  );
}

/** Check the cell card and the painted PVS of `cell` against the API's pvs and lod answers. */
function checkSelected(h, got, cell, pvs, lod) {
  const { check } = h;
  check(!got.error, `cell ${cell.id}: ${got.error}`);
  const { s, rows } = got;
  const planeFaces = pvs.feature.filter((f) => f >= 0).length;
  // Faces on non-planar pieces are placed only when the tiles name the pieces (else counted as unnamed).
  const placeable = s.painted.residualNamed ? cell.pvs_faces : planeFaces;
  check(pvs.feature.length === cell.pvs_faces, `the pvs route gives ${pvs.feature.length} triangles, the cell lists pvs_faces ${cell.pvs_faces}`);
  check(s.planFaces === cell.pvs_faces, `the viewer fetched ${s.planFaces} PVS triangles for cell ${cell.id}, pvs_faces is ${cell.pvs_faces}`);
  check(s.painted.faces === placeable, `cell ${cell.id}: ${s.painted.faces} faces coloured, the PVS has ${placeable} the tiles can place (${planeFaces} on planes)`);
  check(s.painted.outOfRange === 0, `cell ${cell.id}: ${s.painted.outOfRange} PVS face indices lie beyond their fine mesh`);
  check(s.painted.faces + s.painted.unnamedResidualFaces === cell.pvs_faces, `cell ${cell.id}: ${s.painted.faces} coloured + ${s.painted.unnamedResidualFaces} on unnamed pieces ≠ pvs_faces ${cell.pvs_faces}`);
  check(Number(rows.id.value) === cell.id && rows.kind.text === cell.kind, `the card shows cell ${rows.id.text} (${rows.kind.text}), expected ${cell.id} (${cell.kind})`);
  check(Number(rows.pvs_faces.value) === cell.pvs_faces, `the card shows ${rows.pvs_faces.text} PVS faces, the API ${cell.pvs_faces}`);
  check(Number(rows.neighbors.value) === cell.neighbors.length, `the card shows ${rows.neighbors.text} neighbours, the API ${cell.neighbors.length}`);
  const counts = { fine: 0, medium: 0, coarse: 0 };
  for (const f of lod.features) counts[f.lod] += 1;
  for (const level of ['fine', 'medium', 'coarse']) {
    check(Number(rows[`lod_${level}`].value) === counts[level], `the card shows ${rows[`lod_${level}`].text} features at ${level}, the lod route ${counts[level]}`);
  }
  check(Number(rows.lod_features.value) === lod.features.length, `the card shows ${rows.lod_features.text} features, the lod route ${lod.features.length}`);
  check(Number(rows.painted.value) === s.painted.faces, `the card shows ${rows.painted.text} faces coloured, ${s.painted.faces} are`);
  check(s.thresholds[0] === lod.thresholds[0] && s.thresholds[1] === lod.thresholds[1], `thresholds ${s.thresholds} vs the lod route's ${lod.thresholds}`);
  return { planeFaces, placeable, lodCounts: counts };
}

/** Plane faces of the PVS at spread-out l_max quantiles (distinct values), lowest first. */
function quantileSamples(pvs, k) {
  const idx = [];
  for (let i = 0; i < pvs.feature.length; i += 1) if (pvs.feature[i] >= 0) idx.push(i);
  idx.sort((a, b) => pvs.l_max[a] - pvs.l_max[b]);
  const out = [];
  for (let q = 0; q < k; q += 1) {
    const i = idx[Math.round((q / (k - 1)) * (idx.length - 1))];
    if (!out.length || pvs.l_max[i] > pvs.l_max[out[out.length - 1]]) out.push(i);
  }
  return out.map((i) => ({ feature: pvs.feature[i], face: pvs.face[i], l_max: pvs.l_max[i] }));
}

/** Candidate faces outside the PVS: per PVS plane, its lowest face index the PVS lacks (it may lie beyond the mesh). */
function facesOutside(pvs, limit = 40) {
  const byFeature = new Map();
  for (let i = 0; i < pvs.feature.length; i += 1) {
    if (pvs.feature[i] < 0) continue;
    if (!byFeature.has(pvs.feature[i])) byFeature.set(pvs.feature[i], new Set());
    byFeature.get(pvs.feature[i]).add(pvs.face[i]);
  }
  const out = [];
  for (const [f, faces] of byFeature) {
    let j = 0;
    while (faces.has(j)) j += 1;
    out.push([f, j]);
    if (out.length >= limit) break;
  }
  return out;
}

function inCanvas(xy, box, panels, margin = 4) {
  if (!xy) return false;
  if (xy[0] < box.x + margin || xy[1] < box.y + margin || xy[0] > box.x + box.width - margin || xy[1] > box.y + box.height - margin) return false;
  return !panels.some((p) => p && xy[0] >= p.x - margin && xy[0] <= p.x + p.width + margin && xy[1] >= p.y - margin && xy[1] <= p.y + p.height + margin);
}

async function overlays(page) {
  const out = [];
  for (const sel of ['#cell-panel', '#feature-panel', '#pvs-legend']) {
    const loc = page.locator(sel);
    if (await loc.isVisible()) out.push(await loc.boundingBox());
  }
  return out;
}

export async function runCells(browser, h) {
  const { step, check, shot } = h;
  const mapId = h.args['map-id'];
  const { ctx, page } = await h.openLoggedIn(browser, 'cells', new Set());

  // 1. The build_nav job in the map list while it runs; the viewer shows the map meanwhile.
  await h.waitInPage(page, `map ${mapId} ready in the list`, (id) => document.querySelector(`#map-list li[data-map-id="${id}"][data-state="ready"]`) !== null, mapId, h.mapTimeout);
  if ((await page.evaluate(() => window.navtiles.selectedMapId)) !== mapId) await page.click(`#map-list li[data-map-id="${mapId}"] .map-name`);
  const seen = [];
  const watch = setInterval(() => {
    page
      .evaluate((id) => {
        const li = document.querySelector(`#map-list li[data-map-id="${id}"]`);
        if (!li) return null;
        return {
          kind: li.dataset.jobKind,
          state: li.dataset.jobState,
          stage: li.querySelector('.job-stage')?.textContent ?? null,
          percent: li.querySelector('.job-percent')?.textContent ?? null,
          bar: Number(li.querySelector('.bar')?.getAttribute('aria-valuenow')),
          cellsRow: document.querySelector('#map-info-facts [data-key="cells"] dd')?.textContent ?? null,
          panel: document.querySelector('#cells-panel')?.dataset.state ?? null,
          panelText: document.querySelector('#cells-status')?.textContent ?? null,
        };
      }, mapId)
      .then((r) => {
        if (r) seen.push(r);
      })
      .catch(() => {});
  }, 300);
  let tiles;
  let map;
  try {
    tiles = await h.waitForTiles(page, mapId);
    await h.waitInPage(
      page,
      'the cells fetched by the viewer (navtiles.cells().loaded) once the build_nav job is done',
      () => window.navtiles.cells().loaded && window.navtiles.cells().panel === 'ready',
      null,
      h.mapTimeout,
    );
    // the list refreshes on its own schedule: wait for it to show the finished job, then let the watcher see it
    await h.waitInPage(
      page,
      'the map list showing the build_nav job succeeded',
      (id) => {
        const li = document.querySelector(`#map-list li[data-map-id="${id}"]`);
        return li !== null && li.dataset.jobKind === 'build_nav' && li.dataset.jobState === 'succeeded';
      },
      mapId,
      30000,
    );
    await new Promise((resolve) => setTimeout(resolve, 900));
  } finally {
    clearInterval(watch);
  }
  map = await h.fetchMap(page, mapId);
  const running = seen.filter((r) => r.kind === 'build_nav' && (r.state === 'running' || r.state === 'queued'));
  const done = seen.filter((r) => r.kind === 'build_nav' && r.state === 'succeeded');
  for (const r of running) {
    check(/^navigation · (queued|running)( · [a-z_]+)?$/.test(r.stage), `the list shows the nav job as ${JSON.stringify(r.stage)}`);
    check(r.panel === 'building' || r.panel === 'loading' || r.panel === 'ready', `the cells panel is ${r.panel} while the nav job runs`);
  }
  const bars = running.map((r) => r.bar);
  check(bars.every((b, i) => i === 0 || b >= bars[i - 1]), `the nav job's progress went backwards: ${bars}`);
  step('nav job in the list', {
    samples: seen.length,
    running: running.length,
    stages: [...new Set(running.map((r) => r.stage))],
    progress: [...new Set(bars)],
    cellsRows: [...new Set(running.map((r) => r.cellsRow))],
    panels: [...new Set(running.map((r) => r.panelText))],
    succeeded: done.length > 0 ? done[done.length - 1].stage : null,
    tilesLoaded: tiles.settled.tilesLoaded,
  });

  // 2. The cells as the API has them.
  const { cells } = await api(page, h, `/api/maps/${mapId}/cells`);
  const byId = new Map(cells.map((c) => [c.id, c]));
  const kinds = { ground: cells.filter((c) => c.kind === 'ground').length, aerial: cells.filter((c) => c.kind === 'aerial').length };
  let snap = (await cellsNow(page)).c;
  check(map.cells === cells.length && snap.total === cells.length, `map.cells ${map.cells}, the cells route ${cells.length}, the viewer ${snap.total}`);
  check(snap.byKind.ground === kinds.ground && snap.byKind.aerial === kinds.aerial, `viewer kinds ${JSON.stringify(snap.byKind)}, API ${JSON.stringify(kinds)}`);
  const cellsRow = await page.getAttribute('#map-info-facts [data-key="cells"]', 'data-value');
  check(Number(cellsRow) === cells.length, `the map info shows ${cellsRow} cells`);

  // 3. Boxes per kind filter, then the neighbour graph (points hidden; lines counted by the renderer too).
  await page.uncheck('#show-points');
  await page.check('#cells-boxes');
  const drawn = {};
  drawn.both = await waitDrawn(page, h, 'every cell box', { boxes: cells.length, segments: 0, kinds });
  await page.selectOption('#cells-kind', 'ground');
  drawn.ground = await waitDrawn(page, h, 'the ground boxes', { boxes: kinds.ground, segments: 0, kinds: { ground: kinds.ground, aerial: 0 } });
  await page.selectOption('#cells-kind', 'aerial');
  drawn.aerial = await waitDrawn(page, h, 'the aerial boxes', { boxes: kinds.aerial, segments: 0, kinds: { ground: 0, aerial: kinds.aerial } });
  await page.check('#cells-graph');
  const pairs = { both: undirectedPairs(cells), ground: undirectedPairs(cells, 'ground'), aerial: undirectedPairs(cells, 'aerial') };
  drawn.graphAerial = await waitDrawn(page, h, 'the aerial boxes and their graph', { boxes: kinds.aerial, segments: pairs.aerial });
  await page.selectOption('#cells-kind', 'ground');
  drawn.graphGround = await waitDrawn(page, h, 'the ground boxes and their graph', { boxes: kinds.ground, segments: pairs.ground });
  await page.selectOption('#cells-kind', 'both');
  drawn.graphBoth = await waitDrawn(page, h, 'all boxes and the whole graph', { boxes: cells.length, segments: pairs.both, kinds });
  await page.waitForTimeout(300);
  await shot(page, 'cells.png');
  await shot(page, 'cells-canvas.png', page.locator('#viewer-canvas'));
  step('cells drawn', { cells: cells.length, kinds, pairs, drawn });
  await page.uncheck('#cells-graph');
  await waitDrawn(page, h, 'the graph hidden', { boxes: cells.length, segments: 0 });

  // 4. A click on a ground cell's projected centre selects it; its PVS is painted on the fine meshes.
  const canvasBox = await page.locator('#viewer-canvas').boundingBox();
  const ground = cells.filter((c) => c.kind === 'ground').sort((a, b) => b.pvs_faces - a.pvs_faces);
  let target = null;
  const misses = [];
  for (const c of ground.slice(0, 40)) {
    const centre = [0, 1, 2].map((i) => (c.min[i] + c.max[i]) / 2);
    const xy = await page.evaluate((p) => window.navtiles.project(p), centre);
    if (!inCanvas(xy, canvasBox, await overlays(page), 8)) continue;
    await page.mouse.click(xy[0], xy[1]);
    const got = await h.waitInPage(page, 'a cell selected after the click', () => window.navtiles.cells().selected, null, 5000).catch(() => null);
    if (got === c.id) {
      target = { cell: c, xy };
      break;
    }
    misses.push({ id: c.id, got });
    if (misses.length >= 3) break;
  }
  check(target, `no click on a projected ground-cell centre selected that cell: ${JSON.stringify(misses)}`);
  const cell = target.cell;
  const [pvs, lod] = await Promise.all([api(page, h, `/api/maps/${mapId}/cells/${cell.id}/pvs`), api(page, h, `/api/maps/${mapId}/cells/${cell.id}/lod`)]);
  const painted = await waitPainted(page, h, cell.id);
  const checked = checkSelected(h, painted, cell, pvs, lod);
  check(checked.planeFaces > 0, `cell ${cell.id} sees no plane`);
  check(painted.byLod.fine === map.faces.fine, `with a cell selected the map draws ${painted.byLod.fine} fine faces, it has ${map.faces.fine}`);

  // Colours: lighter with larger l_max (sampled along the l_max quantiles), and dim outside the PVS.
  const samples = quantileSamples(pvs, 9);
  const colours = await page.evaluate((s) => window.navtiles.pvsFaceColors(s.map((x) => [x.feature, x.face])), samples);
  check(colours.every((c) => c.color !== null && c.inPvs === true), `PVS faces without a heat colour: ${JSON.stringify(colours)}`);
  const lum = colours.map((c) => relLuminance(c.color));
  check(lum.every((v, i) => i === 0 || v >= lum[i - 1] - 1e-6), `heat colours are not monotone in l_max: ${samples.map((s, i) => `${s.l_max.toFixed(4)}→${colours[i].color.toString(16)}`).join(', ')}`);
  check(lum[lum.length - 1] > lum[0] + 0.1, `the heat colours barely change over l_max ${samples[0].l_max}..${samples[samples.length - 1].l_max}`);
  check(new Set(colours.map((c) => c.color)).size >= Math.min(4, samples.length), `too few distinct heat colours: ${colours.map((c) => c.color.toString(16))}`);
  const candidates = await page.evaluate((c) => window.navtiles.pvsFaceColors(c), facesOutside(pvs));
  const outside = candidates.find((c) => c.color !== null) ?? null;
  if (outside) check(outside.inPvs === false && outside.color === DIM, `a face outside the PVS is drawn ${JSON.stringify(outside)}, expected the dim grey`);

  // The legend: the lod route's thresholds, decade ticks in 1/m and metres.
  const legend = await page.evaluate(() => {
    const l = document.querySelector('#pvs-legend');
    return {
      hidden: l.hidden,
      cellId: Number(l.dataset.cellId),
      lo: Number(l.dataset.lo),
      hi: Number(l.dataset.hi),
      fine: Number(l.dataset.fine),
      medium: Number(l.dataset.medium),
      markers: [...l.querySelectorAll('.pvs-threshold')].map((m) => ({ level: m.dataset.level, value: Number(m.dataset.value), left: m.style.left })),
      ticks: [...l.querySelectorAll('.pvs-ticks-l span')].map((t) => ({ value: Number(t.dataset.value), text: t.textContent })),
      metres: [...l.querySelectorAll('.pvs-ticks-m span')].map((t) => ({ value: Number(t.dataset.value), text: t.textContent })),
    };
  });
  check(!legend.hidden && legend.cellId === cell.id, `the legend is ${legend.hidden ? 'hidden' : `for cell ${legend.cellId}`}`);
  check(legend.fine === lod.thresholds[0] && legend.medium === lod.thresholds[1], `legend thresholds ${legend.fine}, ${legend.medium}; the lod route ${lod.thresholds}`);
  const markerValues = Object.fromEntries(legend.markers.map((m) => [m.level, m.value]));
  check(markerValues.fine === lod.thresholds[0] && markerValues.medium === lod.thresholds[1], `legend markers ${JSON.stringify(legend.markers)}`);
  const lmax = pvs.l_max.filter((v) => v > 0);
  check(legend.lo <= Math.min(...lmax, lod.thresholds[1]) && legend.hi >= Math.max(...lmax, lod.thresholds[0]), `legend range [${legend.lo}, ${legend.hi}] does not cover l_max ${Math.min(...lmax)}..${Math.max(...lmax)}`);
  check(legend.ticks.length >= 2 && legend.ticks.length === legend.metres.length, `legend ticks ${JSON.stringify(legend.ticks)}`);
  check(legend.ticks.every((t, i) => Math.abs(legend.metres[i].value * t.value - 1) < 1e-9), `metre ticks are not 1/L: ${JSON.stringify(legend)}`);
  await page.uncheck('#cells-boxes');
  await waitDrawn(page, h, 'the boxes hidden (the selected cell stays outlined)', { boxes: 0, segments: 0 });
  await page.waitForTimeout(300);
  const heatImg = decodePng(await shot(page, 'cells-pvs-canvas.png', page.locator('#viewer-canvas')));
  await shot(page, 'cells-pvs.png');
  const hues = hueStats(heatImg);
  check(hues.hueBins >= 3, `the heat map shows only ${hues.hueBins} hues on the canvas: ${JSON.stringify(hues)}`);
  step('cell picked', {
    id: cell.id,
    kind: cell.kind,
    xy: target.xy.map((v) => Math.round(v)),
    misses,
    pvsFaces: cell.pvs_faces,
    planeFaces: checked.planeFaces,
    placeable: checked.placeable,
    painted: painted.s.painted,
    lodCounts: checked.lodCounts,
    thresholds: lod.thresholds,
    legend: { lo: legend.lo, hi: legend.hi, fine: legend.fine, medium: legend.medium, ticks: legend.ticks.map((t) => t.text), metres: legend.metres.map((t) => t.text) },
    samples: samples.map((s, i) => ({ ...s, color: colours[i].color.toString(16).padStart(6, '0'), luminance: Number(lum[i].toFixed(4)) })),
    outside: outside ? { ...outside, color: outside.color.toString(16) } : null,
    hueBins: hues.hueBins,
  });

  // 5. Faces outside the PVS hidden: the renderer draws exactly the coloured faces.
  await page.selectOption('#pvs-rest', 'hide');
  const hidden = await h.waitInPage(
    page,
    'only the PVS faces drawn (renderInfo().triangles === painted faces)',
    (want) => {
      const n = window.navtiles;
      const s = n.selectedCell();
      const info = n.renderInfo();
      return s && s.painted && s.painted.faces === want && info.triangles === want && n.meshes().faces === want ? { triangles: info.triangles, faces: n.meshes().faces } : null;
    },
    checked.placeable,
    15000,
  );
  await page.waitForTimeout(300);
  await shot(page, 'cells-pvs-hidden.png', page.locator('#viewer-canvas'));
  step('rest hidden', hidden);
  await page.selectOption('#pvs-rest', 'dim');

  // 6. A cell by id (the aerial cell that sees most), and a wrong id.
  await page.fill('#cell-id', String(cells.length + 5));
  await page.click('#cell-go');
  await h.waitInPage(page, 'the wrong-id message', () => !document.querySelector('#cell-id-error').hidden, null, 5000);
  const aerial = cells.filter((c) => c.kind === 'aerial').sort((a, b) => b.pvs_faces - a.pvs_faces)[0];
  await page.fill('#cell-id', String(aerial.id));
  await page.click('#cell-go');
  const [pvsA, lodA] = await Promise.all([api(page, h, `/api/maps/${mapId}/cells/${aerial.id}/pvs`), api(page, h, `/api/maps/${mapId}/cells/${aerial.id}/lod`)]);
  const paintedA = await waitPainted(page, h, aerial.id);
  const checkedA = checkSelected(h, paintedA, aerial, pvsA, lodA);
  check(paintedA.s.via === 'id', `cell ${aerial.id} selected via ${paintedA.s.via}`);
  await shot(page, 'cells-pvs-aerial.png');
  step('cell by id', { id: aerial.id, pvsFaces: aerial.pvs_faces, planeFaces: checkedA.planeFaces, painted: paintedA.s.painted, lodCounts: checkedA.lodCounts });

  // 7. Locate: a click on a roof selects the cell in front of it, as /cells/locate answers for the point used.
  await page.selectOption('#cell-pick', 'surface');
  const { planes } = await api(page, h, `/api/maps/${mapId}/planes`);
  const roofs = clickTargets(planes, 2.0);
  let located = null;
  const locateMisses = [];
  for (const t of roofs.slice(0, 6)) {
    const xy = await page.evaluate((p) => window.navtiles.project(p), t.point);
    if (!inCanvas(xy, canvasBox, await overlays(page), 8)) continue;
    const before = await page.evaluate(() => window.navtiles.selectedCell()?.id ?? null);
    await page.mouse.click(xy[0], xy[1]);
    const s = await h
      .waitInPage(page, 'a located cell', (prev) => {
        const c = window.navtiles.selectedCell();
        return c && c.via === 'locate' && (c.id !== prev || c.point) ? c : null;
      }, before, 5000)
      .catch(() => null);
    if (s) {
      located = { roof: t, xy, s };
      break;
    }
    locateMisses.push(t.id);
  }
  check(located, `no click on a roof located a cell (roofs tried: ${locateMisses})`);
  const lc = byId.get(located.s.id);
  const p = located.s.point;
  const answer = await api(page, h, `/api/maps/${mapId}/cells/locate?x=${p[0]}&y=${p[1]}&z=${p[2]}`);
  check(answer.cell_id === lc.id, `/cells/locate gives cell ${answer.cell_id} for ${p}, the viewer selected ${lc.id}`);
  check([0, 1, 2].every((i) => p[i] >= lc.min[i] - 1e-9 && p[i] <= lc.max[i] + 1e-9), `the located point ${p} is not in cell ${lc.id}'s box`);
  check(lc.min[2] >= located.roof.point[2] - 1e-6, `the located cell ${lc.id} (z from ${lc.min[2]}) is not above the roof at z ${located.roof.point[2]}`);
  const paintedL = await waitPainted(page, h, lc.id);
  step('cell located', { roof: located.roof.id, roofZ: located.roof.point[2], point: p, id: lc.id, kind: lc.kind, painted: paintedL.s.painted });
  await page.selectOption('#cell-pick', 'box');

  // 8. × clears it: the LOD switch's choice again, the planes in their colours.
  await page.click('#cell-close');
  const cleared = await h.waitInPage(
    page,
    'the cell selection cleared',
    () => {
      const n = window.navtiles;
      const m = n.meshes();
      return n.selectedCell() === null && n.effectiveLodMode === n.lodMode && document.querySelector('#pvs-legend').hidden && m && m.colors > 1
        ? { lodMode: n.lodMode, colors: m.colors }
        : null;
    },
    null,
    10000,
  );
  step('cell cleared', cleared);
  await ctx.close();
  check(h.summary.pageErrors.length === 0, `uncaught page errors: ${h.summary.pageErrors.join(' | ')}`);
  check(h.summary.consoleErrors.length === 0, `console errors: ${h.summary.consoleErrors.join(' | ')}`);
}
