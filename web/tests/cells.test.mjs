// Unit tests of the viewer's navigation cells and PVS colouring (no three.js, no DOM): kind
// filters, the undirected neighbour graph, box wireframes, picking a cell along a view ray (seeded
// random grids of boxes), locating the free space in front of a surface, LOD counts, the log colour
// map and its legend range, the PVS plan, job labels and the cell routes of the API client.
// Run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';
import { rng } from './helpers.mjs';

const core = '../node_modules/.navtiles-test/core';
const cellsMod = await import(`${core}/cells.js`);
const {
  BOX_EDGES, boxEdgePositions, cellCenter, cellHolds, cellsOfKind, countByKind, formatCellBox, indexCells, levelOfL,
  locateProbe, lodCounts, neighborPairs, pairSegmentPositions, parseCellId, pickCell, rayBox, isCellKindFilter,
} = cellsMod;
const { PVS_RAMP_STOPS, luminance, metresEquivalent, pvsNorm, pvsPlan, pvsRamp, pvsRange, pvsTicks, rgbHex } = await import(`${core}/pvs.js`);
const { jobKindLabel, jobLine } = await import(`${core}/format.js`);
const { ApiClient } = await import(`${core}/ApiClient.js`);

/**
 * Cells tiling [0, nx·sx] × [0, ny·sy] × [z0, z0 + nz·sz] with random cuts along each axis (so
 * boxes differ in size), kinds by layer, neighbours by shared faces of positive area (brute force).
 */
function randomGrid(rand, nx = 5, ny = 4, nz = 3) {
  const cuts = (n) => {
    const c = [0];
    for (let i = 0; i < n; i += 1) c.push(c[c.length - 1] + 1 + rand() * 4);
    return c;
  };
  const X = cuts(nx);
  const Y = cuts(ny);
  const Z = cuts(nz).map((z) => z + 2);
  const cells = [];
  for (let k = 0; k < nz; k += 1) {
    for (let j = 0; j < ny; j += 1) {
      for (let i = 0; i < nx; i += 1) {
        cells.push({ id: cells.length, kind: k === 0 ? 'ground' : 'aerial', min: [X[i], Y[j], Z[k]], max: [X[i + 1], Y[j + 1], Z[k + 1]], neighbors: [], pvs_faces: 0 });
      }
    }
  }
  const overlap = (a0, a1, b0, b1) => Math.min(a1, b1) - Math.max(a0, b0);
  for (const a of cells) {
    for (const b of cells) {
      if (a === b) continue;
      let touch = 0;
      let positive = 0;
      for (let d = 0; d < 3; d += 1) {
        const o = overlap(a.min[d], a.max[d], b.min[d], b.max[d]);
        if (Math.abs(o) < 1e-12) touch += 1;
        else if (o > 0) positive += 1;
      }
      if (touch === 1 && positive === 2) a.neighbors.push(b.id);
    }
  }
  return { cells, extent: { min: [X[0], Y[0], Z[0]], max: [X[nx], Y[ny], Z[nz]] } };
}

