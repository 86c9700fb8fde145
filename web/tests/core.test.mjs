// Unit tests of the viewer's core (no three.js, no DOM): run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';
import { rng } from './helpers.mjs';

const core = '../node_modules/.navtiles-test/core';
const { ApiClient } = await import(`${core}/ApiClient.js`);
const { ApiError, describeDetails, errorFromBody } = await import(`${core}/ApiError.js`);
const { takeTokenFromUrl, TokenStore, TOKEN_STORAGE_KEY } = await import(`${core}/TokenStore.js`);
const { nextPollDelay, anyActive, Poller, ACTIVE_POLL_MS, IDLE_POLL_MS } = await import(`${core}/polling.js`);
const { chooseMap, viewFor, isViewable } = await import(`${core}/state.js`);
const { Store } = await import(`${core}/Store.js`);
const { heightRamp, heightColors, HEIGHT_RAMP_STOPS, srgbToLinear } = await import(`${core}/colorRamp.js`);
const fmt = await import(`${core}/format.js`);
const { frameBox } = await import('../node_modules/.navtiles-test/three/framing.js');

function job(state, progress = 0.5) {
  return {
    id: `j-${state}`,
    map_id: 'm',
    kind: 'build_map',
    state,
    stage: 'tiles',
    progress,
    error: null,
    attempts: 1,
    created_at: '2024-01-01T00:00:00Z',
    started_at: null,
    finished_at: null,
  };
}

function map(id, state, jobState = state === 'ready' ? 'succeeded' : state === 'failed' ? 'failed' : 'running') {
  return {
    id,
    name: id,
    state,
    created_at: '2024-01-01T00:00:00Z',
    source_format: 'las',
    source_bytes: 100,
    units: 'm',
    unit_scale: 1,
    origin: [0, 0, 0],
    bounds: { min: [0, 0, 0], max: [1, 1, 1] },
    points: 10,
    dropped_points: 0,
    planes: null,
    cells: null,
    faces: { fine: null, medium: null, coarse: null },
    tileset_url: state === 'ready' ? `/tiles/${id}/tileset.json` : null,
    tileset_bytes: null,
    job: jobState === null ? null : job(jobState),
  };
}

function jsonResponse(status, body) {
  return new Response(body === null ? null : typeof body === 'string' ? body : JSON.stringify(body), {
    status,
    headers: { 'Content-Type': 'application/json' },
  });
}

describe('takeTokenFromUrl', () => {
  it('takes the token and keeps the other parameters and the fragment', () => {
    const r = takeTokenFromUrl('http://127.0.0.1:8000/?a=1&token=K3y-x&b=2#frag');
    assert.deepEqual(r, { token: 'K3y-x', cleanedUrl: '/?a=1&b=2#frag' });
  });
  it('leaves an address without a token unchanged', () => {
    const href = 'http://127.0.0.1:8000/maps?x=1';
    assert.deepEqual(takeTokenFromUrl(href), { token: null, cleanedUrl: href });
  });
  it('drops an empty token parameter and reports no token', () => {
    assert.deepEqual(takeTokenFromUrl('http://h/?token='), { token: null, cleanedUrl: '/' });
  });
  it('decodes percent-encoded keys', () => {
    assert.equal(takeTokenFromUrl('http://h/?token=a%2Bb%3D').token, 'a+b=');
  });
});

describe('TokenStore', () => {
  it('stores, reads and clears the key under one storage key', () => {
    const m = new Map();
    const storage = {
      getItem: (k) => (m.has(k) ? m.get(k) : null),
      setItem: (k, v) => m.set(k, v),
      removeItem: (k) => m.delete(k),
    };
    const s = new TokenStore(storage);
    assert.equal(s.get(), null);
    s.set('abc');
    assert.equal(m.get(TOKEN_STORAGE_KEY), 'abc');
    assert.equal(s.get(), 'abc');
    s.clear();
    assert.equal(s.get(), null);
    assert.equal(m.size, 0);
  });
});

