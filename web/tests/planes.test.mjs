// Unit tests of the viewer's plane features (no three.js, no DOM): feature colours, the forced-LOD
// rule (against a model of REPLACE refinement), the storage table, plane descriptors and the planes
// API call. Run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';
import { rng } from './helpers.mjs';

const core = '../node_modules/.navtiles-test/core';
const { FEATURE_PALETTE, RESIDUAL_COLOR, RESIDUAL_FEATURE, featureColor, isResidualFeature } = await import(`${core}/featureColors.js`);
// the levels in refinement order (coarse first) and the modes (auto or a forced level: the wire's StreamLod)
const { LOD_LEVELS_COARSE_FIRST: LOD_LEVELS, emptyLodFaces, forcedViewError, isLodLevel, lodOfUri } = await import(`${core}/lod.js`);
const { STREAM_LODS: LOD_MODES } = await import(`${core}/types.js`);
const { isStreamLod: isLodMode } = await import(`${core}/mission.js`);
const { formatReduction, storageRows } = await import(`${core}/storage.js`);
const { formatArea, indexPlanes, planeDescriptor, planeRings } = await import(`${core}/planes.js`);
const { ApiClient } = await import(`${core}/ApiClient.js`);

function rgb(hex) {
  return [(hex >> 16) & 0xff, (hex >> 8) & 0xff, hex & 0xff];
}

function saturation(hex) {
  const c = rgb(hex);
  const max = Math.max(...c);
  return max === 0 ? 0 : (max - Math.min(...c)) / max;
}

function distance(a, b) {
  const x = rgb(a);
  const y = rgb(b);
  return Math.hypot(x[0] - y[0], x[1] - y[1], x[2] - y[2]);
}

describe('feature colours', () => {
  it('gives a feature the same colour every time, from its id alone', () => {
    for (let id = 0; id < 500; id += 1) {
      assert.equal(featureColor(id), featureColor(id));
      assert.equal(featureColor(id), FEATURE_PALETTE[id % FEATURE_PALETTE.length]);
    }
  });
  it('gives consecutive ids distinct colours, a palette-length run all of them', () => {
    for (let start = 0; start < 200; start += 7) {
      const run = new Set();
      for (let id = start; id < start + FEATURE_PALETTE.length; id += 1) run.add(featureColor(id));
      assert.equal(run.size, FEATURE_PALETTE.length);
    }
  });
  it('keeps the palette saturated, distinct and away from the grey, the background and the highlight', () => {
    assert.ok(FEATURE_PALETTE.length >= 12);
    for (const c of FEATURE_PALETTE) {
      assert.ok(saturation(c) >= 0.5, `palette colour ${c.toString(16)} is too pale (${saturation(c).toFixed(2)})`);
      assert.ok(distance(c, RESIDUAL_COLOR) >= 80, `palette colour ${c.toString(16)} is near the residual grey`);
      assert.ok(distance(c, 0x1b1f24) >= 90, `palette colour ${c.toString(16)} is near the background`);
      assert.ok(distance(c, 0xffffff) >= 120, `palette colour ${c.toString(16)} is near the white highlight`);
    }
    let closest = Infinity;
    for (let i = 0; i < FEATURE_PALETTE.length; i += 1) {
      for (let j = i + 1; j < FEATURE_PALETTE.length; j += 1) closest = Math.min(closest, distance(FEATURE_PALETTE[i], FEATURE_PALETTE[j]));
    }
    assert.ok(closest >= 60, `two palette colours are only ${closest.toFixed(1)} apart`);
  });
  it('paints non-planar pieces (feature -1) and non-ids grey', () => {
    assert.equal(RESIDUAL_FEATURE, -1);
    assert.equal(saturation(RESIDUAL_COLOR), 0);
    for (const f of [-1, -7, 1.5, Number.NaN]) {
      assert.ok(isResidualFeature(f));
      assert.equal(featureColor(f), RESIDUAL_COLOR);
    }
    assert.ok(!isResidualFeature(0));
    assert.ok(!FEATURE_PALETTE.includes(RESIDUAL_COLOR));
  });
});

