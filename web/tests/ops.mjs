// The ops dashboard scenario of e2e.mjs (`--scenario ops`): history posted before the page opens,
// live reports posted after it (they must arrive through the stream), paging, filters (query and
// stream), pause/resume with Last-Event-ID across refused reconnects, map markers, the heat layer,
// the sensor status panel and the audio clip player (an uploaded clip analysed by the server).
import { readFileSync } from 'node:fs';
import { decodePng } from './png.mjs';

/** Pixels whose channels are all within `tol` of `rgb`, outside the rectangle `skip` ({x0, y0, x1, y1} in pixels). */
export function countColour(img, rgb, tol, skip = null) {
  let n = 0;
  const p = img.rgba;
  for (let y = 0; y < img.height; y += 1) {
    for (let x = 0; x < img.width; x += 1) {
      if (skip && x >= skip.x0 && x < skip.x1 && y >= skip.y0 && y < skip.y1) continue;
      const i = (y * img.width + x) * 4;
      if (Math.abs(p[i] - rgb[0]) <= tol && Math.abs(p[i + 1] - rgb[1]) <= tol && Math.abs(p[i + 2] - rgb[2]) <= tol) n += 1;
    }
  }
  return n;
}

/** The legend's box in the canvas screenshot's pixels (the legend lies over the canvas). */
async function legendBox(page) {
  const c = await page.locator('#viewer-canvas').boundingBox();
  const l = await page.locator('#ops-legend').boundingBox();
  if (!c || !l) return null;
  return { x0: Math.floor(l.x - c.x), y0: Math.floor(l.y - c.y), x1: Math.ceil(l.x - c.x + l.width), y1: Math.ceil(l.y - c.y + l.height) };
}

const SIREN_RGB = [0xff, 0x9f, 0x1c];
const STREET_X = 25;
const HISTORY_READINGS = 120;

/** What the 3D view draws now: tiles, points and the canvas size (drawing buffer and CSS pixels). */
function viewState(page) {
  return page.evaluate(() => {
    const n = window.navtiles;
    const c = document.querySelector('#viewer-canvas');
    return { tilesLoaded: n.tilesLoaded, pointsDrawn: n.pointsDrawn, loadProgress: n.loadProgress, canvas: [c.width, c.height], css: [c.clientWidth, c.clientHeight], render: n.renderInfo() };
  });
}

function iso(ms) {
  return new Date(ms).toISOString();
}

