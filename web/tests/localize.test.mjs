// Unit tests of the viewer's localisation replay helpers (no three.js, no DOM): the scan at a
// flight time, track runs with gaps, their line segments, the summary rows and the error chart.
// Run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';
import { rng } from './helpers.mjs';

const core = '../node_modules/.navtiles-test/core';
const { TRACK_STYLES, cssColor, errorChart, runSegments, scanAt, trackRows, trackRuns } = await import(`${core}/localize.js`);

describe('scanAt', () => {
  it('is the last scan taken at or before t, by bisection, against a linear scan', () => {
    const r = rng(3);
    for (let trial = 0; trial < 50; trial += 1) {
      const times = [];
      let t = r();
      for (let i = 0; i < 1 + Math.floor(r() * 40); i += 1) times.push((t += 0.1 + r()));
      for (let q = 0; q < 20; q += 1) {
        const at = times[0] - 1 + r() * (times[times.length - 1] - times[0] + 2);
        let want = 0;
        for (let i = 0; i < times.length; i += 1) if (times[i] <= at) want = i;
        assert.equal(scanAt(times, at), want, `${at} in ${times}`);
      }
      assert.equal(scanAt(times, times[times.length - 1]), times.length - 1);
    }
    assert.equal(scanAt([], 3), -1);
  });
});

describe('track runs', () => {
  it('splits a track at the scans without a position and draws each run as segments', () => {
    const p = (x) => [x, 2 * x, 1];
    const runs = trackRuns([p(0), p(1), null, null, p(4), null, p(6), p(7), p(8)]);
    assert.deepEqual(runs, [[p(0), p(1)], [p(4)], [p(6), p(7), p(8)]]);
    const seg = runSegments(runs);
    // 1 + 0 + 2 segments, none across a gap
    assert.equal(seg.length, 3 * 6);
    assert.deepEqual([...seg.slice(0, 6)], [0, 0, 1, 1, 2, 1]);
    assert.deepEqual([...seg.slice(6, 12)], [6, 12, 1, 7, 14, 1]);
    assert.deepEqual([...seg.slice(12)], [7, 14, 1, 8, 16, 1]);
    assert.deepEqual(trackRuns([null, null]), []);
    assert.equal(runSegments([]).length, 0);
  });
});

describe('summary rows and chart', () => {
  const replay = {
    times_s: [0, 0.5, 1, 1.5],
    tracks: [
      { method: 'ours', errors_m: [0.1, 0.2, 0.05, 0.15], positions: [], mean_m: 0.125, max_m: 0.2, available: 1 },
      { method: 'gps', errors_m: [3, null, 4.5, 2], positions: [], mean_m: 3.1666, max_m: 4.5, available: 0.75 },
    ],
  };

  it('shows mean, max, availability and the error of the scan shown', () => {
    const rows = trackRows(replay.tracks, 1);
    assert.deepEqual(rows.map((r) => r.method), ['ours', 'gps']);
    assert.deepEqual(rows[0], { method: 'ours', label: TRACK_STYLES.ours.label, mean: '0.13 m', max: '0.20 m', available: '100 %', now: '0.20 m' });
    assert.equal(rows[1].now, '–');
    assert.equal(rows[1].available, '75 %');
    assert.equal(trackRows(replay.tracks, 2)[1].now, '4.50 m');
  });

  it('scales the chart to the largest error and breaks a line where a method gave nothing', () => {
    const { paths, top } = errorChart(replay, 300, 100);
    assert.equal(top, 4.5);
    assert.equal(paths.gps, 'M0.0 33.3 M200.0 0.0 L300.0 55.6');
    assert.equal(paths.ours.split(' ').filter((s) => s.startsWith('L')).length, 3);
    assert.ok(paths.ours.startsWith('M0.0 97.8'));
    // errors below 1 m keep a 1 m scale
    assert.equal(errorChart({ times_s: [0, 1], tracks: [replay.tracks[0]] }, 10, 10).top, 1);
  });

  it('writes colours as CSS hex', () => {
    assert.equal(cssColor(0x3fa9ff), '#3fa9ff');
    assert.equal(cssColor(0xff), '#0000ff');
  });
});
