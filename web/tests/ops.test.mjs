// Unit tests of the ops dashboard's core (no three.js, no DOM): compile with
// `tsc -p tsconfig.core.json`, then run `node --test tests/ops.test.mjs`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';
import { rng } from './helpers.mjs';

const core = '../node_modules/.navtiles-test/core';
const { SseParser } = await import(`${core}/sse.js`);
const { EventStream, backoffDelay, DEFAULT_RETRY_MS } = await import(`${core}/EventStream.js`);
const ops = await import(`${core}/opsEvents.js`);
const heat = await import(`${core}/heat.js`);
const ground = await import(`${core}/ground.js`);
const sensorStatus = await import(`${core}/sensorStatus.js`);
const colors = await import(`${core}/classColors.js`);
const view = await import(`${core}/opsView.js`);
const fmt = await import(`${core}/format.js`);
const { ApiClient } = await import(`${core}/ApiClient.js`);

function event(over = {}) {
  return {
    id: 'ev_1', seq: 1, sensor_id: 's1', time: '2024-05-01T12:00:00Z', type: 'acoustic_event', label: 'siren', confidence: 0.8,
    cpm: null, usv_h: null, position: { x: 1, y: 2, z: 3 }, map_id: 'm1', source: 'report', onset_s: null, offset_s: null,
    report_id: 'r1', clip_id: null, received_at: '2024-05-01T12:00:01Z', ...over,
  };
}

function sensor(over = {}, status = {}) {
  return {
    id: 's1', kind: 'acoustic', position: { x: 0, y: 0, z: 1 }, frame: 'map_local', map_id: 'm1', comm_radius_m: null,
    cpm_per_usv_h: 334, created_at: '2024-05-01T00:00:00Z',
    status: { reports: 0, last_report_time: null, last_received_at: null, battery_v: null, battery_pct: null, battery_time: null, ...status },
    ...over,
  };
}

function feed(parser, text, cuts) {
  const out = [];
  let prev = 0;
  for (const c of [...cuts, text.length]) {
    out.push(...parser.push(text.slice(prev, c)));
    prev = c;
  }
  return out;
}

describe('SseParser', () => {
  const stream =
    '\ufeffretry: 2000\r\n: stream open after seq 7\r\n\r\nid: 8\nevent: event\ndata: {"a":1}\n\n' +
    'id: 9\revent: event\rdata: line1\rdata: line2\r\r: keep-alive\n\nevent: other\ndata:\n\nid: 10\n\nevent: event\ndata: x\n\n' +
    'data: unterminated';

  it('parses fields, comments, retry, ids and multi-line data', () => {
    const items = new SseParser().push(stream);
    assert.deepEqual(items, [
      { kind: 'retry', ms: 2000 },
      { kind: 'comment', text: 'stream open after seq 7' },
      { kind: 'message', event: 'event', data: '{"a":1}', id: '8' },
      { kind: 'message', event: 'event', data: 'line1\nline2', id: '9' },
      { kind: 'comment', text: 'keep-alive' },
      { kind: 'message', event: 'other', data: '', id: '9' },
      // "id: 10" alone dispatches nothing but sets the id the next message carries
      { kind: 'message', event: 'event', data: 'x', id: '10' },
    ]);
  });

  it('gives the same items however the text is cut into chunks (CRLF split across chunks too)', () => {
    const whole = new SseParser().push(stream);
    const rand = rng(11);
    for (let trial = 0; trial < 200; trial += 1) {
      const cuts = [];
      for (let i = 1; i < stream.length; i += 1) if (rand() < 0.2) cuts.push(i);
      assert.deepEqual(feed(new SseParser(), stream, cuts), whole, `cuts ${cuts.join(',')}`);
    }
    // Every single-character chunking, the hardest case.
    assert.deepEqual(feed(new SseParser(), stream, [...Array(stream.length).keys()].slice(1)), whole);
  });

  it('keeps the last event id it was resumed with', () => {
    const p = new SseParser('41');
    assert.deepEqual(p.push('data: a\n\n'), [{ kind: 'message', event: 'message', data: 'a', id: '41' }]);
    p.push('id: 4\u00002\n');
    assert.equal(p.lastId, '41', 'an id with a NUL is ignored');
    assert.deepEqual(p.push('retry: soon\n'), [], 'a non-numeric retry is ignored');
  });
});

