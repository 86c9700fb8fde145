import { ApiError, errorFromBody } from './ApiError.js';
import { eventsQuery, type EventFilters, type OpsEvent } from './opsEvents.js';
import type { TileAccess } from './tileAccess.js';
import type { CellLocated, CellLod, CellPublic, CellPvs, CellsPublic, ChangeFeatureCollection, ChangeReport, ClipPublic, EventOrder, Health, Identity, JobPublic, LocalizeReplay, MapCreated, MapPublic, MapsPublic, PlanePublic, PlanesPublic, ReplayRequest, Route, RouteRequest, SensorPublic, SensorsPublic, StreamPlan, StreamPlanRequest, TileToken, TourCreate, TourPublic, TourSimulateRequest, TourSimulation, Units, VisibilityPublic } from './types.js';

export type FetchLike = (input: string, init?: RequestInit) => Promise<Response>;

/** A downloaded binary resource and what it cost on the wire. */
export interface Download {
  /** the decoded body */
  data: ArrayBuffer;
  /** the Content-Encoding it was sent with ('identity' when none) */
  encoding: string;
  /** bytes transferred for the body (before decoding), or null when the answer does not say */
  transferBytes: number | null;
}

/**
 * The bytes a response's body took on the wire: its Content-Length (the length of the coded
 * body), else the Resource Timing entry's `encodedBodySize`, else, when it was sent uncoded, the
 * decoded length; null when none of these is known.
 */
export function transferSize(headers: { get(name: string): string | null }, decodedLength: number, encodedBodySize: number | null = null): { encoding: string; bytes: number | null } {
  const encoding = (headers.get('content-encoding') ?? '').trim().toLowerCase() || 'identity';
  const cl = headers.get('content-length');
  if (cl !== null && /^\d+$/.test(cl.trim())) return { encoding, bytes: Number(cl.trim()) };
  if (encodedBodySize !== null && encodedBodySize > 0) return { encoding, bytes: encodedBodySize };
  return { encoding, bytes: encoding === 'identity' ? decodedLength : null };
}

export interface UploadRequest {
  file: Blob;
  fileName: string;
  name: string;
  units?: Units;
}

/** A thin typed client of the navtiles HTTP API; every call sends `Authorization: Bearer <key>`. */
export class ApiClient {
  readonly baseUrl: string;
  private token: string | null;
  private readonly fetchFn: FetchLike;
  private tileAccess: TileAccess | null = null;

  /**
   * @param baseUrl origin (and optional prefix) of the server, '' for same-origin.
   * @param token the API key, or null before login.
   * @param fetchFn the fetch implementation (injected in tests).
   */
  constructor(baseUrl: string, token: string | null, fetchFn: FetchLike = (i, o) => fetch(i, o)) {
    this.baseUrl = baseUrl.replace(/\/+$/, '');
    this.token = token;
    this.fetchFn = fetchFn;
  }

  setToken(token: string | null): void {
    this.token = token;
  }

  /** The signed tile URLs of the map shown (tileAccess.ts): its tiles are fetched with them; null: with the key. */
  setTileAccess(access: TileAccess | null): void {
    this.tileAccess = access;
  }

  /** A token for the map's tile URLs (`POST /api/maps/{id}/tile-token`); ApiError 404 `tile_urls_off` when the
   * server does not sign tile URLs. */
  tileToken(mapId: string, ttlS?: number): Promise<TileToken> {
    const body = ttlS === undefined ? '{}' : JSON.stringify({ ttl_s: ttlS });
    return this.request<TileToken>('POST', `/api/maps/${encodeURIComponent(mapId)}/tile-token`, body, 'application/json');
  }

  /** The headers a request for protected resources (API and tiles) needs. */
  authHeaders(): Record<string, string> {
    return this.token ? { Authorization: `Bearer ${this.token}` } : {};
  }

