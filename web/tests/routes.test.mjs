// Unit tests of the viewer's routes core (no three.js, no DOM): endpoints lifted from clicked
// surfaces, the body of POST /api/maps/{id}/routes, the comparison of the objectives' routes (best
// per column) and the colours of the cells that see a point. Run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';

const core = '../node_modules/.navtiles-test/core';
const {
  ROUTE_OBJECTIVES,
  OBJECTIVE_COLORS,
  COMPARE_COLUMNS,
  liftedPick,
  startBody,
  goalBody,
  routeRequest,
  describePick,
  compareRows,
  routeFigures,
  formatFigure,
  visibilityColors,
  isRouteObjective,
  isVehicleBand,
  cssHex,
} = await import(`${core}/routes.js`);
const { pvsRamp, rgbHex } = await import(`${core}/pvs.js`);

/** A Route as the API answers it, with the figures given. */
function route(objective, figures, cells = [0, 1, 2]) {
  return {
    objective,
    cells,
    polyline: [[0, 0, 1], [5, 0, 1], [9, 3, 1]],
    length_m: figures.length_m,
    duration_s: figures.duration_s,
    cost: 1,
    stream: { total_bytes: figures.bytes, initial_bytes: 10, transitions: [], mean_bandwidth_bps: 1 },
    figures: { mean_lambda_min: 0, unobservable_cells: 0, ...figures },
    vantage: null,
  };
}

describe('objectives', () => {
  it('are the four of the API, each with a distinct colour', () => {
    assert.deepEqual([...ROUTE_OBJECTIVES], ['shortest', 'least_data', 'localizable', 'safest']);
    const colors = ROUTE_OBJECTIVES.map((o) => OBJECTIVE_COLORS[o]);
    assert.equal(new Set(colors).size, 4);
    for (const o of ROUTE_OBJECTIVES) assert.ok(isRouteObjective(o));
    assert.ok(!isRouteObjective('fastest') && !isRouteObjective(undefined));
    assert.ok(isVehicleBand('ground') && isVehicleBand('aerial') && !isVehicleBand('water'));
    assert.equal(cssHex(0x00ff10), '#00ff10');
  });
});

describe('endpoints and the request body', () => {
  it('lifts a clicked surface point straight up, keeping the surface', () => {
    const p = liftedPick([10, -4.5, 2.25], 1.5);
    assert.deepEqual(p, { kind: 'point', point: [10, -4.5, 3.75], surface: [10, -4.5, 2.25] });
    assert.throws(() => liftedPick([0, 0, 0], -1), RangeError);
    assert.throws(() => liftedPick([0, 0, 0], Number.NaN), RangeError);
  });

  it('writes each kind of start and goal as the API takes it', () => {
    const pt = liftedPick([1, 2, 3], 2);
    assert.deepEqual(startBody(pt), { x: 1, y: 2, z: 5 });
    assert.deepEqual(startBody({ kind: 'cell', cell: 7 }), { cell: 7 });
    assert.throws(() => startBody({ kind: 'see', point: [0, 0, 0] }), RangeError);
    assert.throws(() => startBody({ kind: 'see_event', eventId: 'e1', label: null }), RangeError);
    assert.deepEqual(goalBody(pt), { x: 1, y: 2, z: 5 });
    assert.deepEqual(goalBody({ kind: 'cell', cell: 0 }), { cell: 0 });
    assert.deepEqual(goalBody({ kind: 'see', point: [4, 5, 6] }), { see: { x: 4, y: 5, z: 6 } });
    assert.deepEqual(goalBody({ kind: 'see_event', eventId: 'ev_9', label: 'gunshot' }), { see_event: 'ev_9' });
  });

  it('builds the whole body and refuses a bad speed, clearance or objective', () => {
    const a = liftedPick([0, 0, 0], 1.5);
    const b = { kind: 'see_event', eventId: 'ev_1', label: null };
    const body = routeRequest(a, b, { band: 'ground', speedMps: 4, clearanceM: 0.5 }, 'safest');
    assert.deepEqual(body, {
      start: { x: 0, y: 0, z: 1.5 },
      goal: { see_event: 'ev_1' },
      vehicle: { band: 'ground', speed_mps: 4, clearance_m: 0.5 },
      objective: 'safest',
    });
    for (const speedMps of [0, -1, Number.NaN, Infinity]) assert.throws(() => routeRequest(a, b, { band: 'aerial', speedMps, clearanceM: 0 }, 'shortest'), /speed/);
    for (const clearanceM of [-0.1, Number.NaN]) assert.throws(() => routeRequest(a, b, { band: 'aerial', speedMps: 1, clearanceM }, 'shortest'), /clearance/);
    assert.throws(() => routeRequest(a, b, { band: 'aerial', speedMps: 1, clearanceM: 0 }, 'fastest'), /objective/);
  });

  it('describes each pick in one line', () => {
    assert.equal(describePick(null), 'not set');
    assert.equal(describePick(liftedPick([1, 2, 3], 1.5)), '(1.0, 2.0, 4.5) m, 1.5 m above the surface');
    assert.equal(describePick({ kind: 'cell', cell: 12 }), 'cell 12');
    assert.match(describePick({ kind: 'see', point: [1, 2, 3] }), /^a cell that sees \(1\.0, 2\.0, 3\.0\) m$/);
    assert.equal(describePick({ kind: 'see_event', eventId: 'ev_3', label: 'gunshot' }), 'a cell that sees event ev_3 (gunshot)');
  });
});