describe('backoffDelay', () => {
  it('doubles per attempt within [d/2, d], capped', () => {
    const rand = rng(3);
    for (let attempt = 1; attempt <= 12; attempt += 1) {
      const d = Math.min(30000, 2000 * 2 ** (attempt - 1));
      for (let k = 0; k < 50; k += 1) {
        const v = backoffDelay(attempt, 2000, 30000, rand());
        assert.ok(v >= d / 2 && v <= d, `attempt ${attempt}: ${v} not in [${d / 2}, ${d}]`);
      }
    }
    assert.equal(backoffDelay(1, 2000, 30000, 0), 1000);
    assert.equal(backoffDelay(1, 2000, 30000, 0.999999), 2000);
    assert.equal(backoffDelay(40, 2000, 30000, 0.999999), 30000);
  });
});

/** A fetch whose answers the test scripts: each call takes the next responder. */
function scriptedFetch(responders) {
  const calls = [];
  const fn = async (url, init) => {
    calls.push({ url, headers: { ...(init?.headers ?? {}) }, signal: init?.signal });
    const r = responders.shift();
    if (!r) return new Promise(() => {}); // hangs: nothing more scripted
    return r(init);
  };
  return { fn, calls };
}

function sseResponse(text, { hold = false } = {}) {
  return () =>
    new Response(
      new ReadableStream({
        start(c) {
          c.enqueue(new TextEncoder().encode(text));
          if (!hold) c.close();
        },
      }),
      { status: 200, headers: { 'content-type': 'text/event-stream' } },
    );
}

function manualScheduler() {
  const timers = [];
  return {
    timers,
    setTimeout: (fn, ms) => {
      const t = { fn, ms, done: false };
      timers.push(t);
      return t;
    },
    clearTimeout: (t) => {
      if (t) t.done = true;
    },
    async fire() {
      const t = timers.find((x) => !x.done);
      assert.ok(t, 'no timer pending');
      t.done = true;
      t.fn();
      await tick();
      return t.ms;
    },
  };
}

const tick = () => new Promise((r) => setTimeout(r, 5));
const frame = (e) => `id: ${e.seq}\nevent: event\ndata: ${JSON.stringify(e)}\n\n`;

