// Unit tests of the globe page's core (no CesiumJS, no DOM): which maps it shows, its address and the
// legend's text. Run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';

const core = '../node_modules/.navtiles-test/core';
const { georeferenceOf, globeHref, globeMapId, formatLonLat, legendRows } = await import(`${core}/globe.js`);

const base = {
  id: 'm-1', name: 'Delft AHN3', state: 'ready', tileset_url: '/tiles/m-1/tileset.json',
  origin: [85000, 446000, 0], bounds: { min: [0, 0, 0], max: [10, 10, 10] },
};
const delft = { ...base, crs: 'EPSG:28992', crs_name: 'Amersfoort / RD New', origin_wgs84: [4.3571, 52.0116, 43.2] };

describe('georeferenceOf', () => {
  it('reads crs and origin_wgs84 of a georeferenced map', () => {
    assert.deepEqual(georeferenceOf(delft), { crs: 'EPSG:28992', crsName: 'Amersfoort / RD New', origin_wgs84: [4.3571, 52.0116, 43.2] });
    assert.equal(georeferenceOf({ ...delft, crs_name: null }).crsName, null);
  });
  it('is null for a map in its local frame only, or with a broken placement', () => {
    assert.equal(georeferenceOf(base), null);
    assert.equal(georeferenceOf({ ...delft, crs: null }), null);
    assert.equal(georeferenceOf({ ...delft, crs: '' }), null);
    assert.equal(georeferenceOf({ ...delft, origin_wgs84: null }), null);
    assert.equal(georeferenceOf({ ...delft, origin_wgs84: [4.3, 52.0] }), null);
    assert.equal(georeferenceOf({ ...delft, origin_wgs84: [4.3, Number.NaN, 0] }), null);
    assert.equal(georeferenceOf({ ...delft, origin_wgs84: ['4.3', 52, 0] }), null);
  });
});

describe('globeHref / globeMapId', () => {
  it('links ready georeferenced maps only', () => {
    assert.equal(globeHref(delft), '/globe.html?map=m-1');
    assert.equal(globeHref(base), null);
    assert.equal(globeHref({ ...delft, state: 'processing', tileset_url: null }), null);
    assert.equal(globeHref({ ...delft, tileset_url: null }), null);
  });
  it('round-trips ids that need escaping', () => {
    const id = 'a b&c/ü';
    const href = globeHref({ ...delft, id });
    assert.equal(href, `/globe.html?map=${encodeURIComponent(id)}`);
    assert.equal(globeMapId(`http://127.0.0.1:8000${href}`), id);
    assert.equal(globeMapId(href), id);
  });
  it('is null without a map parameter', () => {
    assert.equal(globeMapId('http://127.0.0.1:8000/globe.html'), null);
    assert.equal(globeMapId('http://127.0.0.1:8000/globe.html?map=%20'), null);
  });
});

describe('legend', () => {
  it('writes hemispheres and degrees', () => {
    assert.equal(formatLonLat(4.357123456, 52.0116), '4.35712° E, 52.01160° N');
    assert.equal(formatLonLat(-123.0751, 44.0498), '123.07510° W, 44.04980° N');
    assert.equal(formatLonLat(151.2, -33.86, 2), '151.20° E, 33.86° S');
  });
  it('lists name, CRS, its name, origin and height', () => {
    const rows = legendRows(delft, georeferenceOf(delft));
    assert.deepEqual(rows.map((r) => r[0]), ['name', 'crs', 'crs_name', 'origin', 'height']);
    assert.deepEqual(rows.map((r) => r[2]), ['Delft AHN3', 'EPSG:28992', 'Amersfoort / RD New', '4.35710° E, 52.01160° N',
      '43.20 m (WGS 84 ellipsoid)']);
    const unnamed = legendRows(delft, { ...georeferenceOf(delft), crsName: null });
    assert.deepEqual(unnamed.map((r) => r[0]), ['name', 'crs', 'origin', 'height']);
  });
});
