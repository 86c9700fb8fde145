// The routes scenario of e2e.mjs (`--scenario routes --map-id ID [--event-id ID]`), on a map whose
// navigation cells are built.
//
// In the Routes section of the Mission panel (aerial vehicle, points 8 m above the clicked surface):
// the start and the goal are clicked on the map canvas (a spot whose lifted point lies in no cell is
// clicked again elsewhere, checked with GET cells/locate), one route is planned (shortest), then the
// four objectives are compared; the summary carries the routes as the viewer holds them, what the
// route layer draws (each polyline read back from its geometry) and the comparison table's cells.
// A row click shows that route's cells. A clearance the map cannot give is refused with the
// server's message. The visibility mode: a click on the map paints the cells that see the point.
// With --event-id, the Ops tab's "plan a route to see it" on that event's row makes the goal, and
// the route is planned to a cell that sees it.
const CAND = [
  [0.2, 0.25], [0.8, 0.75], [0.25, 0.7], [0.75, 0.3], [0.5, 0.5], [0.15, 0.5], [0.85, 0.5], [0.5, 0.15], [0.5, 0.85],
  [0.3, 0.4], [0.7, 0.6], [0.4, 0.8], [0.6, 0.2],
];

function insideBox(xy, box, margin = 6) {
  return xy && xy[0] > box.x + margin && xy[1] > box.y + margin && xy[0] < box.x + box.width - margin && xy[1] < box.y + box.height - margin;
}

function tableRows(page) {
  return page.evaluate(() =>
    [...document.querySelectorAll('#routes-compare-table tbody tr[data-objective]')].map((tr) => ({
      objective: tr.dataset.objective,
      selected: tr.classList.contains('selected'),
      cells: Object.fromEntries([...tr.querySelectorAll('td[data-key]')].map((td) => [td.dataset.key, { text: td.textContent, value: td.dataset.value, best: td.classList.contains('best') }])),
    })),
  );
}

function figureRows(page) {
  return page.evaluate(() => {
    const out = {};
    for (const r of document.querySelectorAll('#routes-figures .info-row')) out[r.dataset.key] = { text: r.querySelector('dd')?.textContent ?? '', value: r.dataset.value ?? null };
    return out;
  });
}