describe('EventStream', () => {
  it('delivers events, and after the server ends the stream resumes with Last-Event-ID', async () => {
    const sched = manualScheduler();
    const { fn, calls } = scriptedFetch([
      sseResponse(`retry: 500\n: stream open after seq 4\n\n${frame(event({ id: 'a', seq: 5 }))}${frame(event({ id: 'b', seq: 6 }))}`),
      sseResponse(`: stream open after seq 6\n\n${frame(event({ id: 'b', seq: 6 }))}${frame(event({ id: 'c', seq: 7 }))}`, { hold: true }),
    ]);
    const got = [];
    const opens = [];
    const s = new EventStream({ url: 'http://h/api/events/stream', headers: () => ({ Authorization: 'Bearer k' }), onEvent: (e) => got.push(e.id), onOpen: (q) => opens.push(q), fetchFn: fn, scheduler: sched, random: () => 0.5 });
    s.start();
    await tick();
    assert.deepEqual(got, ['a', 'b']);
    assert.equal(calls[0].headers.Authorization, 'Bearer k');
    assert.equal(calls[0].headers['Last-Event-ID'], undefined, 'a fresh stream starts at the present');
    assert.equal(s.status.state, 'retrying');
    // The server asked for retry: 500: the first reconnect waits within [250, 500] ms.
    const ms = await sched.fire();
    assert.equal(ms, backoffDelay(1, 500, 30000, 0.5));
    assert.equal(calls[1].headers['Last-Event-ID'], '6');
    assert.deepEqual(got, ['a', 'b', 'c'], 'a replayed event (seq 6) is not delivered twice');
    assert.deepEqual(opens, [4, 6]);
    assert.equal(s.status.state, 'open');
    assert.equal(s.status.connects, 2);
    s.stop();
    assert.ok(calls[1].signal.aborted, 'stop aborts the open request');
    assert.equal(s.status.state, 'stopped');
  });

  it('resumes after the seq the stream opened at when no event came yet', async () => {
    const sched = manualScheduler();
    const { fn, calls } = scriptedFetch([sseResponse(': stream open after seq 12\n\n'), sseResponse(': stream open after seq 12\n\n', { hold: true })]);
    const s = new EventStream({ url: 'u', headers: () => ({}), onEvent: () => {}, fetchFn: fn, scheduler: sched, random: () => 0 });
    s.start();
    await tick();
    await sched.fire();
    assert.equal(calls[1].headers['Last-Event-ID'], '12');
    s.stop();
  });

  it('backs off exponentially on 5xx and network errors, then recovers', async () => {
    const sched = manualScheduler();
    const fail503 = () => new Response('{"error":{"code":"unavailable","message":"restarting","details":null}}', { status: 503 });
    const netErr = () => Promise.reject(new TypeError('Failed to fetch'));
    const { fn, calls } = scriptedFetch([fail503, netErr, fail503, sseResponse(': stream open after seq 1\n\n', { hold: true })]);
    const s = new EventStream({ url: 'u', headers: () => ({}), onEvent: () => {}, fetchFn: fn, scheduler: sched, random: () => 0.999 });
    s.resumeAfter(3);
    s.start();
    await tick();
    const delays = [];
    for (let i = 0; i < 3; i += 1) {
      assert.equal(s.status.state, 'retrying');
      assert.equal(s.status.failures, i + 1);
      delays.push(await sched.fire());
    }
    assert.deepEqual(delays, [1, 2, 3].map((a) => backoffDelay(a, DEFAULT_RETRY_MS, 30000, 0.999)));
    assert.ok(delays[0] < delays[1] && delays[1] < delays[2]);
    assert.equal(s.status.state, 'open');
    assert.equal(s.status.failures, 0);
    assert.ok(calls.every((c) => c.headers['Last-Event-ID'] === '3'), 'every attempt resumes after the known seq');
    s.stop();
  });

  it('stops for good on 401 and tells why', async () => {
    const sched = manualScheduler();
    const { fn, calls } = scriptedFetch([() => new Response('{"error":{"code":"invalid_key","message":"unknown key","details":null}}', { status: 401 })]);
    const fatal = [];
    const s = new EventStream({ url: 'u', headers: () => ({}), onEvent: () => {}, onFatal: (e) => fatal.push(e), fetchFn: fn, scheduler: sched });
    s.start();
    await tick();
    assert.equal(s.status.state, 'failed');
    assert.equal(fatal.length, 1);
    assert.equal(fatal[0].status, 401);
    assert.equal(fatal[0].code, 'invalid_key');
    assert.equal(sched.timers.length, 0, 'no reconnect is scheduled');
    assert.equal(calls.length, 1);
  });

  it('stop() during a backoff cancels the reconnect; start() reconnects at once', async () => {
    const sched = manualScheduler();
    const { fn, calls } = scriptedFetch([() => Promise.reject(new TypeError('offline')), sseResponse(': stream open after seq 0\n\n', { hold: true })]);
    const s = new EventStream({ url: 'u', headers: () => ({}), onEvent: () => {}, fetchFn: fn, scheduler: sched });
    s.start();
    await tick();
    assert.equal(s.status.state, 'retrying');
    s.stop();
    assert.ok(sched.timers.every((t) => t.done), 'the pending reconnect was cancelled');
    s.start();
    await tick();
    assert.equal(calls.length, 2);
    assert.equal(s.status.state, 'open');
    s.stop();
  });
});

describe('event ordering and the log', () => {
  it('timeKeyUs keeps microseconds and honours offsets', () => {
    assert.equal(ops.timeKeyUs('2024-05-01T12:00:00Z'), Date.parse('2024-05-01T12:00:00Z') * 1000);
    assert.equal(ops.timeKeyUs('2024-05-01T12:00:00.000001Z') - ops.timeKeyUs('2024-05-01T12:00:00Z'), 1);
    assert.equal(ops.timeKeyUs('2024-05-01T14:00:00.5+02:00'), ops.timeKeyUs('2024-05-01T12:00:00.500000Z'));
    assert.ok(ops.timeKeyUs('2024-05-01T12:00:00.737Z') > ops.timeKeyUs('2024-05-01T12:00:00Z'), 'no string comparison pitfalls');
    assert.ok(Number.isNaN(ops.timeKeyUs('yesterday')));
  });

  it('EventLog merges pages and live events in any order into newest-first, once each', () => {
    const rand = rng(7);
    const base = Date.parse('2024-05-01T00:00:00Z');
    const all = [];
    for (let i = 0; i < 300; i += 1) {
      const us = Math.floor(rand() * 50) * 1_000_123; // many equal times: the id breaks ties
      const t = new Date(base + Math.floor(us / 1000)).toISOString().replace('Z', '') + String(us % 1000).padStart(3, '0') + 'Z';
      all.push(event({ id: `ev_${String(Math.floor(rand() * 1e6)).padStart(6, '0')}_${i}`, seq: i + 1, time: t }));
    }
    const log = new ops.EventLog();
    const order = [...all].sort(() => rand() - 0.5);
    let added = 0;
    while (order.length > 0) {
      const n = 1 + Math.floor(rand() * 9);
      const batch = order.splice(0, n);
      added += log.addAll(rand() < 0.3 ? [...batch, ...batch] : batch).length;
      if (rand() < 0.2) added += log.addAll(all.slice(0, 3)).length; // re-sent: ignored
    }
    assert.equal(added, all.length);
    assert.equal(log.size, all.length);
    const expected = [...all].sort(ops.compareNewestFirst).map((e) => e.id);
    assert.deepEqual(log.events.map((e) => e.id), expected);
    for (let i = 1; i < log.size; i += 1) {
      const a = log.events[i - 1];
      const b = log.events[i];
      const ta = ops.timeKeyUs(a.time);
      const tb = ops.timeKeyUs(b.time);
      assert.ok(ta > tb || (ta === tb && a.id > b.id), `row ${i} out of order`);
    }
  });

  it('EventLog drops the oldest beyond its capacity', () => {
    const log = new ops.EventLog(5);
    for (let i = 0; i < 9; i += 1) log.addAll([event({ id: `e${i}`, time: `2024-05-01T12:00:0${i}Z` })]);
    assert.deepEqual(log.events.map((e) => e.id), ['e8', 'e7', 'e6', 'e5', 'e4']);
    assert.deepEqual(log.addAll([event({ id: 'old', time: '2020-01-01T00:00:00Z' })]), [], 'an event older than all kept is not added');
    assert.equal(log.has('e0'), false);
  });
});

