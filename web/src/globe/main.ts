/**
 * The globe page: a georeferenced map's 3D Tiles in CesiumJS, on a plain WGS 84 ellipsoid.
 *
 * `/globe.html?map=ID` reads the viewer's stored key (or a `?token=` link, as the viewer does), asks
 * the API for the map, opens its tileset.json through a Cesium `Resource` that sends the key with every
 * request, flies to the tileset and shows the map's name, CRS and origin. Nothing leaves the server's
 * origin: no Cesium ion token, no imagery (`baseLayer: false`), no terrain (the ellipsoid), no sky box.
 * `window.navtilesGlobe` exposes what the page drew (see {@link GlobeDebug}).
 */
import './globe.css';
import {
  BoundingSphere,
  Cartesian3,
  Cartographic,
  Cesium3DTileset,
  CesiumWidget,
  EllipsoidTerrainProvider,
  HeadingPitchRange,
  Ion,
  Math as CesiumMath,
  Matrix4,
  Resource,
} from 'cesium';
import { ApiClient } from '../core/ApiClient.js';
import { ApiError } from '../core/ApiError.js';
import { formatLonLat, georeferenceOf, globeMapId, legendRows } from '../core/globe.js';
import { takeTokenFromUrl, TokenStore } from '../core/TokenStore.js';
import type { MapPublic } from '../core/types.js';

/** What the page exposes for tests and debugging. */
export interface GlobeDebug {
  /** 'loading' → 'flying' → 'ready', or 'error' (see `error`) */
  readonly state: string;
  readonly error: string | null;
  readonly mapId: string | null;
  /** frames rendered so far (requestRenderMode: only when something changed) */
  readonly frames: number;
  /** the tileset's `tilesLoaded` (every tile the current view needs is loaded) */
  readonly tilesLoaded: boolean;
  /** how often `allTilesLoaded` fired, and the first time after the page started (ms) */
  readonly allTilesLoadedCount: number;
  readonly firstAllTilesLoadedMs: number | null;
  /** every `tileFailed` (url: message) */
  readonly tileErrors: string[];
  /** the last frame's tileset statistics */
  stats(): { selected: number; visited: number; numberOfCommands: number; numberOfPointsSelected: number;
    numberOfTilesWithContentReady: number; numberOfLoadedTilesTotal: number; numberOfPendingRequests: number;
    numberOfTilesProcessing: number; geometryByteLength: number } | null;
  /** the tileset's bounding sphere in ECEF metres, and its centre as lon/lat/height */
  boundingSphere(): { center: [number, number, number]; radius: number; lonLatHeight: [number, number, number] } | null;
  /** the root tile's transform (16 numbers, column-major) as CesiumJS holds it */
  rootTransform(): number[] | null;
  /** lon, lat (degrees), height (m) of the map-local origin as the root transform places it; null: no transform */
  transformOrigin(): [number, number, number] | null;
  /** show or hide the tileset; resolves after the next rendered frame */
  setTilesetShown(shown: boolean): Promise<number>;
  /** request one frame and resolve once it is rendered */
  renderOnce(): Promise<number>;
}

const FLIGHT_S = 1.0;
/** Where vite.config.ts copies CesiumJS's workers and assets (read by CesiumJS at its first use). */
(window as unknown as { CESIUM_BASE_URL: string }).CESIUM_BASE_URL = '/cesium/';

const started = performance.now();
const facts = document.getElementById('globe-facts') as HTMLElement;
const status = document.getElementById('globe-status') as HTMLElement;
const container = document.getElementById('globe') as HTMLElement;

let state = 'loading';
let error: string | null = null;
let widget: CesiumWidget | null = null;
let tileset: Cesium3DTileset | null = null;
let frames = 0;
let allTilesLoadedCount = 0;
let firstAllTilesLoadedMs: number | null = null;
const tileErrors: string[] = [];
const frameWaiters: Array<(frame: number) => void> = [];

