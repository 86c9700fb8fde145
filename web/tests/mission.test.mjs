// Unit tests of the viewer's mission planning (no three.js, no DOM): the path from clicked points,
// positions along it, the download schedule of a stream plan, the held set a fly-through merges its
// cell and delta GLBs into (seeded random cell sets against the server's delta rule), reading a
// GLB's node extras, the chart's series and layout, transfer sizes and the API client's routes.
// Run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';
import { rng } from './helpers.mjs';

const core = '../node_modules/.navtiles-test/core';
const { missionPath, arcLengths, pathLength, pointAt, flightSchedule, cellAt, downloadsDue, cellGlbPath, deltaGlbPath, upgradeGlbPath, missingPath, unflyableReason, planTotals, wallSeconds, isAltitudeMode, isPathPreset, isStreamLod, isStreamDeltas, STREAM_LODS, STREAM_DELTAS } =
  await import(`${core}/mission.js`);
const { HeldSet, glbFeatureLevels } = await import(`${core}/heldSet.js`);
const { cumulativeBytes, bandwidthBins, binWidth, niceTicks, linearScale, chartLayout, formatSiBytes } = await import(`${core}/streamChart.js`);
const { ApiClient, transferSize } = await import(`${core}/ApiClient.js`);

const LEVELS = ['fine', 'medium', 'coarse'];
const FINENESS = { fine: 2, medium: 1, coarse: 0 };

describe('missionPath', () => {
  const clicks = [[0, 0, 1], [10, 0, 5], [10, 10, 2]];
  it('ground: each point lifted above its own surface', () => {
    assert.deepEqual(missionPath(clicks, 'ground', 1.5), [[0, 0, 2.5], [10, 0, 6.5], [10, 10, 3.5]]);
  });
  it('aerial: one altitude above the highest point', () => {
    assert.deepEqual(missionPath(clicks, 'aerial', 6), [[0, 0, 11], [10, 0, 11], [10, 10, 11]]);
  });
  it('presets: loop closes, out-and-back returns along the same points', () => {
    const loop = missionPath(clicks, 'aerial', 0, 'loop');
    assert.equal(loop.length, 4);
    assert.deepEqual(loop[3], loop[0]);
    const ob = missionPath(clicks, 'aerial', 0, 'out-and-back');
    assert.deepEqual(ob.map((p) => p.slice(0, 2)), [[0, 0], [10, 0], [10, 10], [10, 0], [0, 0]]);
    // a loop of two points would retrace itself: left as clicked
    assert.equal(missionPath(clicks.slice(0, 2), 'ground', 1, 'loop').length, 2);
  });
  it('drops repeated clicks and refuses a non-finite height', () => {
    assert.equal(missionPath([[1, 2, 3], [1, 2, 3], [4, 5, 6]], 'ground', 1).length, 2);
    assert.throws(() => missionPath(clicks, 'ground', Number.NaN), RangeError);
    assert.deepEqual(missionPath([], 'aerial', 5), []);
  });
  it('guards', () => {
    assert.ok(isAltitudeMode('ground') && isAltitudeMode('aerial') && !isAltitudeMode('roof'));
    assert.ok(isPathPreset('loop') && !isPathPreset('circle'));
    assert.deepEqual([...STREAM_LODS], ['auto', 'fine', 'medium', 'coarse']);
    assert.ok(STREAM_LODS.every(isStreamLod) && !isStreamLod('ultra'));
    assert.deepEqual([...STREAM_DELTAS], ['exact', 'upgrade', 'cached', 'planned']);
    assert.ok(STREAM_DELTAS.every(isStreamDeltas) && !isStreamDeltas('fuzzy'));
  });
});