describe('filters', () => {
  const f = (o) => ({ ...ops.emptyFilters(), ...o });

  it('build the events query with repeated parameters', () => {
    const q = ops.eventsQuery(f({ labels: ['siren', 'car horn'], sensorIds: ['a', 'b'], sources: ['audio'], types: ['acoustic_event'], minConfidence: 0.5, since: '2024-05-01T00:00:00.000Z', until: '2024-05-02T00:00:00.000Z' }), { limit: 100, order: 'desc', cursor: 'abc' });
    const p = new URLSearchParams(q.slice(1));
    assert.deepEqual(p.getAll('label'), ['siren', 'car horn']);
    assert.deepEqual(p.getAll('sensor_id'), ['a', 'b']);
    assert.equal(p.get('source'), 'audio');
    assert.equal(p.get('type'), 'acoustic_event');
    assert.equal(p.get('min_confidence'), '0.5');
    assert.equal(p.get('order'), 'desc');
    assert.equal(p.get('limit'), '100');
    assert.equal(p.get('cursor'), 'abc');
    assert.equal(p.get('since'), '2024-05-01T00:00:00.000Z');
    assert.equal(ops.eventsQuery(ops.emptyFilters(), { limit: 5, order: 'asc' }), '?order=asc&limit=5');
  });

  it('match events as the server does: since inclusive, until exclusive, no confidence drops out', () => {
    const e = event({ time: '2024-05-01T12:00:00.5Z' });
    assert.ok(ops.matchesFilters(e, f({ since: '2024-05-01T12:00:00.500Z' })));
    assert.ok(!ops.matchesFilters(e, f({ until: '2024-05-01T12:00:00.500Z' })));
    assert.ok(ops.matchesFilters(e, f({ until: '2024-05-01T12:00:00.500001Z' })));
    assert.ok(ops.matchesFilters(e, f({ minConfidence: 0.8 })));
    assert.ok(!ops.matchesFilters(e, f({ minConfidence: 0.81 })));
    assert.ok(!ops.matchesFilters(event({ type: 'radiation', label: null, confidence: null, cpm: 40 }), f({ minConfidence: 0 })));
    assert.ok(!ops.matchesFilters(event({ label: null }), f({ labels: ['siren'] })));
    assert.ok(ops.matchesFilters(e, f({ labels: ['dog_bark', 'siren'], sensorIds: ['s1'], sources: ['report'], types: ['acoustic_event'] })));
    assert.ok(!ops.matchesFilters(e, f({ sources: ['audio'] })));
    assert.ok(!ops.matchesFilters(e, f({ sensorIds: ['s2'] })));
    assert.ok(!ops.matchesFilters(e, f({ types: ['radiation'] })));
  });

  it('the heat layer keeps sensors and time, not labels, confidence or source', () => {
    const h = ops.heatFilters(f({ labels: ['siren'], minConfidence: 0.9, sources: ['audio'], sensorIds: ['g'], since: 'S', until: 'U' }));
    assert.deepEqual(h, { ...ops.emptyFilters(), types: ['radiation'], sensorIds: ['g'], since: 'S', until: 'U' });
    assert.ok(ops.filtersEqual(h, ops.heatFilters(f({ sensorIds: ['g'], since: 'S', until: 'U' }))));
    assert.ok(!ops.filtersEqual(h, ops.emptyFilters()));
  });

  it('parseLabels splits on commas and blanks', () => {
    assert.deepEqual(ops.parseLabels(' siren, car_horn  dog_bark,,siren '), ['siren', 'car_horn', 'dog_bark']);
    assert.deepEqual(ops.parseLabels('   '), []);
  });

  it('an event has a clip to play when it names a clip URL or a clip id', () => {
    assert.equal(ops.clipUrlOf(event({ source: 'audio', clip_id: 'c1', clip_url: '/x/c1.wav' })), '/x/c1.wav');
    assert.equal(ops.clipUrlOf(event({ source: 'audio', clip_id: 'c1' })), null);
    assert.equal(ops.clipUrlOf(event({ clip_url: '  ' })), null);
    assert.ok(ops.hasClip(event({ source: 'audio', clip_id: 'c1' })));
    assert.ok(ops.hasClip(event({ source: 'audio', clip_id: null, clip_url: '/x/c1.wav' })));
    assert.ok(!ops.hasClip(event()), 'a report has no clip');
    assert.ok(!ops.hasClip(event({ clip_id: '' })));
  });
});