function setStatus(text: string, kind: 'loading' | 'ready' | 'error'): void {
  status.textContent = text;
  status.dataset.status = kind;
}

function fail(message: string): void {
  state = 'error';
  error = message;
  setStatus(message, 'error');
}

function row(key: string, label: string, text: string): HTMLElement {
  const div = document.createElement('div');
  div.className = 'info-row';
  div.dataset.key = key;
  const dt = document.createElement('dt');
  dt.textContent = label;
  const dd = document.createElement('dd');
  dd.textContent = text;
  div.append(dt, dd);
  return div;
}

/** lon, lat, height of where the root transform puts the local origin, null when it is the identity. */
function transformOrigin(t: Cesium3DTileset): [number, number, number] | null {
  const m = t.root.transform;
  if (Matrix4.equals(m, Matrix4.IDENTITY)) return null;
  const c = Cartographic.fromCartesian(Matrix4.getTranslation(m, new Cartesian3()));
  if (!c) return null;
  return [CesiumMath.toDegrees(c.longitude), CesiumMath.toDegrees(c.latitude), c.height];
}

function nextFrame(): Promise<number> {
  return new Promise((resolve) => {
    frameWaiters.push(resolve);
    widget?.scene.requestRender();
  });
}

const debug: GlobeDebug = {
  get state() { return state; },
  get error() { return error; },
  get mapId() { return globeMapId(window.location.href); },
  get frames() { return frames; },
  get tilesLoaded() { return tileset?.tilesLoaded ?? false; },
  get allTilesLoadedCount() { return allTilesLoadedCount; },
  get firstAllTilesLoadedMs() { return firstAllTilesLoadedMs; },
  get tileErrors() { return [...tileErrors]; },
  stats() {
    if (!tileset) return null;
    const s = (tileset as unknown as { statistics: Record<string, number> }).statistics;
    const pick = (k: string): number => Number(s[k] ?? 0);
    return {
      selected: pick('selected'), visited: pick('visited'), numberOfCommands: pick('numberOfCommands'),
      numberOfPointsSelected: pick('numberOfPointsSelected'),
      numberOfTilesWithContentReady: pick('numberOfTilesWithContentReady'),
      numberOfLoadedTilesTotal: pick('numberOfLoadedTilesTotal'), numberOfPendingRequests: pick('numberOfPendingRequests'),
      numberOfTilesProcessing: pick('numberOfTilesProcessing'), geometryByteLength: pick('geometryByteLength'),
    };
  },
  boundingSphere() {
    if (!tileset) return null;
    const s: BoundingSphere = tileset.boundingSphere;
    const c = Cartographic.fromCartesian(s.center);
    return {
      center: [s.center.x, s.center.y, s.center.z], radius: s.radius,
      lonLatHeight: [CesiumMath.toDegrees(c.longitude), CesiumMath.toDegrees(c.latitude), c.height],
    };
  },
  rootTransform() {
    return tileset ? Matrix4.toArray(tileset.root.transform) : null;
  },
  transformOrigin() {
    return tileset ? transformOrigin(tileset) : null;
  },
  async setTilesetShown(shown: boolean) {
    if (tileset) tileset.show = shown;
    return nextFrame();
  },
  renderOnce: nextFrame,
};
Object.defineProperty(window, 'navtilesGlobe', { value: debug, writable: false, configurable: false });