describe('ApiClient', () => {
  it('sends the bearer key and parses JSON', async () => {
    const calls = [];
    const api = new ApiClient('http://srv/', 'KEY', async (url, init) => {
      calls.push({ url, init });
      return jsonResponse(200, { key_id: 'k', role: 'admin', sensor_ids: [] });
    });
    const me = await api.me();
    assert.deepEqual(me, { key_id: 'k', role: 'admin', sensor_ids: [] });
    assert.equal(calls.length, 1);
    assert.equal(calls[0].url, 'http://srv/api/me');
    assert.equal(calls[0].init.method, 'GET');
    assert.equal(calls[0].init.headers.Authorization, 'Bearer KEY');
  });

  it('sends no Authorization header without a key', async () => {
    let headers;
    const api = new ApiClient('', null, async (_u, init) => {
      headers = init.headers;
      return jsonResponse(200, { status: 'ok', version: '1' });
    });
    await api.health();
    assert.equal('Authorization' in headers, false);
  });

  it('turns an error body into an ApiError with code, message and details', async () => {
    const body = { error: { code: 'unauthorized', message: 'Send a valid key.', details: [{ loc: ['header', 'authorization'], msg: 'missing' }] } };
    const api = new ApiClient('', 'bad', async () => jsonResponse(401, body));
    await assert.rejects(api.me(), (err) => {
      assert.ok(err instanceof ApiError);
      assert.equal(err.status, 401);
      assert.equal(err.unauthorized, true);
      assert.equal(err.code, 'unauthorized');
      assert.equal(err.message, 'Send a valid key.');
      assert.equal(err.describe(), 'Send a valid key. (header.authorization: missing)');
      return true;
    });
  });

  it('names the status when the error body is not the documented shape', async () => {
    const api = new ApiClient('', 'k', async () => new Response('<html>Bad Gateway</html>', { status: 502, statusText: 'Bad Gateway' }));
    await assert.rejects(api.listMaps(), (err) => {
      assert.equal(err.code, 'http_502');
      assert.match(err.message, /502 Bad Gateway: <html>Bad Gateway<\/html>/);
      return true;
    });
  });

  it('reports an unreachable server as network_error', async () => {
    const api = new ApiClient('', 'k', async () => {
      throw new TypeError('fetch failed');
    });
    await assert.rejects(api.listMaps(), (err) => err.code === 'network_error' && err.status === 0 && /fetch failed/.test(err.message));
  });

  it('deletes with DELETE and accepts 204 without a body', async () => {
    let seen;
    const api = new ApiClient('', 'k', async (url, init) => {
      seen = `${init.method} ${url}`;
      return new Response(null, { status: 204 });
    });
    assert.equal(await api.deleteMap('a b'), undefined);
    assert.equal(seen, 'DELETE /api/maps/a%20b');
  });

  it('uploads multipart with file, name and units', async () => {
    let form;
    const api = new ApiClient('', 'k', async (url, init) => {
      assert.equal(url, '/api/maps');
      assert.equal(init.method, 'POST');
      form = init.body;
      return jsonResponse(202, { map_id: 'm1', job_id: 'j1' });
    });
    const file = new Blob(['1 2 3\n'], { type: 'text/plain' });
    const created = await api.uploadMap({ file, fileName: 'c.xyz', name: 'City', units: 'ft' });
    assert.deepEqual(created, { map_id: 'm1', job_id: 'j1' });
    assert.equal(form.get('name'), 'City');
    assert.equal(form.get('units'), 'ft');
    assert.equal(form.get('file').name, 'c.xyz');
    assert.equal(await form.get('file').text(), '1 2 3\n');
  });

  it('leaves units out when not chosen', async () => {
    let form;
    const api = new ApiClient('', 'k', async (_u, init) => {
      form = init.body;
      return jsonResponse(202, { map_id: 'm1', job_id: 'j1' });
    });
    await api.uploadMap({ file: new Blob(['x']), fileName: 'a.las', name: 'A' });
    assert.equal(form.has('units'), false);
  });

  it('resolves relative tileset URLs against the base and keeps absolute ones', () => {
    const api = new ApiClient('http://srv:1/', null);
    assert.equal(api.resolve('/tiles/m/tileset.json'), 'http://srv:1/tiles/m/tileset.json');
    assert.equal(api.resolve('tiles/m/tileset.json'), 'http://srv:1/tiles/m/tileset.json');
    assert.equal(api.resolve('https://cdn/x.json'), 'https://cdn/x.json');
  });
});