describe('positions along the path', () => {
  const path = [[0, 0, 0], [3, 4, 0], [3, 4, 0], [3, 4, 12]];
  it('arc lengths and length', () => {
    assert.deepEqual(arcLengths(path), [0, 5, 5, 17]);
    assert.equal(pathLength(path), 17);
  });
  it('pointAt interpolates, clamps and skips zero-length legs', () => {
    const cum = arcLengths(path);
    assert.deepEqual(pointAt(path, 2.5, cum).point, [1.5, 2, 0]);
    assert.deepEqual(pointAt(path, 2.5, cum).direction, [0.6, 0.8, 0]);
    assert.deepEqual(pointAt(path, 5, cum).point, [3, 4, 0]);
    const up = pointAt(path, 11, cum);
    assert.deepEqual(up.point, [3, 4, 6]);
    assert.deepEqual(up.direction, [0, 0, 1]);
    assert.deepEqual(pointAt(path, -3, cum).point, [0, 0, 0]);
    assert.deepEqual(pointAt(path, 99, cum).point, [3, 4, 12]);
    assert.throws(() => pointAt([], 0), RangeError);
  });
  it('random polylines: the point at s is s along the path (seeded)', () => {
    const r = rng(7);
    for (let trial = 0; trial < 50; trial += 1) {
      const pts = Array.from({ length: 2 + Math.floor(r() * 6) }, () => [r() * 100, r() * 100, r() * 20]);
      const cum = arcLengths(pts);
      const total = cum[cum.length - 1];
      let prev = pts[0];
      let walked = 0;
      for (let k = 1; k <= 20; k += 1) {
        const s = (k / 20) * total;
        const p = pointAt(pts, s, cum).point;
        walked += Math.hypot(p[0] - prev[0], p[1] - prev[1], p[2] - prev[2]);
        prev = p;
        assert.ok(walked <= s + 1e-6, `chord sum ${walked} beyond arc length ${s}`);
      }
      assert.ok(Math.abs(prev[0] - pts[pts.length - 1][0]) < 1e-9);
    }
  });
  it('wall seconds at a time scale', () => {
    assert.equal(wallSeconds(10, 5), 2);
    assert.throws(() => wallSeconds(1, 0), RangeError);
  });
});

const PLAN = {
  cells: [4, 5, 9, 5],
  initial_bytes: 1000,
  transitions: [
    { t_s: 0.5, from: 4, to: 5, bytes: 200, kind: 'delta' },
    { t_s: 1.25, from: 5, to: 9, bytes: 800, kind: 'cell' },
    { t_s: 2.0, from: 9, to: 5, bytes: 300, kind: 'delta' },
  ],
  total_bytes: 2300,
  duration_s: 3.2,
  mean_bandwidth_bps: 2300 / 3.2,
  length_m: 64,
  outside_m: 0.5,
  speed_mps: 20,
  lod: 'auto',
};