export async function runOps(browser, h) {
  const { origin, token, step, check, waitInPage, shot } = h;
  const acoustic = h.args['acoustic-sensor'];
  const radiation = h.args['radiation-sensor'];
  const auth = { Authorization: `Bearer ${token}` };
  const apiCtx = await browser.newContext();
  const api = apiCtx.request;

  async function post(reports) {
    const r = await api.post(`${origin}/api/reports`, { headers: auth, data: { reports } });
    const body = await r.json();
    check(r.ok(), `POST /api/reports answered ${r.status()}: ${JSON.stringify(body)}`);
    check(body.accepted === reports.length, `POST /api/reports accepted ${body.accepted} of ${reports.length}`);
    return body;
  }
  async function sensors() {
    const r = await api.get(`${origin}/api/sensors`, { headers: auth });
    check(r.ok(), `GET /api/sensors answered ${r.status()}`);
    return Object.fromEntries((await r.json()).sensors.map((s) => [s.id, s]));
  }
  const t0 = Date.now();

  // 1. History, before the page opens: an acoustic event two hours old (the sensor is stale) and
  //    a radiation drive along a street over the last ten minutes (more than one page of events).
  const history = [
    { id: 'hist-gunshot', sensor_id: acoustic, time: iso(t0 - 2 * 3600_000), type: 'acoustic_event', label: 'gun_shot', confidence: 0.66, battery_pct: 64 },
  ];
  for (let i = 0; i < HISTORY_READINGS; i += 1) {
    const y = -55 + (110 * i) / (HISTORY_READINGS - 1);
    history.push({
      id: `hist-drive-${i}`, sensor_id: radiation, time: iso(t0 - 600_000 + i * 4000), type: 'radiation',
      cpm: Math.round((28 + 520 * Math.exp(-(((y - 10) / 9) ** 2))) * 10) / 10, position: { x: STREET_X, y, z: 1 },
      ...(i === HISTORY_READINGS - 1 ? { battery_v: 3.7 } : {}),
    });
  }
  await post(history);
  step('ops history posted', { reports: history.length });

  // 2. The page: log in, open the Ops tab, wait for the map, the stream and the first page.
  const { ctx, page } = await h.openLoggedIn(browser, 'ops', new Set([503]));
  const streamRequests = [];
  page.on('request', (r) => {
    if (r.url().includes('/api/events/stream')) streamRequests.push({ t: Date.now(), lastEventId: r.headers()['last-event-id'] ?? null, url: r.url() });
  });
  await page.click('#tab-ops');
  check(new URL(page.url()).hash === '#ops', `the Ops tab did not set #ops in the address: ${page.url()}`);
  const mapId = await waitInPage(page, 'a map to be shown', () => (window.navtiles.state === 'viewing' ? window.navtiles.selectedMapId : null), null, h.tilesTimeout);
  await h.waitForTiles(page, mapId);
  const opened = await waitInPage(
    page,
    'the event stream to open and the first page to load',
    () => {
      const o = window.navtiles.ops();
      return o.stream.state === 'open' && o.pagesLoaded >= 1 && o.sensors >= 2 ? o : null;
    },
    null,
    20000,
  );
  const rowsOf = () =>
    page.$$eval('#events-body tr', (trs) =>
      trs.map((t) => ({
        id: t.dataset.eventId, report: t.dataset.reportId ?? null, label: t.dataset.label, sensor: t.dataset.sensorId,
        source: t.dataset.source, type: t.dataset.type, confidence: t.dataset.confidence, clip: t.dataset.clip ?? null,
        playButtons: t.querySelectorAll('button.play-clip').length, time: t.querySelector('.c-time')?.dataset.time ?? null,
      })),
    );
  const health = () =>
    page.$$eval('#sensor-list li', (lis) =>
      Object.fromEntries(
        lis.map((li) => [
          li.dataset.sensorId,
          {
            health: li.dataset.health, stale: li.classList.contains('stale'),
            lastTime: li.querySelector('.last-report')?.dataset.time ?? null, lastText: li.querySelector('.last-report')?.textContent ?? '',
            battery: li.querySelector('.battery')?.textContent ?? '', reports: li.querySelector('.report-count')?.dataset.count ?? null,
          },
        ]),
      ),
    );
  let rows = await rowsOf();
  check(rows.length === 100 && opened.hasMore, `the first page should hold 100 of ${history.length} events with more to load: ${rows.length} rows, hasMore ${opened.hasMore}`);
  check(rows.every((r) => r.playButtons === 0), 'a report event has a play button');
  const initialHealth = await health();
  check(initialHealth[acoustic]?.health === 'stale', `the acoustic sensor (last report 2 h ago) is not stale: ${JSON.stringify(initialHealth[acoustic])}`);
  check(initialHealth[radiation]?.health === 'ok', `the radiation sensor (reporting) is not ok: ${JSON.stringify(initialHealth[radiation])}`);
  await waitInPage(page, 'the heat layer and the sensor pins', () => window.navtiles.heatTexels > 0 && window.navtiles.sensorMarkers === 2, null, 10000);
  step('ops opened', {
    mapId, rows: rows.length, hasMore: opened.hasMore, stream: opened.stream, health: initialHealth,
    sensorMarkers: await page.evaluate(() => window.navtiles.sensorMarkers),
    eventMarkers: await page.evaluate(() => window.navtiles.eventMarkers),
    heatTexels: await page.evaluate(() => window.navtiles.heatTexels),
  });

  // 3. Paging: "Load older events" brings the rest (the old acoustic event among them).
  await page.click('#events-more');
  const paged = await waitInPage(
    page,
    'the second page',
    (n) => {
      const o = window.navtiles.ops();
      return o.rows === n && !o.hasMore && window.navtiles.eventMarkers === 1 ? { rows: o.rows, pagesLoaded: o.pagesLoaded, eventMarkers: window.navtiles.eventMarkers } : null;
    },
    history.length,
    10000,
  );
  check(await page.locator('#events-more').isHidden(), '"Load older events" is still shown after the last page');
  rows = await rowsOf();
  check(rows[rows.length - 1].report === 'hist-gunshot', `the oldest row should be the 2 h old event, is ${JSON.stringify(rows[rows.length - 1])}`);
  step('ops paged', paged);
  await page.waitForTimeout(600);
  const before = decodePng(await shot(page, 'ops-canvas-before.png', page.locator('#viewer-canvas')));
  const skipBefore = await legendBox(page);

  // 4. Live: reports posted now must appear through the stream, newest first, within seconds.
  const tl = Date.now();
  const live = [
    { id: 'live-siren', sensor_id: acoustic, time: iso(tl), type: 'acoustic_event', label: 'siren', confidence: 0.91, battery_pct: 71, battery_v: 3.64 },
    { id: 'live-bark', sensor_id: acoustic, time: iso(tl + 500), type: 'acoustic_event', label: 'dog_bark', confidence: 0.32, position: { x: -20, y: 15, z: 1.5 } },
  ];
  for (let i = 0; i < 5; i += 1) {
    live.push({ id: `live-rad-${i}`, sensor_id: radiation, time: iso(tl + 1000 * (i + 1)), type: 'radiation', cpm: 900 + 50 * i, position: { x: -60 + 5 * i, y: 3, z: 1 } });
  }
  const receivedBefore = (await page.evaluate(() => window.navtiles.ops())).stream.received;
  const pagesBefore = paged.pagesLoaded;
  const tPost = Date.now();
  await post(live);
  const tAnswer = Date.now();
  await waitInPage(
    page,
    'the live reports in the table',
    (ids) => ids.every((id) => document.querySelector(`#events-body tr[data-report-id="${id}"]`)),
    live.map((r) => r.id),
    10000,
  );
  const latency = (Date.now() - tAnswer) / 1000;
  const afterLive = await page.evaluate(() => window.navtiles.ops());
  rows = await rowsOf();
  const expectedTop = [...live].sort((a, b) => Date.parse(b.time) - Date.parse(a.time)).map((r) => r.id);
  check(
    JSON.stringify(rows.slice(0, live.length).map((r) => r.report)) === JSON.stringify(expectedTop),
    `live rows are not on top, newest first: ${JSON.stringify(rows.slice(0, live.length).map((r) => r.report))} vs ${JSON.stringify(expectedTop)}`,
  );
  check(afterLive.pagesLoaded === pagesBefore, `the table reloaded a page (${pagesBefore} → ${afterLive.pagesLoaded}) instead of taking the stream`);
  check(afterLive.stream.received - receivedBefore === live.length, `the stream delivered ${afterLive.stream.received - receivedBefore} events for ${live.length} reports`);
  // The status panel follows: the acoustic sensor reports again, with the live battery values.
  const api1 = await sensors();
  const liveHealth = await waitInPage(
    page,
    'the sensor panel to show the new last report',
    ([id, t]) => {
      const li = document.querySelector(`#sensor-list li[data-sensor-id="${id}"]`);
      return li && li.querySelector('.last-report')?.dataset.time === t && li.dataset.health === 'ok' ? true : null;
    },
    [acoustic, api1[acoustic].status.last_report_time],
    10000,
  ).then(() => health());
  const markers = await waitInPage(
    page,
    'event markers for the three acoustic events',
    () => (window.navtiles.eventMarkers === 3 ? { eventMarkers: 3, sensorMarkers: window.navtiles.sensorMarkers, heatTexels: window.navtiles.heatTexels } : null),
    null,
    10000,
  );
  await page.locator('.events-scroll').evaluate((e) => e.scrollTo(0, 0));
  await page.waitForTimeout(600);
  const after = decodePng(await shot(page, 'ops-canvas.png', page.locator('#viewer-canvas')));
  await shot(page, 'ops.png');
  step('ops live', {
    view: await viewState(page),
    post_s: (tAnswer - tPost) / 1000, latency_s: latency, received: afterLive.stream.received - receivedBefore, topRows: rows.slice(0, live.length),
    health: liveHealth, api: { [acoustic]: api1[acoustic].status, [radiation]: api1[radiation].status }, markers,
    sirenPixels: { before: countColour(before, SIREN_RGB, 40, skipBefore), after: countColour(after, SIREN_RGB, 40, await legendBox(page)) },
  });

  // 5. Filters: the query reloads, and the stream's events are filtered in the browser too.
  await page.fill('#filter-min-confidence', '0.5');
  await page.locator('#filter-min-confidence').dispatchEvent('change');
  const conf = await waitInPage(
    page,
    'the min-confidence filter',
    (n) => {
      const o = window.navtiles.ops();
      const r = [...document.querySelectorAll('#events-body tr')];
      return o.pagesLoaded > n && r.length === 2 && window.navtiles.eventMarkers === 2 && window.navtiles.heatTexels > 0
        ? { rows: r.map((t) => t.dataset.reportId), eventMarkers: window.navtiles.eventMarkers, heatTexels: window.navtiles.heatTexels }
        : null;
    },
    pagesBefore,
    10000,
  );
  const rec2 = (await page.evaluate(() => window.navtiles.ops())).stream.received;
  const tl2 = Date.now();
  await post([
    { id: 'live-horn-low', sensor_id: acoustic, time: iso(tl2), type: 'acoustic_event', label: 'car_horn', confidence: 0.2 },
    { id: 'live-horn-high', sensor_id: acoustic, time: iso(tl2 + 100), type: 'acoustic_event', label: 'car_horn', confidence: 0.8 },
  ]);
  await waitInPage(page, 'the confident live event and its marker', () => document.querySelector('#events-body tr[data-report-id="live-horn-high"]') !== null && window.navtiles.eventMarkers === 3, null, 10000);
  await waitInPage(page, 'both live events to reach the stream', (n) => window.navtiles.ops().stream.received >= n + 2, rec2, 10000);
  await page.waitForTimeout(500);
  const filteredRows = await rowsOf();
  check(!filteredRows.some((r) => r.report === 'live-horn-low'), 'an event below the minimum confidence came into the table from the stream');
  check(filteredRows.every((r) => Number(r.confidence) >= 0.5), `rows below the minimum confidence: ${JSON.stringify(filteredRows)}`);
  await shot(page, 'ops-filtered.png');
  step('ops filter confidence', { ...conf, view: await viewState(page), afterLive: filteredRows.map((r) => r.report), eventMarkersAfterLive: await page.evaluate(() => window.navtiles.eventMarkers) });

  await page.fill('#filter-min-confidence', '');
  await page.fill('#filter-label', 'siren');
  await page.locator('#filter-label').dispatchEvent('change');
  const bySiren = await waitInPage(
    page,
    'the label filter',
    () => {
      const r = [...document.querySelectorAll('#events-body tr')];
      return r.length > 0 && r.every((t) => t.dataset.label === 'siren') && window.navtiles.ops().filters.labels.join() === 'siren' ? r.map((t) => t.dataset.reportId) : null;
    },
    null,
    10000,
  );
  await page.fill('#filter-label', '');
  await page.locator('#filter-label').dispatchEvent('change');
  await page.selectOption('#filter-sensor', radiation);
  const bySensor = await waitInPage(
    page,
    'the sensor filter',
    (id) => {
      const o = window.navtiles.ops();
      const r = [...document.querySelectorAll('#events-body tr')];
      return o.filters.sensorIds.join() === id && o.filters.labels.length === 0 && r.length === 100 && r.every((t) => t.dataset.sensorId === id) ? { rows: r.length, hasMore: o.hasMore } : null;
    },
    radiation,
    10000,
  );
  await page.selectOption('#filter-sensor', '');
  await page.selectOption('#filter-source', 'audio');
  const byAudioSource = await waitInPage(
    page,
    'the source filter',
    () => {
      const o = window.navtiles.ops();
      return o.filters.sources.join() === 'audio' && o.pagesLoaded > 0 && !document.querySelector('#events-empty').hidden ? { rows: o.rows } : null;
    },
    null,
    10000,
  );
  await page.selectOption('#filter-source', '');
  const future = new Date(Date.now() + 3600_000);
  const pad = (n) => String(n).padStart(2, '0');
  await page.fill('#filter-since', `${future.getFullYear()}-${pad(future.getMonth() + 1)}-${pad(future.getDate())}T${pad(future.getHours())}:${pad(future.getMinutes())}:00`);
  await page.locator('#filter-since').dispatchEvent('change');
  const byTime = await waitInPage(
    page,
    'the time filter (from an hour ahead: nothing)',
    () => {
      const o = window.navtiles.ops();
      const n = window.navtiles;
      return o.filters.since !== null && o.rows === 0 && !document.querySelector('#events-empty').hidden && n.eventMarkers === 0 && n.heatTexels === 0
        ? { since: o.filters.since, rows: o.rows, eventMarkers: n.eventMarkers, heatTexels: n.heatTexels }
        : null;
    },
    null,
    10000,
  );
  await page.click('#filter-clear');
  const cleared = await waitInPage(
    page,
    'the filters to clear',
    (n) => {
      const o = window.navtiles.ops();
      return o.filters.since === null && o.rows === 100 && o.hasMore ? { rows: o.rows, total: n } : null;
    },
    history.length + live.length + 1,
    10000,
  );
  step('ops filters', { bySiren, bySensor, byAudioSource, byTime, cleared });

  // 6. Pause; a report posted meanwhile; resume through two refused reconnects: the stream
  //    resumes with Last-Event-ID and the missed report arrives.
  await page.click('#stream-toggle');
  await waitInPage(page, 'the stream to pause', () => window.navtiles.ops().stream.state === 'stopped', null, 5000);
  const lastSeq = (await page.evaluate(() => window.navtiles.ops())).stream.lastSeq;
  let refused = 0;
  await page.route('**/api/events/stream**', async (route) => {
    if (refused < 2) {
      refused += 1;
      await route.fulfill({ status: 503, contentType: 'application/json', body: JSON.stringify({ error: { code: 'unavailable', message: 'test: the server is restarting', details: null } }) });
    } else {
      await route.continue();
    }
  });
  await post([{ id: 'paused-siren', sensor_id: acoustic, time: iso(Date.now()), type: 'acoustic_event', label: 'siren', confidence: 0.7 }]);
  await page.waitForTimeout(1200);
  check((await page.$('#events-body tr[data-report-id="paused-siren"]')) === null, 'a report reached the table while the stream was paused');
  const requestsBefore = streamRequests.length;
  const seen = [];
  const poll = setInterval(() => {
    page
      .evaluate(() => window.navtiles.ops().stream)
      .then((s) => {
        const last = seen[seen.length - 1];
        if (!last || last.state !== s.state || last.failures !== s.failures) seen.push({ state: s.state, failures: s.failures, retryInMs: s.retryInMs });
      })
      .catch(() => {});
  }, 50);
  const tResume = Date.now();
  await page.click('#stream-toggle');
  try {
    await waitInPage(page, 'the missed report after resuming', () => document.querySelector('#events-body tr[data-report-id="paused-siren"]') !== null && window.navtiles.ops().stream.state === 'open', null, 20000);
  } finally {
    clearInterval(poll);
  }
  await page.unroute('**/api/events/stream**');
  const resumed = streamRequests.slice(requestsBefore);
  check(resumed.length === 3, `expected 2 refused and 1 accepted reconnect, saw ${resumed.length} requests`);
  check(resumed.every((r) => r.lastEventId === String(lastSeq)), `reconnects did not resume after seq ${lastSeq}: ${JSON.stringify(resumed)}`);
  const gaps = resumed.slice(1).map((r, i) => r.t - resumed[i].t);
  step('ops resume', { lastSeq, resume_s: (Date.now() - tResume) / 1000, lastEventIds: resumed.map((r) => r.lastEventId), gaps_ms: gaps, states: seen });

  // 7. Audio: a clip uploaded now is analysed by the server; its events arrive through the stream
  //    (the source filter lets them in and keeps a report out); a click on an event's map marker
  //    plays the clip from the event's onset to its offset, fetched with the key.
  await page.selectOption('#filter-source', 'audio');
  await waitInPage(page, 'the source filter', () => window.navtiles.ops().filters.sources.join() === 'audio' && window.navtiles.ops().rows === 0, null, 10000);
  const clipRequests = [];
  page.on('request', (r) => {
    if (r.url().includes('/api/clips/')) clipRequests.push({ url: new URL(r.url()).pathname, authorization: r.headers().authorization ?? null });
  });
  const clipBytes = readFileSync(h.args.audio);
  const clipStart = Date.now() - 10_000;
  const up = await api.post(`${origin}/api/sensors/${acoustic}/audio`, {
    headers: auth,
    multipart: { file: { name: 'siren-synth.wav', mimeType: 'audio/wav', buffer: clipBytes }, start_time: iso(clipStart) },
  });
  check(up.status() === 202, `POST /api/sensors/${acoustic}/audio answered ${up.status()}: ${await up.text()}`);
  const { clip_id: clipId } = await up.json();
  await post([{ id: 'during-audio', sensor_id: acoustic, time: iso(Date.now()), type: 'acoustic_event', label: 'siren', confidence: 0.9 }]);
  const tUpload = Date.now();
  const audioRows = await waitInPage(
    page,
    'the clip\'s events in the table (live)',
    (id) => {
      const r = [...document.querySelectorAll('#events-body tr')];
      return r.length > 0 && r.every((t) => t.dataset.source === 'audio' && t.dataset.clip === id) && window.navtiles.eventMarkers === r.length
        ? r.map((t) => ({ id: t.dataset.eventId, label: t.dataset.label, confidence: Number(t.dataset.confidence), buttons: t.querySelectorAll('button.play-clip').length }))
        : null;
    },
    clipId,
    30000,
  );
  const analysed_s = (Date.now() - tUpload) / 1000;
  check(audioRows.every((r) => r.buttons === 1), `an audio event has no play button: ${JSON.stringify(audioRows)}`);
  check((await page.$('#events-body tr[data-report-id="during-audio"]')) === null, 'a report came through the audio source filter');
  const clipMeta = await (await api.get(`${origin}/api/clips/${clipId}`, { headers: auth })).json();
  const evs = (await (await api.get(`${origin}/api/events?source=audio&limit=100`, { headers: auth })).json()).events.filter((e) => e.clip_id === clipId);
  const target = [...evs].sort((a, b) => b.offset_s - b.onset_s - (a.offset_s - a.onset_s))[0];
  await page.waitForTimeout(400);
  const at = await page.evaluate((id) => window.navtiles.eventMarkerScreen(id), target.id);
  check(at !== null, 'the audio event has no marker on screen');
  await page.mouse.click(at[0], at[1]);
  const played = await waitInPage(
    page,
    'the clip to play after a click on its marker',
    (id) => {
      const o = window.navtiles.ops();
      const a = document.querySelector('#clip-audio');
      return o.selectedEventId === id && o.clip.played >= 1 && o.clip.src?.startsWith('blob:') && a && !a.paused
        ? { clip: o.clip, currentTime: a.currentTime, duration: a.duration, selectedRow: document.querySelector('#events-body tr.selected')?.dataset.eventId ?? null }
        : null;
    },
    target.id,
    10000,
  );
  check(played.selectedRow === target.id, `the clicked marker's row is not selected: ${played.selectedRow}`);
  check(played.currentTime >= target.onset_s - 0.05, `the clip did not start at the event's onset ${target.onset_s} s (at ${played.currentTime} s)`);
  await shot(page, 'ops-audio.png');
  const stopped = await waitInPage(
    page,
    "the clip to stop at the event's offset",
    () => (document.querySelector('#clip-audio').paused ? document.querySelector('#clip-audio').currentTime : null),
    null,
    Math.max(6000, (target.offset_s - target.onset_s) * 1000 + 4000),
  );
  await page.click(`#events-body tr[data-event-id="${target.id}"] button.play-clip`);
  const replay = await waitInPage(page, 'the play button to play the clip again', (n) => (window.navtiles.ops().clip.played > n ? window.navtiles.ops().clip : null), played.clip.played, 10000);
  step('ops audio', { clipId, analysed_s, rows: audioRows, target, clip: clipMeta, played, stoppedAt_s: stopped, replay, clipRequests, wavBytes: clipBytes.length });
  await page.selectOption('#filter-source', '');

  // 8. The Maps tab hides the dashboard and the overlay.
  await page.click('#tab-maps');
  const mapsTab = await waitInPage(
    page,
    'the Maps tab without the overlay',
    () => (window.navtiles.tab === 'maps' && window.navtiles.eventMarkers === 0 && window.navtiles.sensorMarkers === 0 && document.querySelector('#ops-events').offsetParent === null ? { tab: 'maps' } : null),
    null,
    5000,
  );
  step('ops maps tab', { ...mapsTab, hash: new URL(page.url()).hash });
  await ctx.close();
  await apiCtx.close();
  check(h.summary.pageErrors.length === 0, `uncaught page errors: ${h.summary.pageErrors.join(' | ')}`);
  check(h.summary.consoleErrors.length === 0, `console errors: ${h.summary.consoleErrors.join(' | ')}`);
}