describe('cell kinds and the neighbour graph', () => {
  it('filters by kind and counts the kinds', () => {
    const { cells } = randomGrid(rng(1));
    const n = countByKind(cells);
    assert.equal(n.ground + n.aerial, cells.length);
    assert.equal(cellsOfKind(cells, 'both').length, cells.length);
    assert.ok(cellsOfKind(cells, 'ground').every((c) => c.kind === 'ground'));
    assert.equal(cellsOfKind(cells, 'ground').length, n.ground);
    assert.equal(cellsOfKind(cells, 'aerial').length, n.aerial);
    assert.ok(isCellKindFilter('both') && isCellKindFilter('aerial') && !isCellKindFilter('sky'));
  });
  it('gives each undirected neighbour pair once, both ends in the filter (seeded grids, brute force)', () => {
    for (let seed = 0; seed < 30; seed += 1) {
      const { cells } = randomGrid(rng(seed), 2 + (seed % 4), 2 + (seed % 3), 1 + (seed % 3));
      for (const filter of ['both', 'ground', 'aerial']) {
        const shown = cellsOfKind(cells, filter);
        const ids = new Set(shown.map((c) => c.id));
        const brute = new Set();
        for (const c of shown) for (const m of c.neighbors) if (ids.has(m)) brute.add(`${Math.min(c.id, m)}:${Math.max(c.id, m)}`);
        const pairs = neighborPairs(shown);
        assert.equal(pairs.length, brute.size, `seed ${seed} ${filter}`);
        assert.equal(new Set(pairs.map((p) => `${p[0]}:${p[1]}`)).size, pairs.length);
        assert.ok(pairs.every(([a, b]) => a < b && ids.has(a) && ids.has(b)));
      }
    }
  });
  it('still gives an edge listed on one side only, once, and drops self-loops', () => {
    const cells = [
      { id: 0, kind: 'ground', min: [0, 0, 0], max: [1, 1, 1], neighbors: [1, 0], pvs_faces: 0 },
      { id: 1, kind: 'ground', min: [1, 0, 0], max: [2, 1, 1], neighbors: [], pvs_faces: 0 },
      { id: 2, kind: 'aerial', min: [0, 0, 1], max: [1, 1, 2], neighbors: [0], pvs_faces: 0 },
    ];
    assert.deepEqual(neighborPairs(cells), [[0, 1], [0, 2]]);
    assert.deepEqual(neighborPairs(cellsOfKind(cells, 'ground')), [[0, 1]]);
  });
  it('draws 12 axis-aligned edges per box spanning its size, and one segment per pair between centres', () => {
    const { cells } = randomGrid(rng(3));
    const pos = boxEdgePositions(cells);
    assert.equal(pos.length, cells.length * BOX_EDGES * 2 * 3);
    cells.forEach((c, i) => {
      const counts = [0, 0, 0];
      for (let e = 0; e < BOX_EDGES; e += 1) {
        const o = (i * BOX_EDGES + e) * 6;
        const d = [0, 1, 2].map((k) => Math.abs(pos[o + 3 + k] - pos[o + k]));
        const axis = d.findIndex((v) => v > 0);
        assert.ok(axis >= 0 && d.filter((v) => v > 0).length === 1, 'an edge runs along one axis');
        assert.ok(Math.abs(d[axis] - (c.max[axis] - c.min[axis])) < 1e-4);
        counts[axis] += 1;
        for (let k = 0; k < 3; k += 1) {
          for (const p of [pos[o + k], pos[o + 3 + k]]) assert.ok(Math.abs(p - c.min[k]) < 1e-4 || Math.abs(p - c.max[k]) < 1e-4);
        }
      }
      assert.deepEqual(counts, [4, 4, 4]);
    });
    const pairs = neighborPairs(cells);
    const seg = pairSegmentPositions(indexCells(cells), pairs);
    assert.equal(seg.length, pairs.length * 6);
    const [a, b] = pairs[0];
    assert.deepEqual([...seg.slice(0, 3)].map((v) => Math.fround(v)), cellCenter(cells[a]).map((v) => Math.fround(v)));
    assert.deepEqual([...seg.slice(3, 6)].map((v) => Math.fround(v)), cellCenter(cells[b]).map((v) => Math.fround(v)));
  });
});