describe('flightSchedule', () => {
  it('the first cell, then one GLB per transition on its route', () => {
    const s = flightSchedule('m 1', PLAN);
    assert.equal(s.length, 1 + PLAN.transitions.length);
    assert.deepEqual(s.map((d) => d.path), ['/tiles/m%201/cells/4.glb', '/tiles/m%201/cells/4/to/5.glb', '/tiles/m%201/cells/9.glb', '/tiles/m%201/cells/9/to/5.glb']);
    assert.deepEqual(s.map((d) => d.plannedBytes), [1000, 200, 800, 300]);
    assert.equal(s.reduce((a, d) => a + d.plannedBytes, 0), PLAN.total_bytes);
    assert.deepEqual(s.map((d) => d.kind), ['cell', 'delta', 'cell', 'delta']);
    assert.ok(s.every((d) => d.method === 'GET'));
    assert.equal(cellGlbPath('a', 3), '/tiles/a/cells/3.glb');
    assert.equal(deltaGlbPath('a', 3, 7), '/tiles/a/cells/3/to/7.glb');
    assert.equal(upgradeGlbPath('a', 3, 7), '/tiles/a/cells/3/upgrade/7.glb');
    assert.equal(missingPath('a', 7), '/api/maps/a/cells/7/missing');
  });
  it('upgrade and missing transitions: their routes, the missing one a POST', () => {
    const kinds = (k) => ({ ...PLAN, transitions: PLAN.transitions.map((t) => ({ ...t, kind: t.kind === 'cell' ? 'cell' : k })) });
    const up = flightSchedule('m', kinds('upgrade'));
    assert.deepEqual(up.map((d) => d.path), ['/tiles/m/cells/4.glb', '/tiles/m/cells/4/upgrade/5.glb', '/tiles/m/cells/9.glb', '/tiles/m/cells/9/upgrade/5.glb']);
    const miss = flightSchedule('m', kinds('missing'));
    assert.deepEqual(miss.map((d) => [d.method, d.path]), [['GET', '/tiles/m/cells/4.glb'], ['POST', '/api/maps/m/cells/5/missing'], ['GET', '/tiles/m/cells/9.glb'], ['POST', '/api/maps/m/cells/5/missing']]);
  });
  it('with a lookahead: the first download is the missing route too, and every POST carries its cells ahead', () => {
    const plan = {
      ...PLAN, lookahead_s: 2, initial_ahead: [5, 9],
      transitions: PLAN.transitions.map((t, i) => ({ ...t, kind: 'missing', ahead: i === 0 ? [9] : [] })),
    };
    const s = flightSchedule('m', plan);
    assert.deepEqual(s.map((d) => [d.method, d.path]), [['POST', '/api/maps/m/cells/4/missing'], ['POST', '/api/maps/m/cells/5/missing'], ['POST', '/api/maps/m/cells/9/missing'], ['POST', '/api/maps/m/cells/5/missing']]);
    assert.deepEqual(s.map((d) => d.ahead), [[5, 9], [9], [], []]);
    assert.deepEqual(s.map((d) => d.plannedBytes), [1000, 200, 800, 300]);
    // no lookahead (or an older server without the fields): the first cell GLB, no cells ahead
    assert.deepEqual(flightSchedule('m', { ...plan, lookahead_s: 0 }).map((d) => [d.kind, d.ahead]).slice(0, 1), [['cell', []]]);
    assert.ok(flightSchedule('m', PLAN).every((d) => d.ahead.length === 0));
  });
  it('planned: every download is the missing route, each naming the cells the path passes after it', () => {
    const plan = { ...PLAN, deltas: 'planned', transitions: PLAN.transitions.map((t) => ({ ...t, kind: 'missing' })) };
    const s = flightSchedule('m', plan);
    assert.deepEqual(s.map((d) => [d.method, d.path]), [['POST', '/api/maps/m/cells/4/missing'], ['POST', '/api/maps/m/cells/5/missing'], ['POST', '/api/maps/m/cells/9/missing'], ['POST', '/api/maps/m/cells/5/missing']]);
    assert.deepEqual(s.map((d) => d.route), [PLAN.cells.slice(1), PLAN.cells.slice(2), PLAN.cells.slice(3), []]);
    assert.ok(flightSchedule('m', PLAN).every((d) => d.route.length === 0));
  });
  it('buffered: held transitions are steps without a download', () => {
    const plan = {
      ...PLAN, deltas: 'planned', lookahead_s: 3, refill_s: 1, initial_ahead: [5, 9],
      transitions: PLAN.transitions.map((t, i) => (i < 2 ? { ...t, kind: 'held', bytes: 0, ahead: [] } : { ...t, kind: 'missing', ahead: [] })),
    };
    const s = flightSchedule('m', plan);
    assert.deepEqual(s.map((d) => [d.index, d.kind, d.method, d.path, d.cell]), [[0, 'missing', 'POST', '/api/maps/m/cells/4/missing', 4], [1, 'held', null, null, 5], [2, 'held', null, null, 9], [3, 'missing', 'POST', '/api/maps/m/cells/5/missing', 5]]);
    assert.deepEqual(s.map((d) => d.route), [PLAN.cells.slice(1), [], [], []]);
    assert.deepEqual(s.map((d) => d.ahead), [[5, 9], [], [], []]);
    assert.deepEqual(s.map((d) => d.plannedBytes), [1000, 0, 0, 300]);
    assert.deepEqual([0.2, 0.5, 1.3, 2.0].map((t) => cellAt(plan, t)), [4, 5, 9, 5]);
  });
  it('refuses an unknown transition kind and an empty plan; forced-LOD plans cannot be flown', () => {
    assert.throws(() => flightSchedule('m', { ...PLAN, transitions: [{ ...PLAN.transitions[0], kind: 'teleport' }] }), RangeError);
    assert.throws(() => flightSchedule('m', { ...PLAN, cells: [] }), RangeError);
    assert.equal(unflyableReason(PLAN), null);
    assert.match(unflyableReason({ lod: 'coarse' }), /forced to coarse/);
  });
  it('downloads due by flight time', () => {
    const s = flightSchedule('m', PLAN);
    assert.deepEqual([0, 0.49, 0.5, 1.3, 2.0, 99].map((t) => downloadsDue(s, t)), [1, 1, 2, 3, 4, 4]);
  });
  it('totals in panel units', () => {
    const t = planTotals(PLAN);
    assert.equal(t.meanKBps, 2300 / 3.2 / 1000);
    assert.equal(t.cells, 4);
    assert.equal(t.transitions, 3);
  });
});