describe('comparison', () => {
  const routes = [
    route('safest', { length_m: 60, duration_s: 12, bytes: 9000, worst_lambda_min: 0.5, least_clearance_m: 4.5 }),
    route('shortest', { length_m: 40, duration_s: 8, bytes: 12000, worst_lambda_min: 0.2, least_clearance_m: 1.2 }, [0, 1]),
    route('localizable', { length_m: 52, duration_s: 10.4, bytes: 11000, worst_lambda_min: 2.5, least_clearance_m: 2 }),
    route('least_data', { length_m: 45, duration_s: 9, bytes: 7000, worst_lambda_min: 0.2, least_clearance_m: null }),
  ];

  it('lists the routes in objective order with their figures', () => {
    const rows = compareRows(routes);
    assert.deepEqual(rows.map((r) => r.objective), ['shortest', 'least_data', 'localizable', 'safest']);
    assert.deepEqual(rows[0].values, { length_m: 40, duration_s: 8, bytes: 12000, worst_lambda_min: 0.2, least_clearance_m: 1.2 });
    assert.equal(rows[0].cells, 2);
    assert.equal(rows[1].values.least_clearance_m, null);
    assert.deepEqual(COMPARE_COLUMNS.map((c) => c.key), ['length_m', 'duration_s', 'bytes', 'worst_lambda_min', 'least_clearance_m']);
  });

  it('marks the best of each column: least length, duration and bytes, most λmin and clearance', () => {
    const best = Object.fromEntries(compareRows(routes).map((r) => [r.objective, r.best]));
    assert.deepEqual(best.shortest, ['length_m', 'duration_s']);
    assert.deepEqual(best.least_data, ['bytes']);
    assert.deepEqual(best.localizable, ['worst_lambda_min']);
    assert.deepEqual(best.safest, ['least_clearance_m']);
  });

  it('marks every tied row, and nothing when a single route is shown', () => {
    const tied = compareRows([route('shortest', { length_m: 5, duration_s: 1, bytes: 3, worst_lambda_min: 1, least_clearance_m: 1 }), route('safest', { length_m: 5, duration_s: 2, bytes: 4, worst_lambda_min: 1, least_clearance_m: 2 })]);
    assert.deepEqual(tied[0].best, ['length_m', 'duration_s', 'bytes', 'worst_lambda_min']);
    assert.deepEqual(tied[1].best, ['length_m', 'worst_lambda_min', 'least_clearance_m']);
    assert.deepEqual(compareRows([routes[0]])[0].best, []);
  });

  it('reads the figures from the route and formats them', () => {
    assert.deepEqual(routeFigures(routes[0]), { length_m: 60, duration_s: 12, bytes: 9000, worst_lambda_min: 0.5, least_clearance_m: 4.5 });
    assert.equal(formatFigure('length_m', 12.345), '12.35 m');
    assert.equal(formatFigure('duration_s', 3.21), '3.2 s');
    assert.equal(formatFigure('bytes', 999), '999 B');
    assert.equal(formatFigure('bytes', 12_345), '12.3 kB');
    assert.equal(formatFigure('bytes', 2_500_000), '2.50 MB');
    assert.equal(formatFigure('worst_lambda_min', 0.12345), '0.123');
    assert.equal(formatFigure('least_clearance_m', null), '–');
  });
});

describe('visibility colours', () => {
  it('colours each seeing cell by its L over the answer range (the PVS heat ramp)', () => {
    const cells = [
      { cell: 4, distance_m: 10, l_value: 0.1, samples: 27 },
      { cell: 9, distance_m: 5, l_value: 0.3, samples: 3 },
      { cell: 2, distance_m: 7, l_value: 0.2, samples: 10 },
    ];
    const { colors, range } = visibilityColors(cells);
    assert.deepEqual(range, [0.1, 0.3]);
    assert.deepEqual([...colors.keys()].sort((a, b) => a - b), [2, 4, 9]);
    assert.equal(colors.get(4), rgbHex(pvsRamp(0)));
    assert.equal(colors.get(9), rgbHex(pvsRamp(1)));
    assert.equal(colors.get(2), rgbHex(pvsRamp((0.2 - 0.1) / 0.2)));
    assert.notEqual(colors.get(4), colors.get(9));
  });

  it('gives one cell the top colour and no cells none', () => {
    const one = visibilityColors([{ cell: 1, distance_m: 1, l_value: 0.5, samples: 1 }]);
    assert.equal(one.colors.get(1), rgbHex(pvsRamp(1)));
    const none = visibilityColors([]);
    assert.equal(none.colors.size, 0);
  });
});