export async function runRoutes(browser, h) {
  const { step, check, shot } = h;
  const mapId = h.args['map-id'];
  const eventId = h.args['event-id'] ?? null;
  // the refused clearance answers 422 (its console line is expected)
  const { page } = await h.openLoggedIn(browser, 'routes', new Set([422]));
  await h.waitInPage(page, `map ${mapId} ready in the list`, (id) => document.querySelector(`#map-list li[data-map-id="${id}"][data-state="ready"]`) !== null, mapId, h.mapTimeout);
  if ((await page.evaluate(() => window.navtiles.selectedMapId)) !== mapId) await page.click(`#map-list li[data-map-id="${mapId}"] .map-name`);
  const tiles = await h.waitForTiles(page, mapId);
  await h.waitInPage(page, 'the Mission panel with its Routes section (the map has cells)', () => window.navtiles.mission().available && !document.querySelector('#mission-panel').hidden && document.querySelector('#routes-section') !== null, null, h.mapTimeout);
  const map = await h.fetchMap(page, mapId);
  const auth = { Authorization: `Bearer ${h.token}` };
  const locate = async (p) => (await page.context().request.get(`${h.origin}/api/maps/${mapId}/cells/locate?x=${p[0]}&y=${p[1]}&z=${p[2]}`, { headers: auth })).ok();
  step('routes panel', { tilesLoaded: tiles.settled.tilesLoaded, cells: map.cells });

  await page.selectOption('#routes-band', 'aerial');
  check((await page.inputValue('#routes-lift')) === '8', `the aerial lift is ${await page.inputValue('#routes-lift')} m, not 8`);
  const canvas = page.locator('#viewer-canvas');
  const box = await canvas.boundingBox();
  const { min, max } = map.bounds;
  const used = new Set();

  /** Click candidate spots until the pick (start or goal) is a point inside a cell; returns the pick. */
  async function pick(which) {
    for (let i = 0; i < CAND.length; i += 1) {
      if (used.has(i)) continue;
      const [fx, fy] = CAND[i];
      const xy = await page.evaluate((q) => window.navtiles.project(q), [min[0] + fx * (max[0] - min[0]), min[1] + fy * (max[1] - min[1]), min[2]]);
      if (!insideBox(xy, box)) continue;
      await page.selectOption('#routes-click', which);
      await page.mouse.click(xy[0], xy[1]);
      await page.waitForTimeout(150);
      const r = await page.evaluate(() => window.navtiles.routes());
      const p = r[which];
      if (!p || p.kind !== 'point') continue;
      used.add(i);
      if (await locate(p.point)) return { pick: p, screen: xy, clickModeAfter: r.clickMode };
    }
    throw new Error(`no spot on the map gave a ${which} point inside a cell`);
  }

  // 1. Start and goal clicked; the click mode moves on from start to goal, then off.
  const start = await pick('start');
  check(start.clickModeAfter === 'goal', `after the start the click mode is ${start.clickModeAfter}`);
  let goal = await pick('goal');
  // the two must be far enough apart to make a route worth comparing
  while (Math.hypot(goal.pick.point[0] - start.pick.point[0], goal.pick.point[1] - start.pick.point[1]) < 0.3 * (max[0] - min[0])) goal = await pick('goal');
  check(goal.clickModeAfter === 'off', `after the goal the click mode is ${goal.clickModeAfter}`);
  for (const p of [start.pick, goal.pick]) check(Math.abs(p.point[2] - p.surface[2] - 8) < 1e-9 && p.point[0] === p.surface[0] && p.point[1] === p.surface[1], `the pick is not 8 m above its surface: ${JSON.stringify(p)}`);
  step('routes picked', { start: start.pick, goal: goal.pick, startText: await page.textContent('#routes-start'), goalText: await page.textContent('#routes-goal') });

  // 2. One route by the objective chosen.
  await page.selectOption('#routes-objective', 'shortest');
  await page.fill('#routes-speed', '5');
  await page.click('#routes-plan');
  const one = await h.waitInPage(page, 'the shortest route drawn', () => {
    const r = window.navtiles.routes();
    if (r.error) return { error: r.error };
    return !r.planning && r.routes.length === 1 && r.drawn.shortest ? r : null;
  }, null, 60000);
  check(!one.error, `planning failed: ${one.error}`);
  check(one.drawn.shortest.vertices === one.routes[0].polyline.length, `the layer draws ${one.drawn.shortest.vertices} vertices, the route has ${one.routes[0].polyline.length}`);
  check(one.drawn.shortest.cells === one.routes[0].cells.length, `the layer outlines ${one.drawn.shortest.cells} cells, the route crosses ${one.routes[0].cells.length}`);
  step('routes plan', { route: one.routes[0], drawn: one.drawn, figures: await figureRows(page) });
  await shot(page, 'routes-plan.png');

  // 3. Compare the four objectives.
  await page.click('#routes-compare');
  const all = await h.waitInPage(page, 'four routes compared', () => {
    const r = window.navtiles.routes();
    if (r.error) return { error: r.error };
    return !r.planning && r.routes.length === 4 && Object.keys(r.drawn).length >= 1 ? r : null;
  }, null, 120000);
  check(!all.error, `comparing failed: ${all.error}`);
  const table = await tableRows(page);
  check(table.length === 4, `the comparison table has ${table.length} rows`);
  await shot(page, 'routes-compare.png');
  await shot(page, 'routes-compare-table.png', page.locator('#routes-compare-table'));
  step('routes compare', { routes: all.routes, drawn: all.drawn, table, shown: all.shown });

  // 4. A row click shows that route (its cells outlined, its figures and stream plan in the panel).
  await page.click('#routes-compare-table tr[data-objective="safest"]');
  const safest = await page.evaluate(() => window.navtiles.routes());
  check(safest.shown === 'safest', `after the row click the route shown is ${safest.shown}`);
  step('routes shown', { shown: safest.shown, drawn: safest.drawn, figures: await figureRows(page), selectedRow: (await tableRows(page)).find((r) => r.selected)?.objective ?? null });

  // 5. A clearance the cells were not cut with: the server's 422 message is shown.
  await page.fill('#routes-clearance', '1000');
  await page.click('#routes-plan');
  const refused = await h.waitInPage(page, 'the refused clearance shown', () => {
    const r = window.navtiles.routes();
    const e = document.querySelector('#routes-error');
    return !r.planning && r.error && e && !e.hidden ? { error: r.error, text: e.textContent, routes: r.routes.length } : null;
  }, null, 60000);
  step('routes refused', refused);
  await page.fill('#routes-clearance', '0');

  // 6. Visibility: click the map, the cells that see the point are painted.
  await page.selectOption('#routes-click', 'visibility');
  let vis = null;
  for (const [fx, fy] of [[0.5, 0.5], [0.4, 0.45], [0.6, 0.55], [0.3, 0.3]]) {
    const xy = await page.evaluate((q) => window.navtiles.project(q), [min[0] + fx * (max[0] - min[0]), min[1] + fy * (max[1] - min[1]), min[2]]);
    if (!insideBox(xy, box)) continue;
    await page.mouse.click(xy[0], xy[1]);
    vis = await h.waitInPage(page, 'the visibility answer painted', () => {
      const r = window.navtiles.routes();
      if (r.error) return { error: r.error };
      const el = document.querySelector('#routes-visibility');
      return r.visibility && el && el.dataset.cells === String(r.visibility.cells.length) ? r : null;
    }, null, 60000);
    if (!vis.error && vis.visibility.cells.length > 0) break;
  }
  check(vis && !vis.error && vis.visibility.cells.length > 0, `no clicked point was seen by any cell: ${JSON.stringify(vis?.error ?? vis?.visibility)}`);
  await shot(page, 'routes-visibility.png');
  step('routes visibility', { visibility: vis.visibility, painted: vis.visibilityDrawn, text: await page.textContent('#routes-visibility') });

  // 7. "Plan a route to see it" on an event of the Ops tab.
  if (eventId) {
    await page.click('#tab-ops').catch(async () => page.evaluate(() => { window.location.hash = 'ops'; }));
    await h.waitInPage(page, `the event ${eventId} in the table`, (id) => document.querySelector(`tr[data-event-id="${id}"] .route-to`) !== null, eventId, 60000);
    await page.click(`tr[data-event-id="${eventId}"] .route-to`);
    const g = await h.waitInPage(page, 'the goal set to see the event, back on the maps tab', (id) => {
      const r = window.navtiles.routes();
      return window.navtiles.tab === 'maps' && r.goal && r.goal.kind === 'see_event' && r.goal.eventId === id ? r : null;
    }, eventId, 10000);
    await page.selectOption('#routes-objective', 'shortest');
    await page.click('#routes-plan');
    const seen = await h.waitInPage(page, 'the route to see the event', () => {
      const r = window.navtiles.routes();
      if (r.error) return { error: r.error };
      return !r.planning && r.routes.length === 1 && r.routes[0].vantage && r.drawn.shortest ? r : null;
    }, null, 60000);
    check(!seen.error, `planning to see the event failed: ${seen.error}`);
    await shot(page, 'routes-see-event.png');
    step('routes see event', { goal: g.goal, goalText: await page.textContent('#routes-goal'), start: seen.start, route: seen.routes[0], drawn: seen.drawn, figures: await figureRows(page) });
  }
}