/** A random map: per cell a set feature → level; "neighbours" are any pair. */
function randomSets(r, cells, features) {
  return Array.from({ length: cells }, () => {
    const m = new Map();
    for (let f = -3; f < features; f += 1) if (r() < 0.4) m.set(f, LEVELS[Math.floor(r() * 3)]);
    return m;
  });
}

const items = (m, tag) => [...m].map(([feature, lod]) => ({ feature, lod, payload: `${tag}:${feature}:${lod}` }));
/** The server's delta a → b: b's items that a's set lacks (a new feature, or another level). */
const exactDelta = (a, b) => new Map([...b].filter(([f, l]) => a.get(f) !== l));
/** An upgrade a → b: b's items that a does not cover (a new feature, or finer than a holds). */
const upgradeDelta = (held, b) => new Map([...b].filter(([f, l]) => !held.has(f) || FINENESS[l] > FINENESS[held.get(f)]));

describe('HeldSet', () => {
  it('exact deltas: after every transition the held set is the entered cell set (seeded walks)', () => {
    const r = rng(11);
    for (let trial = 0; trial < 40; trial += 1) {
      const sets = randomSets(r, 8, 30);
      const held = new HeldSet(trial % 2 ? 4096 : 3);
      let cur = Math.floor(r() * sets.length);
      held.loadCell(items(sets[cur], 'c'));
      const live = new Set(held.values().map((i) => i.payload));
      for (let step = 0; step < 25; step += 1) {
        const next = Math.floor(r() * sets.length);
        const whole = r() < 0.15;
        const change = whole ? held.loadCell(items(sets[next], `c${step}`)) : held.mergeDelta(items(exactDelta(sets[cur], sets[next]), `d${step}`), sets[next].keys());
        assert.deepEqual(held.levels(), [...sets[next]].map(([feature, lod]) => ({ feature, lod })).sort((a, b) => a.feature - b.feature));
        assert.deepEqual(change.missing, []);
        // what is shown/hidden keeps the drawn set equal to the held payloads
        for (const i of change.hidden) live.delete(i.payload);
        for (const i of change.shown) live.add(i.payload);
        assert.deepEqual([...live].sort(), held.values().map((i) => i.payload).sort());
        for (const p of change.discarded) assert.ok(!live.has(p), `discarded ${p} is still drawn`);
        cur = next;
      }
    }
  });
  it('upgrade deltas (a finer level held is kept): the held features are the entered cell features, never coarser than it wants', () => {
    const r = rng(23);
    for (let trial = 0; trial < 40; trial += 1) {
      const sets = randomSets(r, 6, 25);
      const held = new HeldSet();
      let cur = 0;
      held.loadCell(items(sets[cur], 'c'));
      for (let step = 0; step < 20; step += 1) {
        const next = Math.floor(r() * sets.length);
        const have = new Map(held.levels().map((x) => [x.feature, x.lod]));
        const change = held.mergeDelta(items(upgradeDelta(have, sets[next]), `u${step}`), sets[next].keys());
        const got = held.levels();
        assert.deepEqual(got.map((x) => x.feature), [...sets[next].keys()].sort((a, b) => a - b));
        for (const x of got) assert.ok(FINENESS[x.lod] >= FINENESS[sets[next].get(x.feature)], `feature ${x.feature} held ${x.lod}, wanted ${sets[next].get(x.feature)}`);
        assert.deepEqual(change.missing, [], 'a feature left out of the delta was not restored');
        cur = next;
      }
    }
  });
  it('counts: added, replaced, dropped, restored, missing, duplicates', () => {
    const h = new HeldSet();
    let c = h.loadCell([{ feature: 1, lod: 'fine', payload: 'a' }, { feature: 2, lod: 'coarse', payload: 'b' }]);
    assert.equal(c.added, 2);
    c = h.mergeDelta([{ feature: 2, lod: 'fine', payload: 'b2' }, { feature: 3, lod: 'medium', payload: 'c' }], [2, 3]);
    assert.deepEqual([c.added, c.replaced, c.dropped, c.restored], [1, 1, 1, 0]);
    assert.deepEqual(c.discarded, ['b']);
    assert.equal(h.retiredSize, 1);
    // feature 1 comes back without a delta item: restored from the retired ones; 9 is missing
    c = h.mergeDelta([], [1, 2, 3, 9]);
    assert.deepEqual([c.restored, c.missing], [1, [9]]);
    assert.equal(h.get(1).payload, 'a');
    c = h.mergeDelta([{ feature: 4, lod: 'fine', payload: 'x' }, { feature: 4, lod: 'coarse', payload: 'y' }], null);
    assert.equal(c.duplicates, 1);
    assert.equal(h.get(4).lod, 'coarse');
    assert.deepEqual(c.discarded, ['x']);
    // a cell GLB keeps same-level items already held, replaces other levels, retires the rest
    c = h.loadCell([{ feature: 1, lod: 'fine', payload: 'a-again' }, { feature: 4, lod: 'fine', payload: 'z' }]);
    assert.deepEqual([c.added, c.replaced, c.dropped], [0, 1, 2]);
    assert.equal(h.get(1).payload, 'a');
    assert.ok(c.discarded.includes('a-again') && c.discarded.includes('y'));
    assert.equal(h.retiredSize, 2);
    assert.deepEqual(h.clear().sort(), ['a', 'b2', 'c', 'z']);
    assert.equal(h.size + h.retiredSize, 0);
    assert.throws(() => new HeldSet(-1), RangeError);
  });
  it('cached: asking for what the kept items do not cover leaves every entered cell covered (seeded walks)', () => {
    const r = rng(31);
    for (let trial = 0; trial < 30; trial += 1) {
      const sets = randomSets(r, 6, 25);
      const held = new HeldSet(Infinity);
      held.loadCell(items(sets[0], 'c'));
      for (let step = 0; step < 20; step += 1) {
        const next = Math.floor(r() * sets.length);
        const kept = new Map(held.kept().map((x) => [x.feature, x.lod]));
        // the missing route: the cell's items no kept level of the feature covers (same or finer)
        const need = new Map([...sets[next]].filter(([f, l]) => !kept.has(f) || FINENESS[kept.get(f)] < FINENESS[l]));
        const change = held.mergeDelta(items(need, `m${step}`), sets[next].keys());
        assert.deepEqual(change.missing, []);
        assert.deepEqual(held.features(), [...sets[next].keys()].sort((a, b) => a - b));
        for (const x of held.levels()) assert.ok(FINENESS[x.lod] >= FINENESS[sets[next].get(x.feature)]);
        // everything ever received is kept, at the finest level received
        for (const [f, l] of kept) assert.ok(FINENESS[held.kept().find((x) => x.feature === f).lod] >= FINENESS[l]);
      }
    }
  });
  it('retired items beyond the limit are discarded oldest first', () => {
    const h = new HeldSet(2);
    h.loadCell([1, 2, 3, 4].map((f) => ({ feature: f, lod: 'fine', payload: `p${f}` })));
    const c = h.mergeDelta([], [4]);
    assert.equal(h.retiredSize, 2);
    assert.deepEqual(c.discarded, ['p1']);
  });
});