describe('picking a cell along a view ray', () => {
  it('intersects boxes by the slab test', () => {
    assert.deepEqual(rayBox([-1, 0.5, 0.5], [1, 0, 0], [0, 0, 0], [1, 1, 1]), [1, 2]);
    assert.equal(rayBox([-1, 2, 0.5], [1, 0, 0], [0, 0, 0], [1, 1, 1]), null);
    const inside = rayBox([0.5, 0.5, 0.5], [0, 0, 1], [0, 0, 0], [1, 1, 1]);
    assert.ok(inside[0] < 0 && inside[1] > 0);
  });
  it('picks the cell whose centre the ray goes through, from outside and from inside the grid (seeded)', () => {
    const rand = rng(11);
    let tried = 0;
    for (let g = 0; g < 20; g += 1) {
      const { cells, extent } = randomGrid(rand);
      const span = [0, 1, 2].map((i) => extent.max[i] - extent.min[i]);
      for (let k = 0; k < 25; k += 1) {
        const target = cells[Math.floor(rand() * cells.length)];
        // a camera above and to the south-west, or somewhere inside the grid
        const cam = k % 5 === 0
          ? [0, 1, 2].map((i) => extent.min[i] + rand() * span[i])
          : [extent.min[0] - span[0] * (0.2 + rand()), extent.min[1] - span[1] * (0.2 + rand()), extent.max[2] + span[2] * (0.5 + rand())];
        const c = cellCenter(target);
        const d = [c[0] - cam[0], c[1] - cam[1], c[2] - cam[2]];
        if (Math.hypot(...d) < 1e-6) continue;
        assert.equal(pickCell(cam, d, cells), target.id, `grid ${g}, target ${target.id}, camera ${cam}`);
        tried += 1;
      }
    }
    assert.ok(tried > 400);
  });
  it('ignores boxes behind the camera and returns null when the ray meets none', () => {
    const cells = [
      { id: 0, kind: 'ground', min: [0, 0, 0], max: [1, 1, 1], neighbors: [], pvs_faces: 0 },
      { id: 1, kind: 'ground', min: [5, 0, 0], max: [6, 1, 1], neighbors: [], pvs_faces: 0 },
    ];
    assert.equal(pickCell([3, 0.5, 0.5], [1, 0, 0], cells), 1);
    assert.equal(pickCell([3, 0.5, 0.5], [-1, 0, 0], cells), 0);
    assert.equal(pickCell([3, 5, 0.5], [1, 0, 0], cells), null);
    assert.equal(pickCell([3, 0.5, 0.5], [0, 0, 0], cells), null);
  });
});

describe('locating the cell in front of a surface', () => {
  const cells = [
    { id: 0, kind: 'ground', min: [0, 0, 1], max: [10, 10, 4], neighbors: [1], pvs_faces: 0 },
    { id: 1, kind: 'aerial', min: [0, 0, 4], max: [10, 10, 20], neighbors: [0], pvs_faces: 0 },
  ];
  it('steps back from the hit towards the camera into the first cell that holds the point', () => {
    const hit = [5, 5, 0];
    const probe = locateProbe(hit, [5, 5, 50], cells);
    assert.ok(probe && probe.cellId === 0 && cellHolds(cells[0], probe.point));
    assert.ok(probe.point[2] >= 1 && probe.point[2] <= 2, `the nearest free point, got z ${probe.point[2]}`);
    const roof = locateProbe([5, 5, 2.5], [5, 5, 50], [cells[1]]);
    assert.equal(roof.cellId, 1);
    assert.ok(roof.point[2] >= 4);
  });
  it('gives null with no cell in front or the camera at the hit', () => {
    assert.equal(locateProbe([50, 50, 0], [50, 50, 10], cells), null);
    assert.equal(locateProbe([5, 5, 0], [5, 5, 0], cells), null);
    assert.equal(locateProbe([5, 5, 0], [5, 5, 0.7], cells), null, 'never past the camera');
  });
});