describe('heat layer', () => {
  const extent = { minX: -50, minY: -30, maxX: 50, maxY: 30 };

  it('equals a brute-force Nadaraya–Watson estimate on every cell', () => {
    const rand = rng(5);
    const n = 40;
    const x = Array.from({ length: n }, () => -50 + 100 * rand());
    const y = Array.from({ length: n }, () => -30 + 60 * rand());
    const v = Array.from({ length: n }, () => 10 + 1000 * rand());
    const g = heat.heatGrid(x, y, v, extent, 50, 6);
    assert.equal(g.width, 50);
    assert.equal(g.height, 30);
    assert.equal(g.cell, 2);
    for (let j = 0; j < g.height; j += 3) {
      for (let i = 0; i < g.width; i += 3) {
        const cx = extent.minX + (i + 0.5) * g.cell;
        const cy = extent.minY + (j + 0.5) * g.cell;
        let ws = 0;
        let s = 0;
        for (let k = 0; k < n; k += 1) {
          const d2 = (cx - x[k]) ** 2 + (cy - y[k]) ** 2;
          if (d2 > 18 * 18) continue;
          const w = Math.exp(-d2 / 72);
          ws += w;
          s += w * v[k];
        }
        const got = g.value[j * g.width + i];
        if (ws === 0) assert.ok(Number.isNaN(got), `cell ${i},${j} should be empty`);
        else assert.ok(Math.abs(got - s / ws) <= 1e-3 * (s / ws), `cell ${i},${j}: ${got} vs ${s / ws}`);
        assert.ok(Math.abs(g.weight[j * g.width + i] - ws) < 1e-4);
      }
    }
  });

  it('one reading gives its value wherever it reaches, and nothing beyond 3 bandwidths', () => {
    const g = heat.heatGrid([0], [0], [123], extent, 100, 5);
    let reached = 0;
    for (let idx = 0; idx < g.value.length; idx += 1) {
      const i = idx % g.width;
      const j = Math.floor(idx / g.width);
      const d = Math.hypot(extent.minX + (i + 0.5) * g.cell, extent.minY + (j + 0.5) * g.cell);
      if (d <= 15) {
        assert.ok(Math.abs(g.value[idx] - 123) < 1e-3);
        reached += 1;
      } else assert.ok(Number.isNaN(g.value[idx]));
    }
    assert.ok(Math.abs(reached - Math.PI * 15 * 15) / (Math.PI * 15 * 15) < 0.05, `${reached} cells reached`);
  });

  it('colours on whole decades, fading with the weight and towards background', () => {
    assert.deepEqual(heat.logRange([23, 410, 0, Number.NaN]), [10, 1000]);
    assert.deepEqual(heat.logRange([100]), [100, 1000]);
    assert.equal(heat.logRange([0, -1]), null);
    assert.equal(heat.logNorm(100, 10, 1000), 0.5);
    assert.equal(heat.logNorm(5, 10, 1000), 0);
    assert.equal(heat.logNorm(1e6, 10, 1000), 1);
    assert.deepEqual(heat.decadeTicks(10, 10000), [10, 100, 1000, 10000]);
    assert.deepEqual(heat.heatRamp(0), [0.1, 0.6, 0.31]);
    assert.deepEqual(heat.heatRamp(2), heat.heatRamp(1));
    const g = heat.heatGrid([0, 30], [0, 0], [1000, 10], extent, 100, 4);
    const rgba = heat.heatTexels(g, 10, 1000);
    const at = (x, y) => {
      const i = Math.floor((x - g.x0) / g.cell);
      const j = Math.floor((y - g.y0) / g.cell);
      return Array.from(rgba.slice((j * g.width + i) * 4, (j * g.width + i) * 4 + 4));
    };
    const hot = at(0.1, 0.1);
    const hotEdge = at(8, 0.1);
    const cold = at(30.1, 0.1);
    assert.ok(hot[3] > hotEdge[3], 'opacity falls with the distance to the reading');
    assert.ok(hot[3] > cold[3], 'background is fainter than a hot spot at the same weight');
    assert.ok(hot[0] > hot[1], 'a hot spot is red');
    assert.ok(cold[1] > cold[0], 'background is green');
    assert.deepEqual(at(-45, 25), [0, 0, 0, 0]);
    assert.equal(heat.coveredTexels(rgba), [...g.value].filter((v) => !Number.isNaN(v)).length);
  });
});

