// Unit tests of the viewer's signed tile URLs (core/tileAccess.ts) and the API client's use of them.
// Run with `npm run test:core`.
import assert from 'node:assert/strict';
import { describe, it } from 'node:test';

const core = '../node_modules/.navtiles-test/core';
const { isSignedUrl, unsignedUrl, withTileQuery, tilePrefix, TileAccess } = await import(`${core}/tileAccess.js`);
const { ApiClient } = await import(`${core}/ApiClient.js`);

const MAP = 'map_0123456789abcdef';
const Q1 = 'md5=AAAAAAAAAAAAAAAAAAAAAA&expires=1700003600';
const Q2 = 'md5=BBBBBBBBBBBBBBBBBBBBBB&expires=1700007200';

function token(query, expires, base = 'https://tiles.example.org') {
  return { query, expires, expires_at: new Date(expires * 1000).toISOString(), base_url: base,
    tileset_url: `${base}/tiles/${MAP}/tileset.json?${query}` };
}

describe('which URLs carry a token', () => {
  it('md5 present, not empty, not 0 (names case-insensitive), as the server reads it', () => {
    assert.equal(isSignedUrl(`/tiles/${MAP}/tileset.json?${Q1}`), true);
    assert.equal(isSignedUrl(`https://t.example/tiles/${MAP}/tileset.json?a=1&MD5=x`), true);
    assert.equal(isSignedUrl(`/tiles/${MAP}/tileset.json`), false);
    assert.equal(isSignedUrl(`/tiles/${MAP}/tileset.json?md5=&expires=1`), false);
    assert.equal(isSignedUrl(`/tiles/${MAP}/tileset.json?md5=0`), false);
    assert.equal(isSignedUrl(null), false);
  });
  it('unsignedUrl drops only the token', () => {
    assert.equal(unsignedUrl(`/tiles/${MAP}/tileset.json?${Q1}`), `/tiles/${MAP}/tileset.json`);
    assert.equal(unsignedUrl(`/tiles/${MAP}/t.json?v=2&${Q1}`), `/tiles/${MAP}/t.json?v=2`);
    assert.equal(unsignedUrl(`/tiles/${MAP}/t.json`), `/tiles/${MAP}/t.json`);
  });
});

describe('withTileQuery', () => {
  it('puts the query on every URL under the map prefix, replacing an older token', () => {
    assert.equal(tilePrefix(MAP), `/tiles/${MAP}/`);
    const base = `https://tiles.example.org/tiles/${MAP}`;
    assert.equal(withTileQuery(`${base}/points/r0.glb`, MAP, Q1), `${base}/points/r0.glb?${Q1}`);
    assert.equal(withTileQuery(`${base}/points/r0.glb?${Q1}`, MAP, Q2), `${base}/points/r0.glb?${Q2}`);
    assert.equal(withTileQuery(`${base}/x.glb?v=3`, MAP, Q1), `${base}/x.glb?v=3&${Q1}`);
    assert.equal(withTileQuery(`${base}/x.glb#frag`, MAP, Q1), `${base}/x.glb?${Q1}#frag`);
    assert.equal(withTileQuery(`/tiles/${MAP}/cells/3.glb`, MAP, Q1), `/tiles/${MAP}/cells/3.glb?${Q1}`);
  });
  it('leaves URLs of other maps and other paths alone', () => {
    assert.equal(withTileQuery('https://t.example/tiles/map_ffffffffffffffff/a.glb', MAP, Q1), 'https://t.example/tiles/map_ffffffffffffffff/a.glb');
    assert.equal(withTileQuery(`https://t.example/api/maps/${MAP}`, MAP, Q1), `https://t.example/api/maps/${MAP}`);
    assert.equal(withTileQuery(`https://t.example/x/tiles/${MAP}/a.glb`, MAP, Q1), `https://t.example/x/tiles/${MAP}/a.glb`);
  });
});