/** A minimal GLB: 12-byte header and one JSON chunk padded with spaces. */
function glb(json) {
  let text = JSON.stringify(json);
  while (text.length % 4) text += ' ';
  const body = new TextEncoder().encode(text);
  const out = new Uint8Array(20 + body.length);
  const v = new DataView(out.buffer);
  v.setUint32(0, 0x46546c67, true);
  v.setUint32(4, 2, true);
  v.setUint32(8, out.length, true);
  v.setUint32(12, body.length, true);
  v.setUint32(16, 0x4e4f534a, true);
  out.set(body, 20);
  return out;
}

describe('glbFeatureLevels', () => {
  it('reads the node extras, skipping nodes without a feature', () => {
    const g = glb({ asset: { version: '2.0' }, nodes: [{ translation: [1, 2, 3], children: [1, 2] }, { mesh: 0, extras: { feature: 7, lod: 'medium' } }, { mesh: 1, extras: { feature: -2, lod: 'fine' } }] });
    assert.deepEqual(glbFeatureLevels(g), [{ feature: 7, lod: 'medium' }, { feature: -2, lod: 'fine' }]);
    assert.deepEqual(glbFeatureLevels(glb({ asset: { version: '2.0' }, scenes: [{ nodes: [] }] })), []);
    assert.throws(() => glbFeatureLevels(new Uint8Array(24)), /not a GLB/);
  });
});