async function start(): Promise<void> {
  const mapId = globeMapId(window.location.href);
  if (!mapId) return fail('no map given: open this page as /globe.html?map=ID (the viewer links to it)');
  const tokens = new TokenStore(window.localStorage);
  const { token, cleanedUrl } = takeTokenFromUrl(window.location.href);
  if (token) {
    tokens.set(token);
    window.history.replaceState(null, '', cleanedUrl);
  }
  const key = tokens.get();
  if (!key) return fail('not logged in: log in to the viewer first, then follow its globe link');
  const api = new ApiClient('', key);
  let map: MapPublic;
  try {
    map = await api.getMap(mapId);
  } catch (err) {
    return fail(err instanceof ApiError ? `${err.code}: ${err.message}` : `cannot read map ${mapId}: ${String(err)}`);
  }
  document.title = `${map.name} · navtiles globe`;
  if (map.state !== 'ready' || !map.tileset_url) return fail(`map ${map.name} is ${map.state}; its tiles are not built yet`);

  // No Cesium ion: no token, no imagery, no terrain service; the workers and assets come from this server.
  Ion.defaultAccessToken = '';
  widget = new CesiumWidget(container, {
    baseLayer: false,
    terrainProvider: new EllipsoidTerrainProvider(),
    skyBox: false,
    skyAtmosphere: false,
    requestRenderMode: true,
    maximumRenderTimeChange: Number.POSITIVE_INFINITY,
    msaaSamples: 1,
    showRenderLoopErrors: false,
  });
  const scene = widget.scene;
  scene.globe.showGroundAtmosphere = false;
  scene.fog.enabled = false;
  scene.renderError.addEventListener((_scene, err) => fail(`render error: ${String(err)}`));
  scene.postRender.addEventListener(() => {
    frames += 1;
    for (const resolve of frameWaiters.splice(0)) resolve(frames);
  });

  const resource = new Resource({ url: api.resolve(map.tileset_url), headers: api.authHeaders() });
  try {
    tileset = await Cesium3DTileset.fromUrl(resource, { maximumScreenSpaceError: 16 });
  } catch (err) {
    return fail(`cannot open the tileset: ${err instanceof Error ? err.message : String(err)}`);
  }
  tileset.tileFailed.addEventListener((e: { url: string; message: string }) => {
    tileErrors.push(`${e.url}: ${e.message}`);
    setStatus(`tile failed: ${e.message}`, 'error');
  });
  tileset.allTilesLoaded.addEventListener(() => {
    allTilesLoadedCount += 1;
    if (firstAllTilesLoadedMs === null) firstAllTilesLoadedMs = performance.now() - started;
    if (state === 'ready' && tileErrors.length === 0) setStatus('tiles loaded', 'ready');
  });
  // Where the map lies: the answer's CRS and WGS 84 origin; a tileset placed by its root transform alone
  // (a server that does not name the CRS) still shows, its origin read from the transform.
  const placed = transformOrigin(tileset);
  const geo = georeferenceOf(map);
  if (!geo && !placed) {
    return fail(`map ${map.name} is not georeferenced: it has no CRS and its tileset no transform, so it has no place on the globe`);
  }
  const legend = geo ?? { crs: 'not given', crsName: null, origin_wgs84: placed as [number, number, number] };
  facts.replaceChildren(...legendRows(map, legend).map(([k, label, text]) => row(k, label, text)));
  scene.primitives.add(tileset);
  const sphere = tileset.boundingSphere;
  const centre = Cartographic.fromCartesian(sphere.center);
  facts.append(row('centre', 'Tileset centre', formatLonLat(CesiumMath.toDegrees(centre.longitude), CesiumMath.toDegrees(centre.latitude))));
  state = 'flying';
  setStatus('flying to the map…', 'loading');
  const offset = new HeadingPitchRange(0, CesiumMath.toRadians(-40), Math.max(sphere.radius * 3, 50));
  await new Promise<void>((resolve) => {
    widget!.scene.camera.flyToBoundingSphere(sphere, { duration: FLIGHT_S, offset, complete: resolve, cancel: resolve });
    scene.requestRender();
  });
  // leave the camera free to orbit the Earth, not locked onto the sphere's frame
  scene.camera.lookAtTransform(Matrix4.IDENTITY);
  state = 'ready';
  setStatus(tileset.tilesLoaded ? 'tiles loaded' : 'loading tiles…', tileset.tilesLoaded ? 'ready' : 'loading');
  scene.requestRender();
}

start().catch((err: unknown) => fail(err instanceof Error ? err.message : String(err)));