describe('terrain', () => {
  it('windowFilter equals a brute-force min/max', () => {
    const rand = rng(9);
    const w = 17;
    const h = 11;
    const src = Float32Array.from({ length: w * h }, () => (rand() < 0.1 ? Number.NaN : rand() * 10));
    for (const mode of ['min', 'max']) {
      const out = ground.windowFilter(src, w, h, 2, mode);
      for (let j = 0; j < h; j += 1) {
        for (let i = 0; i < w; i += 1) {
          const vals = [];
          for (let jj = Math.max(0, j - 2); jj <= Math.min(h - 1, j + 2); jj += 1)
            for (let ii = Math.max(0, i - 2); ii <= Math.min(w - 1, i + 2); ii += 1) if (!Number.isNaN(src[jj * w + ii])) vals.push(src[jj * w + ii]);
          const want = vals.length === 0 ? Number.NaN : mode === 'min' ? Math.min(...vals) : Math.max(...vals);
          assert.ok(Object.is(out[j * w + i], Math.fround(want)) || Math.abs(out[j * w + i] - want) < 1e-6, `${mode} at ${i},${j}`);
        }
      }
    }
  });

  it('recovers a sloped ground under a building and returns the plane exactly with bilinear lookup', () => {
    const g = new ground.GroundGrid({ minX: 0, minY: 0, maxX: 100, maxY: 60 }, 50);
    const plane = (x, y) => 5 + 0.02 * x - 0.01 * y;
    const xs = [];
    const ys = [];
    const zs = [];
    const rand = rng(21);
    for (let k = 0; k < 40000; k += 1) {
      const x = rand() * 100;
      const y = rand() * 60;
      const inHouse = x > 40 && x < 52 && y > 20 && y < 32;
      if (inHouse) {
        xs.push(x); ys.push(y); zs.push(plane(x, y) + 9); // a roof: no ground under it
      } else {
        xs.push(x); ys.push(y); zs.push(plane(x, y) + rand() * 0.05);
        if (rand() < 0.05) { xs.push(x); ys.push(y); zs.push(plane(x, y) + 6); } // a tree above ground
      }
    }
    g.addPoints(xs, ys, zs);
    const f = g.surface(16);
    let worst = 0;
    for (let y = 4; y <= 56; y += 2) for (let x = 4; x <= 96; x += 2) worst = Math.max(worst, Math.abs(ground.heightAt(f, x, y) - plane(x, y)));
    assert.ok(worst < 0.35, `the terrain is off by ${worst.toFixed(3)} m somewhere (the roof was not removed?)`);
    assert.ok(Math.abs(ground.heightAt(f, 46, 26) - plane(46, 26)) < 0.35, 'under the roof the ground is found');
    const exact = { width: 4, height: 3, x0: 0, y0: 0, cell: 10, z: Float32Array.from({ length: 12 }, (_, i) => 2 * ((i % 4) * 10 + 5) + 3 * (Math.floor(i / 4) * 10 + 5)) };
    assert.ok(Math.abs(ground.heightAt(exact, 17.5, 12.5) - (2 * 17.5 + 3 * 12.5)) < 1e-4);
    assert.equal(new ground.GroundGrid({ minX: 0, minY: 0, maxX: 1, maxY: 1 }).surface(), null);
  });

  it('fillHoles fills every hole from its neighbours', () => {
    const z = Float32Array.from([1, Number.NaN, 3, Number.NaN, Number.NaN, Number.NaN, 7, Number.NaN, 9]);
    ground.fillHoles(z, 3, 3);
    assert.ok([...z].every((v) => !Number.isNaN(v)));
    assert.equal(z[1], 2);
    assert.equal(z[4], 5);
  });
});