describe('error details', () => {
  it('joins pydantic-style field errors', () => {
    assert.equal(
      describeDetails([{ loc: ['body', 'name'], msg: 'required' }, { field: 'units', message: 'bad' }]),
      'body.name: required; units: bad',
    );
  });
  it('renders objects and strings', () => {
    assert.equal(describeDetails({ limit: 5, got: 9 }), 'limit: 5; got: 9');
    assert.equal(describeDetails('x'), 'x');
    assert.equal(describeDetails(null), '');
  });
  it('falls back to the http code when the error has no code', () => {
    const e = errorFromBody(400, 'Bad Request', { error: { message: 'no' } });
    assert.equal(e.code, 'http_400');
    assert.equal(e.message, 'no');
  });
});

describe('polling', () => {
  it('polls fast while any job is queued or running, slowly otherwise', () => {
    assert.equal(nextPollDelay([]), IDLE_POLL_MS);
    assert.equal(nextPollDelay([map('a', 'ready'), map('b', 'failed')]), IDLE_POLL_MS);
    assert.equal(nextPollDelay([map('a', 'ready'), map('b', 'processing', 'queued')]), ACTIVE_POLL_MS);
    assert.equal(nextPollDelay([map('b', 'processing', 'running')]), ACTIVE_POLL_MS);
    assert.equal(anyActive([map('c', 'processing', null)]), true);
    assert.equal(ACTIVE_POLL_MS, 1000);
    assert.equal(IDLE_POLL_MS, 5000);
  });

  it('schedules the next load with the delay its answer calls for, and stops', async () => {
    const timers = [];
    const scheduler = {
      setTimeout: (fn, ms) => {
        const t = { fn, ms, cleared: false };
        timers.push(t);
        return t;
      },
      clearTimeout: (t) => {
        t.cleared = true;
      },
    };
    const answers = [[map('a', 'processing', 'running')], [map('a', 'ready')]];
    const seen = [];
    let loads = 0;
    const p = new Poller(
      async () => answers[Math.min(loads++, answers.length - 1)],
      (maps) => seen.push(maps[0].state),
      (err) => assert.fail(err),
      scheduler,
    );
    p.start();
    await p.poke(); // joins the load start() began
    assert.equal(loads, 1);
    assert.deepEqual(timers.map((t) => t.ms), [ACTIVE_POLL_MS]);
    timers[0].fn();
    await p.poke();
    // poke() cleared the timer tick() set and loaded again.
    assert.deepEqual(seen.slice(0, 2), ['processing', 'ready']);
    assert.equal(timers.at(-1).ms, IDLE_POLL_MS);
    p.stop();
    assert.equal(timers.at(-1).cleared, true);
    assert.equal(p.isRunning, false);
  });

  it('reports a failed load and retries', async () => {
    const timers = [];
    const scheduler = { setTimeout: (fn, ms) => timers.push({ fn, ms }), clearTimeout: () => {} };
    const errors = [];
    const p = new Poller(
      async () => {
        throw new Error('down');
      },
      () => assert.fail('no maps expected'),
      (err) => errors.push(err.message),
      scheduler,
    );
    p.start();
    await p.poke();
    assert.deepEqual(errors, ['down']);
    assert.equal(timers[0].ms, IDLE_POLL_MS);
    p.stop();
  });
});