describe('LOD counts, levels, ids and boxes', () => {
  it('counts features per level and the planes among them', () => {
    const lod = { features: [{ feature: 0, lod: 'fine' }, { feature: 3, lod: 'medium' }, { feature: -1, lod: 'medium' }, { feature: -4, lod: 'coarse' }, { feature: 7, lod: 'coarse' }] };
    assert.deepEqual(lodCounts(lod), { levels: { fine: 1, medium: 2, coarse: 2 }, planes: { fine: 1, medium: 1, coarse: 1 }, features: 5 });
  });
  it('levels follow the thresholds [fine_l, medium_l], at or above', () => {
    const th = [0.1, 0.025];
    assert.equal(levelOfL(0.1, th), 'fine');
    assert.equal(levelOfL(0.5, th), 'fine');
    assert.equal(levelOfL(0.0999, th), 'medium');
    assert.equal(levelOfL(0.025, th), 'medium');
    assert.equal(levelOfL(0.0249, th), 'coarse');
    assert.equal(levelOfL(0, th), 'coarse');
  });
  it('takes typed ids the map has, nothing else', () => {
    const known = new Set([0, 1, 2, 10]);
    assert.equal(parseCellId(' 10 ', known), 10);
    assert.equal(parseCellId('3', known), null);
    assert.equal(parseCellId('-1', known), null);
    assert.equal(parseCellId('1.5', known), null);
    assert.equal(parseCellId('', known), null);
  });
  it('formats a box with its size', () => {
    assert.equal(formatCellBox({ min: [-2, -2, 2], max: [4, 2, 3] }), '-2, -2, 2 → 4, 2, 3 (6 × 4 × 1 m)');
  });
});

describe('the PVS colour map and legend', () => {
  it('runs through the viridis stops, its lightness strictly growing', () => {
    assert.equal(rgbHex(pvsRamp(0)), PVS_RAMP_STOPS[0]);
    assert.equal(rgbHex(pvsRamp(1)), PVS_RAMP_STOPS[PVS_RAMP_STOPS.length - 1]);
    assert.equal(rgbHex(pvsRamp(0.5)), PVS_RAMP_STOPS[5]);
    assert.equal(rgbHex(pvsRamp(-3)), PVS_RAMP_STOPS[0]);
    assert.equal(rgbHex(pvsRamp(Number.NaN)), PVS_RAMP_STOPS[0]);
    let prev = -1;
    for (let i = 0; i <= 1000; i += 1) {
      const l = luminance(pvsRamp(i / 1000));
      assert.ok(l > prev, `lightness at ${i / 1000}`);
      prev = l;
    }
  });
  it('spans whole decades around the values and both thresholds', () => {
    const rand = rng(5);
    for (let k = 0; k < 200; k += 1) {
      const values = Array.from({ length: 1 + Math.floor(rand() * 50) }, () => 10 ** (-4 + rand() * 4.3));
      const th = [0.1, 0.025];
      const [lo, hi] = pvsRange(values, th);
      assert.ok(lo <= Math.min(...values, ...th) && hi >= Math.max(...values, ...th));
      assert.ok(Math.abs(Math.log10(lo) - Math.round(Math.log10(lo))) < 1e-9 && Math.abs(Math.log10(hi) - Math.round(Math.log10(hi))) < 1e-9);
      assert.ok(hi / lo < 100 * (Math.max(...values, ...th) / Math.min(...values, ...th)) + 1e-9, 'no wasted decades');
    }
    assert.deepEqual(pvsRange([0, -1, Number.NaN], [0.1, 0.025]), [0.01, 0.1]);
    assert.deepEqual(pvsRange([], []), [0.01, 1]);
    assert.deepEqual(pvsRange([0.1], [0.1, 0.1]), [0.1, 1]);
  });
  it('maps L onto [0, 1] by its logarithm, monotonically, clamped; ticks are the decades; metres are 1/L', () => {
    assert.equal(pvsNorm(0.01, 0.001, 0.1), 0.5);
    assert.equal(pvsNorm(0, 0.001, 0.1), 0);
    assert.equal(pvsNorm(5, 0.001, 0.1), 1);
    let prev = -1;
    for (let e = -4; e <= 1; e += 0.01) {
      const t = pvsNorm(10 ** e, 1e-3, 1);
      assert.ok(t >= prev);
      prev = t;
    }
    assert.deepEqual(pvsTicks(0.001, 1), [0.001, 0.01, 0.1, 1]);
    assert.equal(metresEquivalent(0.025), 40);
    assert.equal(metresEquivalent(0), Infinity);
  });
  it('groups a PVS answer by feature, keeps face indices and colours by log L', () => {
    const pvs = { cell_id: 7, feature: [3, 3, -1, 5, -2, 3], face: [10, 2, 0, 4, 7, 5], l_max: [0.002, 0.2, 0.05, 0.03, 0.01, 0.9] };
    const plan = pvsPlan(pvs, [0.1, 0.025]);
    assert.equal(plan.cellId, 7);
    assert.equal(plan.faces, 6);
    assert.equal(plan.planeFaces, 4);
    assert.deepEqual([...plan.byFeature.keys()].sort((a, b) => a - b), [-2, -1, 3, 5]);
    assert.deepEqual([...plan.byFeature.get(3).faces], [10, 2, 5]);
    assert.deepEqual([...plan.byFeature.get(-2).faces], [7]);
    assert.deepEqual(plan.range, [0.001, 1]);
    assert.deepEqual(plan.thresholds, [0.1, 0.025]);
    const c = plan.byFeature.get(3).colors;
    const lum = [0, 1, 2].map((j) => luminance([c[3 * j], c[3 * j + 1], c[3 * j + 2]]));
    assert.ok(lum[0] < lum[1] && lum[1] < lum[2], 'lighter with larger L');
    assert.throws(() => pvsPlan({ cell_id: 1, feature: [1], face: [], l_max: [1] }, [0.1, 0.025]), /differ in length/);
  });
});