describe('stream chart', () => {
  it('cumulative bytes step at each download and end at the total', () => {
    const c = cumulativeBytes(PLAN);
    assert.deepEqual(c, [{ t: 0, v: 1000 }, { t: 0.5, v: 1200 }, { t: 1.25, v: 2000 }, { t: 2, v: 2300 }]);
  });
  it('bandwidth bins hold every byte once', () => {
    const bins = bandwidthBins(PLAN, 1);
    assert.equal(bins.length, 4);
    assert.deepEqual(bins.map((b) => b.bytes), [1200, 800, 300, 0]);
    assert.equal(bins.reduce((a, b) => a + b.bytes, 0), PLAN.total_bytes);
    const half = bandwidthBins(PLAN, 0.5);
    assert.equal(half.reduce((a, b) => a + b.bps * 0.5, 0), PLAN.total_bytes);
    assert.equal(binWidth(50), 1);
    assert.equal(binWidth(500), 5);
    assert.throws(() => bandwidthBins(PLAN, 0), RangeError);
  });
  it('nice ticks cover the range in 1-2-5 steps', () => {
    assert.deepEqual(niceTicks(0, 345286, 4), [0, 100000, 200000, 300000, 400000]);
    assert.deepEqual(niceTicks(0, 7.04, 6), [0, 2, 4, 6, 8]);
    assert.deepEqual(niceTicks(0, 1, 5), [0, 0.2, 0.4, 0.6, 0.8, 1]);
    const r = rng(3);
    for (let i = 0; i < 200; i += 1) {
      const hi = r() * 10 ** Math.floor(r() * 8);
      const t = niceTicks(0, hi, 4);
      assert.ok(t[0] <= 0 && t[t.length - 1] >= hi * (1 - 1e-9), `${t} does not cover [0, ${hi}]`);
      assert.ok(t.length >= 2 && t.length <= 12, `${t.length} ticks for [0, ${hi}]`);
    }
  });
  it('layout: the step line spans the plot from 0 s to the duration and ends at the total', () => {
    const L = chartLayout(PLAN, 320, 170, { margin: { left: 50, right: 40, top: 10, bottom: 20 } });
    assert.deepEqual(L.plot, { x0: 50, y0: 10, x1: 280, y1: 150 });
    assert.equal(L.cumulative[0][0], 50);
    assert.equal(L.cumulative[L.cumulative.length - 1][0], 280);
    const yTop = linearScale(0, L.yTicks[L.yTicks.length - 1].bytes, 150, 10);
    assert.equal(L.cumulative[L.cumulative.length - 1][1], yTop(PLAN.total_bytes));
    for (let i = 1; i < L.cumulative.length; i += 1) {
      assert.ok(L.cumulative[i][0] >= L.cumulative[i - 1][0] && L.cumulative[i][1] <= L.cumulative[i - 1][1], 'the cumulative line goes back or down');
    }
    assert.equal(L.bars.length, bandwidthBins(PLAN).length);
    assert.ok(L.bars.every((b) => b.y >= 10 && b.y + b.h <= 150 + 1e-9));
    assert.equal(L.cursor, null);
    const P = chartLayout(PLAN, 320, 170, { received: [{ t: 0, v: 1000 }, { t: 0.5, v: 1200 }], cursorT: 1.6, margin: { left: 50, right: 40, top: 10, bottom: 20 } });
    assert.equal(P.cursor, 50 + (1.6 / 3.2) * 230);
    assert.equal(P.received[P.received.length - 1][0], P.cursor);
  });
  it('SI bytes', () => {
    assert.equal(formatSiBytes(999), '999 B');
    assert.equal(formatSiBytes(12500), '12.5 kB');
    assert.equal(formatSiBytes(3456789), '3.46 MB');
  });
});