  /** Absolute URL of a server path such as `/tiles/{id}/tileset.json`. */
  resolve(path: string): string {
    if (/^[a-z]+:\/\//i.test(path)) return path;
    return `${this.baseUrl}${path.startsWith('/') ? '' : '/'}${path}`;
  }

  /** True when `url` (a path, or an absolute URL) is on the API's origin, where the key may be sent. */
  isApiOrigin(url: string): boolean {
    if (!/^[a-z][a-z0-9+.-]*:/i.test(url)) return !url.startsWith('//');
    let target: URL;
    try {
      target = new URL(url);
    } catch {
      return false;
    }
    const base = /^[a-z]+:\/\//i.test(this.baseUrl) ? this.baseUrl : (globalThis as { location?: { origin?: string } }).location?.origin;
    if (!base) return false;
    try {
      return new URL(base).origin === target.origin;
    } catch {
      return false;
    }
  }

  health(): Promise<Health> {
    return this.request<Health>('GET', '/api/health');
  }

  me(): Promise<Identity> {
    return this.request<Identity>('GET', '/api/me');
  }

  async listMaps(): Promise<MapPublic[]> {
    const body = await this.request<MapsPublic>('GET', '/api/maps');
    return body.maps;
  }

  getMap(mapId: string): Promise<MapPublic> {
    return this.request<MapPublic>('GET', `/api/maps/${encodeURIComponent(mapId)}`);
  }

  /** The map's planar features (`GET /api/maps/{id}/planes`): normal, offset, inliers, area, outline. */
  async getPlanes(mapId: string): Promise<PlanePublic[]> {
    const body = await this.request<PlanesPublic>('GET', `/api/maps/${encodeURIComponent(mapId)}/planes`);
    return body.planes;
  }

  /** The map's navigation cells (`GET /api/maps/{id}/cells`), or those meeting `bbox` (min, max). */
  async getCells(mapId: string, bbox?: { min: readonly number[]; max: readonly number[] }): Promise<CellPublic[]> {
    const q = bbox ? `?bbox=${encodeURIComponent([...bbox.min, ...bbox.max].join(','))}` : '';
    const body = await this.request<CellsPublic>('GET', `/api/maps/${encodeURIComponent(mapId)}/cells${q}`);
    return body.cells;
  }

  /** The cell holding a map-local point; ApiError 404 `no_cell` when none does. */
  async locateCell(mapId: string, p: readonly [number, number, number]): Promise<number> {
    const q = `x=${encodeURIComponent(p[0])}&y=${encodeURIComponent(p[1])}&z=${encodeURIComponent(p[2])}`;
    const body = await this.request<CellLocated>('GET', `/api/maps/${encodeURIComponent(mapId)}/cells/locate?${q}`);
    return body.cell_id;
  }

  /** Per feature visible from the cell: its LOD and L(φ,d) maximum, with the thresholds used. */
  getCellLod(mapId: string, cellId: number): Promise<CellLod> {
    return this.request<CellLod>('GET', `/api/maps/${encodeURIComponent(mapId)}/cells/${encodeURIComponent(cellId)}/lod`);
  }

  /** The cell's PVS: per fine triangle its feature, face index in that feature's fine mesh, and L maximum. */
  getCellPvs(mapId: string, cellId: number): Promise<CellPvs> {
    return this.request<CellPvs>('GET', `/api/maps/${encodeURIComponent(mapId)}/cells/${encodeURIComponent(cellId)}/pvs`);
  }

  /** What changed between two versions of the map (`GET /api/maps/{id}/changes?from=&to=`). */
  getChanges(mapId: string, from: number, to: number): Promise<ChangeReport> {
    return this.request<ChangeReport>('GET', `/api/maps/${encodeURIComponent(mapId)}/changes?from=${encodeURIComponent(from)}&to=${encodeURIComponent(to)}`);
  }

  /** The changed features' footprints between two versions (`GET /api/maps/{id}/changes.geojson?from=&to=`). */
  getChangesGeojson(mapId: string, from: number, to: number): Promise<ChangeFeatureCollection> {
    return this.request<ChangeFeatureCollection>('GET', `/api/maps/${encodeURIComponent(mapId)}/changes.geojson?from=${encodeURIComponent(from)}&to=${encodeURIComponent(to)}`);
  }

  /** A simulated flight over the map localised by planes, ICP and GPS (`POST /api/maps/{id}/localize/replay`). */
  localizeReplay(mapId: string, body: ReplayRequest): Promise<LocalizeReplay> {
    return this.request<LocalizeReplay>('POST', `/api/maps/${encodeURIComponent(mapId)}/localize/replay`, JSON.stringify(body), 'application/json');
  }

  /** What flying a path costs in cell content (`POST /api/maps/{id}/stream-plan`). */
  streamPlan(mapId: string, body: StreamPlanRequest): Promise<StreamPlan> {
    return this.request<StreamPlan>('POST', `/api/maps/${encodeURIComponent(mapId)}/stream-plan`, JSON.stringify(body), 'application/json');
  }

  /** The best route by an objective between a start and a goal on the cell graph (`POST /api/maps/{id}/routes`). */
  planRoute(mapId: string, body: RouteRequest): Promise<Route> {
    return this.request<Route>('POST', `/api/maps/${encodeURIComponent(mapId)}/routes`, JSON.stringify(body), 'application/json');
  }

  /** The cells from which a map-local point (or, with a number, a cell) is potentially visible (`GET /api/maps/{id}/visibility`). */
  visibility(mapId: string, target: readonly [number, number, number] | number): Promise<VisibilityPublic> {
    const q =
      typeof target === 'number'
        ? `cell=${encodeURIComponent(target)}`
        : `x=${encodeURIComponent(target[0])}&y=${encodeURIComponent(target[1])}&z=${encodeURIComponent(target[2])}`;
    return this.request<VisibilityPublic>('GET', `/api/maps/${encodeURIComponent(mapId)}/visibility?${q}`);
  }

  /**
   * GET a tile (a cell, delta or upgrade GLB) with the key, or with `json` POST it to a route that
   * answers a GLB (the missing route), bypassing the browser's cache so every call is a real
   * transfer; throws ApiError on a non-2xx answer.
   */
  async fetchTile(path: string, signal?: AbortSignal, json?: unknown): Promise<Download> {
    // a tile of the map whose token the viewer holds: its signed URL, without the key
    const signed = json === undefined && this.tileAccess?.covers(path) && this.tileAccess.current !== null;
    const url = this.resolve(signed && this.tileAccess ? this.tileAccess.url(path) : path);
    const init: RequestInit =
      json === undefined
        ? { method: 'GET', headers: signed ? {} : this.authHeaders(), cache: 'no-store', signal }
        : { method: 'POST', headers: { 'Content-Type': 'application/json', ...this.authHeaders() }, body: JSON.stringify(json), cache: 'no-store', signal };
    const res = await this.fetchOk(url, init, signal);
    const data = await res.arrayBuffer();
    const size = transferSize(res.headers, data.byteLength, encodedBodySize(url));
    return { data, encoding: size.encoding, transferBytes: size.bytes };
  }

  async deleteMap(mapId: string): Promise<void> {
    await this.request<null>('DELETE', `/api/maps/${encodeURIComponent(mapId)}`);
  }

  /** Queue a failed job again from its start (admin); answers the job, now queued. */
  retryJob(jobId: string): Promise<JobPublic> {
    return this.request<JobPublic>('POST', `/api/jobs/${encodeURIComponent(jobId)}/retry`);
  }

  getJob(jobId: string): Promise<JobPublic> {
    return this.request<JobPublic>('GET', `/api/jobs/${encodeURIComponent(jobId)}`);
  }

  /** Plan and store a data-ferrying tour (`POST /api/tours`). */
  planTour(body: TourCreate): Promise<TourPublic> {
    return this.request<TourPublic>('POST', '/api/tours', JSON.stringify(body), 'application/json');
  }

  /** Fly a stored tour through the link model and the ARQ protocol (`POST /api/tours/{id}/simulate`). */
  simulateTour(tourId: string, body: TourSimulateRequest): Promise<TourSimulation> {
    return this.request<TourSimulation>('POST', `/api/tours/${encodeURIComponent(tourId)}/simulate`, JSON.stringify(body), 'application/json');
  }

  async listSensors(): Promise<SensorPublic[]> {
    const body = await this.request<SensorsPublic>('GET', '/api/sensors');
    return body.sensors;
  }

  /** One page of `GET /api/events` with the filters; pass the previous page's `next_cursor` for the next. */
  listEvents(
    filters: EventFilters,
    page: { limit: number; order: EventOrder; cursor?: string | null },
  ): Promise<{ events: OpsEvent[]; next_cursor: string | null }> {
    return this.request('GET', `/api/events${eventsQuery(filters, page)}`);
  }

  /** An audio clip's metadata, with the `audio_url` it is served at. */
  getClip(clipId: string): Promise<ClipPublic> {
    return this.request<ClipPublic>('GET', `/api/clips/${encodeURIComponent(clipId)}`);
  }

  /** GET a protected binary resource (an audio clip) with the key; throws ApiError on a non-2xx answer. */
  async fetchBlob(url: string, signal?: AbortSignal): Promise<Blob> {
    // The key goes only to the API's own origin, never to another host a URL may name.
    const headers = this.isApiOrigin(url) ? this.authHeaders() : {};
    const res = await this.fetchOk(this.resolve(url), { method: 'GET', headers, signal }, signal);
    return res.blob();
  }

  /** fetch `url`; an unreachable server is ApiError 0 `network_error` (unless `signal` aborted it),
   * a non-2xx answer the ApiError its body names. */
  private async fetchOk(url: string, init: RequestInit, signal?: AbortSignal): Promise<Response> {
    let res: Response;
    try {
      res = await this.fetchFn(url, init);
    } catch (err) {
      if (signal?.aborted) throw err;
      throw new ApiError(0, {
        code: 'network_error',
        message: `Could not reach the server (${err instanceof Error ? err.message : String(err)}); check that it is running.`,
        details: null,
      });
    }
    if (!res.ok) {
      const text = await res.text().catch(() => '');
      let parsed: unknown = text;
      try {
        parsed = JSON.parse(text);
      } catch {
        parsed = text;
      }
      throw errorFromBody(res.status, res.statusText, parsed);
    }
    return res;
  }

  /**
   * Upload a point cloud; the server answers 202 and builds the map in the background.
   * With `onProgress` (and XMLHttpRequest available) reports the fraction of bytes sent.
   */
  uploadMap(req: UploadRequest, onProgress?: (fraction: number) => void): Promise<MapCreated> {
    const form = new FormData();
    form.append('file', req.file, req.fileName);
    form.append('name', req.name);
    if (req.units) form.append('units', req.units);
    if (onProgress && typeof XMLHttpRequest !== 'undefined') return this.xhrUpload(form, onProgress);
    return this.request<MapCreated>('POST', '/api/maps', form);
  }

  private xhrUpload(form: FormData, onProgress: (fraction: number) => void): Promise<MapCreated> {
    return new Promise((resolve, reject) => {
      const xhr = new XMLHttpRequest();
      xhr.open('POST', this.resolve('/api/maps'));
      xhr.setRequestHeader('Accept', 'application/json');
      for (const [k, v] of Object.entries(this.authHeaders())) xhr.setRequestHeader(k, v);
      xhr.upload.onprogress = (ev) => {
        if (ev.lengthComputable && ev.total > 0) onProgress(ev.loaded / ev.total);
      };
      xhr.onerror = () =>
        reject(
          new ApiError(0, {
            code: 'network_error',
            message: 'The upload did not reach the server; check that it is running.',
            details: null,
          }),
        );
      xhr.onload = () => {
        let parsed: unknown = xhr.responseText;
        try {
          parsed = JSON.parse(xhr.responseText);
        } catch {
          // keep the text for the error message
        }
        if (xhr.status >= 200 && xhr.status < 300 && parsed && typeof parsed === 'object') {
          resolve(parsed as MapCreated);
        } else {
          reject(errorFromBody(xhr.status, xhr.statusText, parsed));
        }
      };
      xhr.send(form);
    });
  }

  private async request<T>(method: string, path: string, body?: BodyInit, contentType?: string): Promise<T> {
    let res: Response;
    try {
      res = await this.fetchFn(this.resolve(path), {
        method,
        headers: { Accept: 'application/json', ...(contentType ? { 'Content-Type': contentType } : {}), ...this.authHeaders() },
        body,
      });
    } catch (err) {
      throw new ApiError(0, {
        code: 'network_error',
        message: `Could not reach the server (${err instanceof Error ? err.message : String(err)}); check that it is running.`,
        details: null,
      });
    }
    if (res.status === 204) return null as T;
    const text = await res.text();
    let parsed: unknown = text;
    if (text.length > 0) {
      try {
        parsed = JSON.parse(text);
      } catch {
        parsed = text;
      }
    }
    if (!res.ok) throw errorFromBody(res.status, res.statusText, parsed);
    if (typeof parsed === 'string' && parsed.length > 0) {
      throw new ApiError(res.status, {
        code: 'bad_response',
        message: `Expected JSON from ${method} ${path} but got: ${parsed.slice(0, 120)}`,
        details: null,
      });
    }
    return parsed as T;
  }
}

/** The last Resource Timing entry's encoded body size for a URL (null outside a browser or without one). */
function encodedBodySize(url: string): number | null {
  const perf = (globalThis as { performance?: Performance }).performance;
  if (!perf || typeof perf.getEntriesByName !== 'function') return null;
  const abs = (globalThis as { location?: Location }).location ? new URL(url, (globalThis as { location: Location }).location.href).href : url;
  const entries = perf.getEntriesByName(abs, 'resource') as PerformanceResourceTiming[];
  const last = entries[entries.length - 1];
  return last && last.encodedBodySize > 0 ? last.encodedBodySize : null;
}