describe('job labels in the map list', () => {
  it('names the job kind before its state and stage', () => {
    assert.equal(jobKindLabel('build_map'), 'build');
    assert.equal(jobKindLabel('build_nav'), 'navigation');
    assert.equal(jobLine({ kind: 'build_nav', state: 'running', stage: 'pvs' }), 'navigation · running · pvs');
    assert.equal(jobLine({ kind: 'build_map', state: 'succeeded', stage: 'tiles' }), 'build · succeeded · tiles');
    assert.equal(jobLine({ kind: 'build_nav', state: 'queued', stage: '' }), 'navigation · queued');
  });
});

describe('ApiClient cell routes', () => {
  function recorder(body, status = 200) {
    const calls = [];
    const api = new ApiClient('http://h:1', 'KEY', async (url, init) => {
      calls.push({ url, init });
      return new Response(JSON.stringify(body), { status, headers: { 'Content-Type': 'application/json' } });
    });
    return { api, calls };
  }
  it('lists the cells, with a bbox when given', async () => {
    const cell = { id: 0, kind: 'ground', min: [0, 0, 0], max: [1, 1, 1], neighbors: [], pvs_faces: 3 };
    const { api, calls } = recorder({ cells: [cell] });
    assert.deepEqual(await api.getCells('m1'), [cell]);
    await api.getCells('m1', { min: [0, -1, 2], max: [3, 4.5, 6] });
    assert.equal(calls[0].url, 'http://h:1/api/maps/m1/cells');
    assert.equal(calls[1].url, 'http://h:1/api/maps/m1/cells?bbox=0%2C-1%2C2%2C3%2C4.5%2C6');
    assert.equal(calls[0].init.headers.Authorization, 'Bearer KEY');
  });
  it('locates a point, and turns 404 no_cell into an ApiError', async () => {
    const { api, calls } = recorder({ cell_id: 12 });
    assert.equal(await api.locateCell('m', [1.5, -2, 30]), 12);
    assert.equal(calls[0].url, 'http://h:1/api/maps/m/cells/locate?x=1.5&y=-2&z=30');
    const miss = recorder({ error: { code: 'no_cell', message: 'no navigation cell holds it', details: null } }, 404);
    await assert.rejects(miss.api.locateCell('m', [0, 0, 0]), (e) => e.status === 404 && e.code === 'no_cell');
  });
  it('fetches a cell’s LOD and PVS', async () => {
    const { api, calls } = recorder({ cell_id: 4, feature: [], face: [], l_max: [] });
    await api.getCellPvs('m', 4);
    await api.getCellLod('m', 4);
    assert.deepEqual(calls.map((c) => c.url), ['http://h:1/api/maps/m/cells/4/pvs', 'http://h:1/api/maps/m/cells/4/lod']);
  });
});