describe('LOD of a tile', () => {
  it('reads the level from the map tileset layout', () => {
    assert.equal(lodOfUri('mesh/coarse/0.glb'), 'coarse');
    assert.equal(lodOfUri('mesh/medium/12.glb'), 'medium');
    assert.equal(lodOfUri('http://h:8000/tiles/map_1/mesh/fine/3.glb?v=2#x'), 'fine');
    assert.equal(lodOfUri('./mesh/fine/3.glb'), 'fine');
  });
  it('knows no level for point tiles, tilesets and look-alikes', () => {
    for (const u of ['points/tileset.json', 'points/r0.glb', 'mesh/ultra/1.glb', 'amesh/fine/1.glb', 'mesh/fine/a/1.glb', 'mesh/fine/', '', null, undefined]) {
      assert.equal(lodOfUri(u), null, String(u));
    }
  });
  it('names the levels and modes', () => {
    assert.deepEqual([...LOD_LEVELS], ['coarse', 'medium', 'fine']);
    assert.deepEqual([...LOD_MODES], ['auto', 'fine', 'medium', 'coarse']);
    assert.ok(LOD_MODES.every(isLodMode) && !isLodMode('ultra'));
    assert.ok(LOD_LEVELS.every(isLodLevel) && !isLodLevel('auto'));
    assert.deepEqual(emptyLodFaces(), { coarse: 0, medium: 0, fine: 0 });
  });
  it('leaves the errors alone in auto and forces coarser levels to refine, the forced one to stop', () => {
    for (const e of [0, 0.3, 7, Infinity]) {
      for (const l of LOD_LEVELS) assert.equal(forcedViewError(l, 'auto', e), e);
      assert.equal(forcedViewError('coarse', 'medium', e), Infinity);
      assert.equal(forcedViewError('medium', 'medium', e), 0);
      assert.equal(forcedViewError('fine', 'medium', e), e);
      assert.equal(forcedViewError('coarse', 'fine', e), Infinity);
      assert.equal(forcedViewError('medium', 'fine', e), Infinity);
      assert.equal(forcedViewError('fine', 'fine', e), 0);
      assert.equal(forcedViewError('coarse', 'coarse', e), 0);
    }
  });
});

/**
 * A model of the renderer's REPLACE refinement: a tile whose screen-space error exceeds the target
 * is replaced by its children, else drawn. The error is geometricError / (distance * k), infinite
 * when the camera is inside the tile (distance 0), as in 3DTilesRendererJS.
 */
function drawnTiles(tiles, mode, target) {
  const out = [];
  const visit = (t) => {
    const camera = t.distance === 0 ? Infinity : t.geometricError / (t.distance * 0.002);
    const error = forcedViewError(t.level, mode, camera);
    if (t.children.length > 0 && error > target) t.children.forEach(visit);
    else out.push(t);
  };
  tiles.forEach(visit);
  return out;
}

/** A random map tree: coarse tiles with medium children with fine leaves, features spread over them. */
function randomTree(rand) {
  const tiles = [];
  let feature = 0;
  const make = (level, features) => {
    const k = LOD_LEVELS.indexOf(level);
    const t = { level, features, geometricError: k === 2 ? 0 : rand() * 5, distance: rand() < 0.15 ? 0 : rand() * 400, children: [] };
    if (k < 2) {
      // split the features among 1–4 children
      const parts = 1 + Math.floor(rand() * Math.min(4, features.length));
      for (let i = 0; i < parts; i += 1) {
        const sub = features.filter((_, j) => j % parts === i);
        if (sub.length) t.children.push(make(LOD_LEVELS[k + 1], sub));
      }
    }
    return t;
  };
  const n = 1 + Math.floor(rand() * 4);
  for (let i = 0; i < n; i += 1) {
    const features = Array.from({ length: 1 + Math.floor(rand() * 9) }, () => feature++);
    tiles.push(make('coarse', features));
  }
  return { tiles, features: feature };
}

describe('forced LOD against REPLACE refinement', () => {
  it('draws every feature exactly once, all at the forced level, wherever the camera is', () => {
    const rand = rng(11);
    for (let trial = 0; trial < 300; trial += 1) {
      const { tiles, features } = randomTree(rand);
      const target = 1 + rand() * 20;
      for (const mode of LOD_MODES) {
        const drawn = drawnTiles(tiles, mode, target);
        const seen = drawn.flatMap((t) => t.features).sort((a, b) => a - b);
        assert.deepEqual(seen, Array.from({ length: features }, (_, i) => i), `trial ${trial} mode ${mode}: a feature is missing or twice`);
        if (mode !== 'auto') assert.ok(drawn.every((t) => t.level === mode), `trial ${trial}: forced ${mode} drew ${drawn.map((t) => t.level)}`);
      }
    }
  });
  it('refines by distance in auto: near tiles finer than far ones', () => {
    const leaf = (d) => ({ level: 'fine', features: [0], geometricError: 0, distance: d, children: [] });
    const tree = (d) => [{ level: 'coarse', features: [0], geometricError: 2, distance: d, children: [{ level: 'medium', features: [0], geometricError: 0.5, distance: d, children: [leaf(d)] }] }];
    assert.equal(drawnTiles(tree(1000), 'auto', 6)[0].level, 'coarse');
    assert.equal(drawnTiles(tree(100), 'auto', 6)[0].level, 'medium');
    assert.equal(drawnTiles(tree(10), 'auto', 6)[0].level, 'fine');
    assert.equal(drawnTiles(tree(0), 'coarse', 6)[0].level, 'coarse');
  });
});