describe('state', () => {
  const maps = [map('p', 'processing'), map('r1', 'ready'), map('r2', 'ready'), map('f', 'failed')];
  it('picks the first ready map when nothing is chosen', () => {
    assert.deepEqual(chooseMap(maps, null, false), { selectedMapId: 'r1', userSelected: false });
  });
  it('keeps a map the user chose, even one still processing', () => {
    assert.deepEqual(chooseMap(maps, 'p', true), { selectedMapId: 'p', userSelected: true });
    assert.deepEqual(chooseMap(maps, 'r2', true), { selectedMapId: 'r2', userSelected: true });
  });
  it('falls back to the first ready map when the chosen one vanished', () => {
    assert.deepEqual(chooseMap(maps, 'gone', true), { selectedMapId: 'r1', userSelected: false });
    assert.deepEqual(chooseMap([maps[0]], 'gone', true), { selectedMapId: null, userSelected: false });
  });
  it('derives the view', () => {
    const id = { key_id: 'k', role: 'admin', sensor_ids: [] };
    assert.equal(viewFor(null, maps[1]), 'login');
    assert.equal(viewFor(id, maps[1]), 'viewing');
    assert.equal(viewFor(id, maps[0]), 'maps');
    assert.equal(viewFor(id, undefined), 'maps');
    assert.equal(isViewable({ ...maps[1], tileset_url: null }), false);
  });
  it('notifies subscribers with the new and previous state', () => {
    const s = new Store({ a: 1, b: 2 });
    const seen = [];
    const off = s.subscribe((now, prev) => seen.push([now.a, prev.a, now.b]));
    s.set({ a: 3 });
    off();
    s.set({ a: 4 });
    assert.deepEqual(seen, [[3, 1, 2]]);
    assert.deepEqual(s.get(), { a: 4, b: 2 });
  });
});

describe('height colours', () => {
  it('hits the stops exactly and interpolates linearly between them', () => {
    for (const [t, r, g, b] of HEIGHT_RAMP_STOPS) assert.deepEqual(heightRamp(t), [r, g, b]);
    const [, r0, g0, b0] = HEIGHT_RAMP_STOPS[0];
    const [t1, r1, g1, b1] = HEIGHT_RAMP_STOPS[1];
    const mid = heightRamp(t1 / 2);
    [r0 + r1, g0 + g1, b0 + b1].forEach((s, i) => assert.ok(Math.abs(mid[i] - s / 2) < 1e-12));
  });
  it('clamps outside [0, 1] and maps NaN to the start', () => {
    assert.deepEqual(heightRamp(-3), heightRamp(0));
    assert.deepEqual(heightRamp(7), heightRamp(1));
    assert.deepEqual(heightRamp(NaN), heightRamp(0));
  });
  it('gets brighter with height (Rec. 709 luma increases along the ramp)', () => {
    const luma = ([r, g, b]) => 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let prev = -1;
    for (let i = 0; i <= 100; i += 1) {
      const l = luma(heightRamp(i / 100));
      assert.ok(l > prev, `luma not increasing at t=${i / 100}`);
      prev = l;
    }
  });
  it('colours n heights as n rgb triples', () => {
    const c = heightColors(new Float32Array([0, 5, 10]), 0, 10);
    assert.equal(c.length, 9);
    assert.deepEqual([...c.slice(0, 3)], heightRamp(0).map(Math.fround));
    assert.deepEqual([...c.slice(3, 6)], heightRamp(0.5).map(Math.fround));
    assert.deepEqual([...c.slice(6, 9)], heightRamp(1).map(Math.fround));
    const flat = heightColors([2, 2], 2, 2);
    assert.deepEqual([...flat.slice(0, 3)], heightRamp(0.5).map(Math.fround));
  });
  it('converts sRGB to linear with the standard curve', () => {
    assert.equal(srgbToLinear(0), 0);
    assert.ok(Math.abs(srgbToLinear(1) - 1) < 1e-12);
    assert.ok(Math.abs(srgbToLinear(0.5) - 0.21404114) < 1e-7);
    assert.ok(Math.abs(srgbToLinear(0.04) - 0.04 / 12.92) < 1e-15);
  });
});