describe('sensors on the map', () => {
  const now = Date.parse('2024-05-01T12:00:00Z');

  it('health: reporting, stale after N minutes, silent without reports', () => {
    assert.equal(sensorStatus.sensorHealth(sensor(), now, 10), 'silent');
    assert.equal(sensorStatus.sensorHealth(sensor({}, { last_report_time: '2024-05-01T11:50:00Z' }), now, 10), 'ok');
    assert.equal(sensorStatus.sensorHealth(sensor({}, { last_report_time: '2024-05-01T11:49:59.999Z' }), now, 10), 'stale');
    assert.equal(sensorStatus.sensorHealth(sensor({}, { last_report_time: '2024-05-01T11:49:59Z' }), now, 15), 'ok');
    assert.equal(sensorStatus.formatBattery(sensor({}, { battery_v: 3.7, battery_pct: 71.4 })), '3.70 V · 71 %');
    assert.equal(sensorStatus.formatBattery(sensor()), '–');
  });

  it('places map-local positions of this map only; WGS 84 through the map frame when given', () => {
    const sensors = [
      sensor({ id: 'a' }),
      sensor({ id: 'b', map_id: 'other' }),
      sensor({ id: 'c', frame: 'wgs84', map_id: null, position: { lat: 0, lon: 0, alt: 0 } }),
    ];
    assert.deepEqual(view.sensorPins(sensors, 'm1', now, 10, null).map((p) => p.id), ['a']);
    const toLocal = (ecef) => [ecef[0] - 6378137, ecef[1], ecef[2]];
    const pins = view.sensorPins(sensors, 'm1', now, 10, toLocal);
    assert.deepEqual(pins.map((p) => p.id), ['a', 'c']);
    assert.ok(Math.hypot(...pins[1].position) < 1e-6);
    const evs = [
      event({ id: 'e1', label: 'siren' }),
      event({ id: 'e2', label: 'siren', position: { x: 5, y: 5, z: 0 } }),
      event({ id: 'e3', label: 'dog_bark' }),
      event({ id: 'e4', map_id: 'other' }),
      event({ id: 'e5', type: 'radiation', label: null, cpm: 40 }),
      event({ id: 'e6', position: null, map_id: null }),
    ];
    const r = view.eventPins(evs, 'm1', null);
    assert.deepEqual(r.pins.map((p) => p.id), ['e1', 'e2', 'e3']);
    assert.equal(r.unplaced, 2);
    assert.deepEqual(r.classes, [{ label: 'siren', count: 2 }, { label: 'dog_bark', count: 1 }]);
    assert.equal(r.pins[0].color, colors.classColor('siren'));
  });

  it('the heat layer takes the placed radiation readings and the common tube factor', () => {
    const bounds = { min: [-50, -30, 0], max: [50, 30, 10] };
    assert.equal(view.heatLayer([event()], [], 'm1', bounds, null), null);
    const rad = [1, 2, 3].map((i) => event({ id: `r${i}`, sensor_id: 'g', type: 'radiation', label: null, confidence: null, cpm: 30 * i, usv_h: (30 * i) / 120, position: { x: i, y: 0, z: 1 } }));
    const hl = view.heatLayer([...rad, event({ id: 'far', type: 'radiation', cpm: 5000, map_id: 'other' })], [sensor({ id: 'g', kind: 'radiation', cpm_per_usv_h: 120 })], 'm1', bounds, null);
    assert.equal(hl.readings, 3);
    assert.deepEqual([hl.lo, hl.hi], [10, 100]);
    assert.equal(hl.cpmPerUsvH, 120);
    assert.ok(hl.covered > 0 && hl.covered === heat.coveredTexels(hl.rgba));
    assert.equal(hl.rgba.length, hl.width * hl.height * 4);
  });

  it('wgs84ToEcef matches the WGS 84 ellipsoid', () => {
    const [x, y, z] = sensorStatus.wgs84ToEcef(0, 0, 0);
    assert.ok(Math.abs(x - 6378137) < 1e-6 && Math.abs(y) < 1e-6 && Math.abs(z) < 1e-6);
    const pole = sensorStatus.wgs84ToEcef(90, 0, 100);
    assert.ok(Math.abs(pole[2] - (6356752.314245 + 100)) < 1e-3);
    const p = sensorStatus.wgs84ToEcef(35.68, 139.76, 40);
    const lon = (Math.atan2(p[1], p[0]) * 180) / Math.PI;
    assert.ok(Math.abs(lon - 139.76) < 1e-9);
  });
});