function headers(h) {
  const m = new Map(Object.entries(h).map(([k, v]) => [k.toLowerCase(), v]));
  return { get: (k) => m.get(k.toLowerCase()) ?? null };
}

describe('transfer sizes and the API client', () => {
  it('the coded length comes from Content-Length, else Resource Timing, else the body when uncoded', () => {
    assert.deepEqual(transferSize(headers({ 'Content-Encoding': 'zstd', 'Content-Length': '4785' }), 20000), { encoding: 'zstd', bytes: 4785 });
    assert.deepEqual(transferSize(headers({ 'Content-Encoding': 'gzip' }), 20000, 5100), { encoding: 'gzip', bytes: 5100 });
    assert.deepEqual(transferSize(headers({}), 20000), { encoding: 'identity', bytes: 20000 });
    assert.deepEqual(transferSize(headers({ 'Content-Encoding': 'br' }), 20000), { encoding: 'br', bytes: null });
  });
  it('streamPlan posts JSON with the key; fetchTile bypasses the cache and reports the coded size', async () => {
    const calls = [];
    const fetchFn = async (url, init) => {
      calls.push({ url, init });
      if (url.endsWith('/stream-plan')) return new Response(JSON.stringify(PLAN), { status: 200, headers: { 'Content-Type': 'application/json' } });
      if (url.endsWith('/cells/4.glb')) return new Response(new Uint8Array(40), { status: 200, headers: { 'Content-Encoding': 'gzip', 'Content-Length': '31' } });
      return new Response(JSON.stringify({ error: { code: 'delta_not_found', message: 'not neighbours', details: null } }), { status: 404 });
    };
    const api = new ApiClient('http://h:1', 'k', fetchFn);
    const plan = await api.streamPlan('m', { path: [[0, 0, 0], [1, 1, 1]], speed_mps: 20, lod: 'coarse' });
    assert.equal(plan.total_bytes, 2300);
    assert.equal(calls[0].url, 'http://h:1/api/maps/m/stream-plan');
    assert.equal(calls[0].init.method, 'POST');
    assert.equal(calls[0].init.headers['Content-Type'], 'application/json');
    assert.equal(calls[0].init.headers.Authorization, 'Bearer k');
    assert.deepEqual(JSON.parse(calls[0].init.body), { path: [[0, 0, 0], [1, 1, 1]], speed_mps: 20, lod: 'coarse' });
    const dl = await api.fetchTile('/tiles/m/cells/4.glb');
    assert.equal(calls[1].init.cache, 'no-store');
    assert.equal(calls[1].init.headers.Authorization, 'Bearer k');
    assert.deepEqual([dl.encoding, dl.transferBytes, dl.data.byteLength], ['gzip', 31, 40]);
    await assert.rejects(api.fetchTile('/tiles/m/cells/1/to/9.glb'), (err) => err.status === 404 && err.code === 'delta_not_found');
    const held = { features: [3, -1], lods: ['fine', 'coarse'] };
    await api.fetchTile('/api/maps/m/cells/4.glb', undefined, held);
    const post = calls[calls.length - 1];
    assert.equal(post.init.method, 'POST');
    assert.equal(post.init.cache, 'no-store');
    assert.equal(post.init.headers['Content-Type'], 'application/json');
    assert.equal(post.init.headers.Authorization, 'Bearer k');
    assert.deepEqual(JSON.parse(post.init.body), held);
  });
});