describe('format', () => {
  it('formats counts, bytes, lengths and progress', () => {
    assert.equal(fmt.formatCount(1234567), '1,234,567');
    assert.equal(fmt.formatCount(null), '–');
    assert.equal(fmt.formatBytes(512), '512 B');
    assert.equal(fmt.formatBytes(1536), '1.50 KiB');
    assert.equal(fmt.formatBytes(50 * 1024 * 1024), '50.0 MiB');
    assert.equal(fmt.formatMetres(1234.5), '1,235 m');
    assert.equal(fmt.formatMetres(12.345), '12.3 m');
    assert.equal(fmt.formatMetres(0.1234), '0.123 m');
    assert.equal(fmt.formatPercent(0.424), '42 %');
    assert.equal(fmt.formatPercent(1.7), '100 %');
    assert.equal(fmt.formatVec3([1, 2.345, -3]), '1.00, 2.35, -3.00');
    assert.deepEqual(fmt.boundsSize({ min: [1, 2, 3], max: [4, 6, 8] }), [3, 4, 5]);
  });
});

describe('frameBox', () => {
  /** Normalised device coordinates of p seen from `pos` looking at `target` with z up. */
  function project(p, pos, target, vfovDeg, aspect) {
    const sub = (a, b) => a.map((v, i) => v - b[i]);
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    const norm = (a) => a.map((v) => v / Math.hypot(...a));
    const f = norm(sub(target, pos));
    const r = norm(cross(f, [0, 0, 1]));
    const u = cross(r, f);
    const v = sub(p, pos);
    const depth = dot(v, f);
    const tanV = Math.tan((vfovDeg * Math.PI) / 360);
    return { depth, x: dot(v, r) / (depth * tanV * aspect), y: dot(v, u) / (depth * tanV) };
  }

  it('keeps every corner of random boxes inside the margin, touching it on two opposite sides', () => {
    const rand = rng(20240601);
    for (let trial = 0; trial < 300; trial += 1) {
      const min = [rand() * 2000 - 1000, rand() * 2000 - 1000, rand() * 100 - 50];
      const size = [1 + rand() * 1500, 1 + rand() * 1500, 0.5 + rand() * 200];
      const max = min.map((v, i) => v + size[i]);
      const fov = 30 + rand() * 50;
      const aspect = 0.4 + rand() * 2.6;
      const az = rand() * 360;
      const el = 10 + rand() * 70;
      const margin = 0.05 + rand() * 0.1;
      const fr = frameBox(min, max, fov, aspect, az, el, margin);
      assert.ok(fr.position[2] > fr.target[2], 'the camera is above the target');
      const xs = [];
      const ys = [];
      for (let i = 0; i < 8; i += 1) {
        const c = [i & 1 ? max[0] : min[0], i & 2 ? max[1] : min[1], i & 4 ? max[2] : min[2]];
        const p = project(c, fr.position, fr.target, fov, aspect);
        assert.ok(p.depth > fr.near && p.depth < fr.far, `trial ${trial}: corner ${i} outside the depth range`);
        xs.push(p.x);
        ys.push(p.y);
      }
      const lim = 1 - margin;
      const all = [...xs, ...ys].map(Math.abs);
      assert.ok(Math.max(...all) <= lim + 1e-9, `trial ${trial}: a corner is outside the view`);
      const touches = (v) => Math.abs(Math.max(...v) - lim) < 1e-6 && Math.abs(Math.min(...v) + lim) < 1e-6;
      assert.ok(touches(xs) || touches(ys), `trial ${trial}: the box does not fill the view on either axis`);
      // The target is the box centre moved within the view plane only: the centre is in view.
      const centre = project(min.map((v, i) => (v + max[i]) / 2), fr.position, fr.target, fov, aspect);
      assert.ok(Math.abs(centre.x) < lim && Math.abs(centre.y) < lim);
    }
  });

  it('looks from the requested compass direction and elevation', () => {
    const fr = frameBox([0, 0, 0], [100, 100, 10], 50, 1.5, 225, 30);
    const d = fr.position.map((v, i) => v - fr.target[i]);
    const horiz = Math.hypot(d[0], d[1]);
    assert.ok(Math.abs(Math.atan2(d[2], horiz) - Math.PI / 6) < 1e-9);
    assert.ok(Math.abs(Math.atan2(d[1], d[0]) - (-3 * Math.PI) / 4) < 1e-9);
  });
});