const REPORT = {
  cloud: { points: 100000, bytes: 1500000 },
  lods: {
    fine: { features: 149, vertices: 6859, faces: 9616, residual_faces: 6410, bytes: 311184, gzip_bytes: 118210, planar_bytes: 180304, reduction: 4.8, max_hausdorff_m: 0 },
    medium: { features: 149, vertices: 6539, faces: 9008, residual_faces: 5834, bytes: 303836, gzip_bytes: 108225, planar_bytes: 179640, reduction: 4.9, max_hausdorff_m: 0.3985 },
    coarse: { features: 149, vertices: 3514, faces: 3737, residual_faces: 1390, bytes: 225984, gzip_bytes: 58279, planar_bytes: 155356, reduction: 6.6, max_hausdorff_m: 1.8464 },
  },
  residual: { points: 11613, meshed_points: 9006, dropped_points: 2607, pieces: 117 },
};

describe('storage table', () => {
  it('lists the cloud, then fine, medium and coarse with the report numbers', () => {
    const rows = storageRows(REPORT);
    assert.deepEqual(rows.map((r) => r.key), ['cloud', 'fine', 'medium', 'coarse']);
    assert.deepEqual(rows[0], {
      key: 'cloud', label: 'cloud', elements: 100000, elementsLabel: 'points', faces: null, nonPlanarFaces: null,
      features: null, bytes: 1500000, gzipBytes: null, reduction: 1, maxHausdorffM: null,
    });
    for (const r of rows.slice(1)) {
      const s = REPORT.lods[r.key];
      assert.equal(r.elementsLabel, 'vertices');
      assert.deepEqual(
        [r.elements, r.faces, r.nonPlanarFaces, r.features, r.bytes, r.gzipBytes, r.reduction, r.maxHausdorffM],
        [s.vertices, s.faces, s.residual_faces, s.features, s.bytes, s.gzip_bytes, s.reduction, s.max_hausdorff_m],
      );
    }
  });
  it('formats reduction factors', () => {
    assert.equal(formatReduction(4.84), '4.8×');
    assert.equal(formatReduction(1), '1.0×');
    assert.equal(formatReduction(123.4), '123×');
    assert.equal(formatReduction(null), '–');
  });
});

const PLANE = {
  id: 42,
  normal: [0.00012, -0.6, 0.8],
  offset: -13.98512,
  inliers: 12345,
  area: 1234.56,
  rms: 0.0307,
  boundary: [[0, 0, 1], [4, 0, 1], [4, 3, 1], [0, 3, 1]],
  holes: [[[1, 1, 1], [1, 2, 1], [2, 2, 1]]],
};

describe('plane descriptor', () => {
  it('lists id, LOD, normal, offset, inliers, area, RMS and outline', () => {
    const rows = Object.fromEntries(planeDescriptor(PLANE, 'medium').map((r) => [r.key, r.value]));
    assert.deepEqual(rows, {
      id: '42',
      lod: 'medium',
      normal: '0.0001, -0.6000, 0.8000',
      offset: '-13.985 m',
      inliers: '12,345',
      area: '1,234.6 m²',
      rms: '30.7 mm',
      boundary: '4 vertices, 1 holes',
    });
    assert.equal(Object.fromEntries(planeDescriptor({ ...PLANE, holes: [] }, null).map((r) => [r.key, r.value])).lod, '–');
  });
  it('formats areas, indexes planes and lists the rings to outline', () => {
    assert.equal(formatArea(0.04), '0.0');
    assert.equal(formatArea(73.7363), '73.7');
    assert.equal(formatArea(Number.NaN), '–');
    const idx = indexPlanes([PLANE, { ...PLANE, id: 7 }]);
    assert.equal(idx.get(42), PLANE);
    assert.equal(idx.get(7).id, 7);
    assert.equal(idx.get(1), undefined);
    assert.deepEqual(planeRings(PLANE), [PLANE.boundary, PLANE.holes[0]]);
    assert.deepEqual(planeRings({ ...PLANE, holes: [[[0, 0, 0]]] }), [PLANE.boundary]);
  });
});

describe('ApiClient.getPlanes', () => {
  it('GETs the map planes with the key and returns the list', async () => {
    const calls = [];
    const api = new ApiClient('http://h:1', 'KEY', async (url, init) => {
      calls.push({ url, init });
      return new Response(JSON.stringify({ planes: [PLANE] }), { status: 200, headers: { 'Content-Type': 'application/json' } });
    });
    const planes = await api.getPlanes('map/1');
    assert.deepEqual(planes, [PLANE]);
    assert.equal(calls.length, 1);
    assert.equal(calls[0].url, 'http://h:1/api/maps/map%2F1/planes');
    assert.equal(calls[0].init.method, 'GET');
    assert.equal(calls[0].init.headers.Authorization, 'Bearer KEY');
  });
  it('turns a 409 into an ApiError with the server message', async () => {
    const api = new ApiClient('', 'KEY', async () =>
      new Response(JSON.stringify({ error: { code: 'map_not_ready', message: 'map is processing', details: null } }), { status: 409 }),
    );
    await assert.rejects(api.getPlanes('m'), (e) => e.status === 409 && e.code === 'map_not_ready');
  });
});