describe('TileAccess', () => {
  it('fetches tiles at the public base with its token; sign() is what the tileset loader uses', async () => {
    const asked = [];
    const api = { tileToken: async (id) => { asked.push(id); return token(Q1, 1700003600); } };
    const access = new TileAccess(api, MAP, () => 1700000000 * 1000);
    assert.equal(access.current, null);
    assert.equal(access.sign('https://x/tiles/a'), 'https://x/tiles/a');
    await access.refresh();
    assert.deepEqual(asked, [MAP]);
    assert.equal(access.tilesetUrl, `https://tiles.example.org/tiles/${MAP}/tileset.json?${Q1}`);
    assert.equal(access.url(`/tiles/${MAP}/cells/1/to/2.glb`), `https://tiles.example.org/tiles/${MAP}/cells/1/to/2.glb?${Q1}`);
    assert.equal(access.covers(`/tiles/${MAP}/cells/1.glb`), true);
    assert.equal(access.covers(`/api/maps/${MAP}/cells/1/missing`), false);
    // a relative content URI resolved against the tileset's URL has lost the query: sign puts it back
    const resolved = new URL('points/tileset.json', `https://tiles.example.org/tiles/${MAP}/`).toString();
    assert.equal(access.sign(resolved), `https://tiles.example.org/tiles/${MAP}/points/tileset.json?${Q1}`);
  });
  it('renews at 80 % of the lifetime, never later than a minute before expiry', async () => {
    let now = 1700000000 * 1000;
    const long = new TileAccess({ tileToken: async () => token(Q1, 1700003600) }, MAP, () => now);
    await long.refresh();
    assert.equal(long.renewAt(), (1700003600 - 720) * 1000);
    const short = new TileAccess({ tileToken: async () => token(Q1, 1700000120) }, MAP, () => now);
    await short.refresh();
    assert.equal(short.renewAt(), (1700000120 - 60) * 1000);
    now += 1;
  });
  it('start() renews on a timer and the new token goes on every URL from then on', async () => {
    const tokens = [token(Q1, Math.floor(Date.now() / 1000) + 2), token(Q2, Math.floor(Date.now() / 1000) + 3600)];
    let calls = 0;
    const access = new TileAccess({ tileToken: async () => tokens[Math.min(calls++, 1)] }, MAP);
    await access.refresh();
    assert.ok(access.sign(`https://h/tiles/${MAP}/a.glb`).endsWith(Q1));
    access.start();
    await new Promise((r) => setTimeout(r, 2200));
    access.stop();
    assert.equal(calls, 2);
    assert.ok(access.sign(`https://h/tiles/${MAP}/a.glb`).endsWith(Q2));
  });
  it('a failed renewal is reported and the current token kept', async () => {
    let calls = 0;
    const errors = [];
    const access = new TileAccess({
      tileToken: async () => {
        calls += 1;
        if (calls > 1) throw new Error('offline');
        return token(Q1, Math.floor(Date.now() / 1000) + 2);
      },
    }, MAP);
    access.onError = (m) => errors.push(m);
    await access.refresh();
    access.start();
    await new Promise((r) => setTimeout(r, 2200));
    access.stop();
    assert.equal(calls, 2);
    assert.match(errors[0], /offline/);
    assert.ok(access.sign(`https://h/tiles/${MAP}/a.glb`).endsWith(Q1));
  });
});

describe('ApiClient with signed tile URLs', () => {
  it('asks POST /api/maps/{id}/tile-token with the key', async () => {
    const seen = [];
    const api = new ApiClient('http://api.example', 'nt_key', async (url, init) => {
      seen.push({ url, init });
      return new Response(JSON.stringify(token(Q1, 1700003600)), { status: 200 });
    });
    const t = await api.tileToken(MAP, 600);
    assert.equal(t.query, Q1);
    assert.equal(seen[0].url, `http://api.example/api/maps/${MAP}/tile-token`);
    assert.equal(seen[0].init.method, 'POST');
    assert.equal(seen[0].init.body, '{"ttl_s":600}');
    assert.equal(seen[0].init.headers.Authorization, 'Bearer nt_key');
  });
  it('fetches the map\'s tiles at their signed URL without the key; other requests as before', async () => {
    const seen = [];
    const api = new ApiClient('http://api.example', 'nt_key', async (url, init) => {
      seen.push({ url, auth: init.headers?.Authorization ?? null, method: init.method });
      return new Response(new Uint8Array([1, 2, 3]), { status: 200 });
    });
    const access = new TileAccess({ tileToken: async () => token(Q1, 1700003600, '') }, MAP);
    await access.refresh();
    api.setTileAccess(access);
    await api.fetchTile(`/tiles/${MAP}/cells/4.glb`);
    await api.fetchTile(`/tiles/map_ffffffffffffffff/cells/4.glb`);
    await api.fetchTile(`/api/maps/${MAP}/cells/4/missing`, undefined, { items: [] });
    api.setTileAccess(null);
    await api.fetchTile(`/tiles/${MAP}/cells/4.glb`);
    assert.deepEqual(seen, [
      { url: `http://api.example/tiles/${MAP}/cells/4.glb?${Q1}`, auth: null, method: 'GET' },
      { url: 'http://api.example/tiles/map_ffffffffffffffff/cells/4.glb', auth: 'Bearer nt_key', method: 'GET' },
      { url: `http://api.example/api/maps/${MAP}/cells/4/missing`, auth: 'Bearer nt_key', method: 'POST' },
      { url: `http://api.example/tiles/${MAP}/cells/4.glb`, auth: 'Bearer nt_key', method: 'GET' },
    ]);
  });
});