describe('class colours and formats', () => {
  it('fixed colours for known classes, stable valid hashes for the rest', () => {
    assert.equal(colors.classColor('siren'), colors.CLASS_COLORS.siren);
    assert.equal(colors.classColor(null), colors.UNLABELLED_COLOR);
    const c = colors.classColor('helicopter');
    assert.match(c, /^#[0-9a-f]{6}$/);
    assert.equal(colors.classColor('helicopter'), c);
    assert.notEqual(colors.classColor('helicopter'), colors.classColor('chainsaw'));
    assert.equal(colors.hslHex(0, 1, 0.5), '#ff0000');
    assert.equal(colors.hslHex(120, 1, 0.5), '#00ff00');
    assert.deepEqual(colors.hexToRgb('#ff8000'), [1, 128 / 255, 0]);
    assert.equal(colors.fnv1a(''), 0x811c9dc5);
  });

  it('formats times, ages and numbers', () => {
    const now = new Date(2024, 4, 1, 15, 0, 0);
    assert.equal(fmt.formatTime(new Date(2024, 4, 1, 14, 3, 7).toISOString(), now), '14:03:07');
    assert.equal(fmt.formatTime(new Date(2024, 3, 30, 9, 5, 1).toISOString(), now), '2024-04-30 09:05:01');
    assert.equal(fmt.formatTime(null, now), '–');
    const t = Date.parse('2024-05-01T12:00:00Z');
    assert.equal(fmt.formatAge('2024-05-01T11:59:48Z', t), '12 s ago');
    assert.equal(fmt.formatAge('2024-05-01T11:55:00Z', t), '5 min ago');
    assert.equal(fmt.formatAge('2024-05-01T09:00:00Z', t), '3 h ago');
    assert.equal(fmt.formatAge('2024-05-01T12:04:00Z', t), 'in 4 min');
    assert.equal(fmt.formatAge(null, t), 'never');
    assert.equal(fmt.formatSig(0.134730538), '0.135');
    assert.equal(fmt.formatSig(41), '41');
    assert.equal(fmt.formatSig(1234.5), '1235');
    assert.equal(fmt.formatSig(null), '–');
  });
});

describe('ApiClient for the dashboard', () => {
  it('lists events with the filters and sends the key only to its own origin for clips', async () => {
    const calls = [];
    const fetchFn = async (url, init) => {
      calls.push({ url, headers: init.headers });
      if (url.includes('/api/events')) return new Response('{"events":[],"next_cursor":null}', { status: 200 });
      if (url.includes('missing')) return new Response('{"error":{"code":"not_found","message":"no such clip","details":null}}', { status: 404 });
      return new Response(new Uint8Array([1, 2, 3]), { status: 200, headers: { 'content-type': 'audio/wav' } });
    };
    const api = new ApiClient('http://api.test:8000', 'KEY', fetchFn);
    const meta = new ApiClient('http://api.test:8000', 'KEY', async (url, init) => {
      calls.push({ url, headers: init.headers });
      return new Response('{"id":"c/1","audio_url":"/api/clips/c1/audio"}', { status: 200 });
    });
    assert.equal((await meta.getClip('c/1')).audio_url, '/api/clips/c1/audio');
    assert.equal(calls.shift().url, 'http://api.test:8000/api/clips/c%2F1');
    await api.listEvents({ ...ops.emptyFilters(), labels: ['siren'] }, { limit: 100, order: 'desc' });
    assert.equal(calls[0].url, 'http://api.test:8000/api/events?order=desc&limit=100&label=siren');
    const blob = await api.fetchBlob('/api/clips/c1');
    assert.equal(blob.size, 3);
    assert.equal(calls[1].headers.Authorization, 'Bearer KEY');
    await api.fetchBlob('http://api.test:8000/api/clips/c2');
    assert.equal(calls[2].headers.Authorization, 'Bearer KEY');
    await api.fetchBlob('https://cdn.example.org/c3.wav');
    assert.equal(calls[3].headers.Authorization, undefined, 'the key must not go to another host');
    await api.fetchBlob('//cdn.example.org/c4.wav');
    assert.equal(calls[4].headers.Authorization, undefined);
    await assert.rejects(api.fetchBlob('/api/clips/missing'), (e) => e.status === 404 && e.code === 'not_found');
  });
});
