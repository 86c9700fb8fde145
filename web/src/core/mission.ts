/**
 * Mission planning in the viewer (no three.js, no DOM): the flight path built from clicked surface
 * points, positions along it by arc length, and the download schedule of a stream plan
 * (`POST /api/maps/{id}/stream-plan`): the first cell's GLB before take-off, then at each
 * transition's `t_s` the delta GLB `from → to` (or the whole cell GLB of `to` when the plan says
 * `kind: "cell"`).
 *
 * Points are map-local metres, z up.
 */
import { STREAM_LODS, type StreamDeltas, type StreamLod, type StreamPlan, type Vec3 } from './types.js';

/**
 * How the path's altitude follows the clicked points. `ground`: each point flies `height_m` above
 * the surface clicked there (a street flight); `aerial`: the whole path flies at one altitude,
 * `height_m` above the highest point clicked (a flight over the roofs).
 */
export type AltitudeMode = 'ground' | 'aerial';
export const ALTITUDE_MODES: readonly AltitudeMode[] = Object.freeze(['ground', 'aerial'] as AltitudeMode[]);
/** The default height above the surface per altitude mode, m. */
export const DEFAULT_HEIGHT_M: Readonly<Record<AltitudeMode, number>> = Object.freeze({ ground: 1.5, aerial: 6 });

/** Shapes made from the clicked points: as clicked, closed back to the first point, or flown out and back. */
export type PathPreset = 'clicked' | 'loop' | 'out-and-back';
export const PATH_PRESETS: readonly PathPreset[] = Object.freeze(['clicked', 'loop', 'out-and-back'] as PathPreset[]);

/** The LOD strategies the stream-plan route takes (schemas/stream.py `StreamLod`; generated). */
export { STREAM_LODS };
/**
 * The delta strategies (schemas/stream.py `StreamDeltas`): `exact` deltas (what the entered cell
 * needs that the cell left does not hold), `upgrade` deltas (a finer level held is kept), or
 * `cached` (the client keeps everything it received and asks for what it does not cover yet).
 */
export const STREAM_DELTAS: readonly StreamDeltas[] = Object.freeze(['exact', 'upgrade', 'cached', 'planned'] as StreamDeltas[]);
export const DEFAULT_SPEED_MPS = 20;
/** Time scales offered for watching a fly-through faster than real time. */
export const TIME_SCALES: readonly number[] = Object.freeze([1, 2, 5, 10, 25, 50]);

export function isAltitudeMode(v: unknown): v is AltitudeMode {
  return v === 'ground' || v === 'aerial';
}

export function isPathPreset(v: unknown): v is PathPreset {
  return v === 'clicked' || v === 'loop' || v === 'out-and-back';
}

export function isStreamLod(v: unknown): v is StreamLod {
  return typeof v === 'string' && (STREAM_LODS as readonly string[]).includes(v);
}

export function isStreamDeltas(v: unknown): v is StreamDeltas {
  return typeof v === 'string' && (STREAM_DELTAS as readonly string[]).includes(v);
}

/**
 * The flight path through clicked surface points (the vertices of the polyline), lifted by
 * `heightM` as the altitude mode says, then shaped by the preset. Consecutive duplicates are dropped
 * (a double click adds no zero-length leg).
 */
export function missionPath(clicks: readonly Vec3[], mode: AltitudeMode, heightM: number, preset: PathPreset = 'clicked'): Vec3[] {
  if (!Number.isFinite(heightM)) throw new RangeError(`height must be a finite number of metres, got ${heightM}`);
  let top = -Infinity;
  for (const p of clicks) top = Math.max(top, p[2]);
  const lifted: Vec3[] = [];
  for (const p of clicks) {
    const q: Vec3 = [p[0], p[1], mode === 'aerial' ? top + heightM : p[2] + heightM];
    const last = lifted[lifted.length - 1];
    if (last && last[0] === q[0] && last[1] === q[1] && last[2] === q[2]) continue;
    lifted.push(q);
  }
  if (lifted.length < 2 || preset === 'clicked') return lifted;
  if (preset === 'loop') return lifted.length >= 3 ? [...lifted, lifted[0]] : lifted;
  return [...lifted, ...lifted.slice(0, -1).reverse()];
}

/** Cumulative arc length at each vertex (metres, starting at 0). */
export function arcLengths(path: readonly Vec3[]): number[] {
  const out = [0];
  for (let i = 1; i < path.length; i += 1) {
    const a = path[i - 1];
    const b = path[i];
    out.push(out[i - 1] + Math.hypot(b[0] - a[0], b[1] - a[1], b[2] - a[2]));
  }
  return out;
}

export function pathLength(path: readonly Vec3[]): number {
  const s = arcLengths(path);
  return s[s.length - 1] ?? 0;
}

/**
 * The point at arc length `s` along the path (clamped to its ends), with the unit direction of the
 * leg it lies on (the first leg of positive length at the start, the last at the end).
 * @param cum the path's arcLengths (pass it to avoid recomputing them every frame).
 */
export function pointAt(path: readonly Vec3[], s: number, cum: readonly number[] = arcLengths(path)): { point: Vec3; direction: Vec3; leg: number } {
  if (path.length === 0) throw new RangeError('an empty path has no points');
  if (path.length === 1) return { point: [...path[0]] as Vec3, direction: [1, 0, 0], leg: 0 };
  const total = cum[cum.length - 1];
  const t = Math.min(Math.max(Number.isFinite(s) ? s : 0, 0), total);
  // the leg [k, k+1] with cum[k] <= t <= cum[k+1] and positive length, by binary search
  let lo = 0;
  let hi = path.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (cum[mid] <= t) lo = mid;
    else hi = mid;
  }
  let k = lo;
  while (k < path.length - 2 && cum[k + 1] - cum[k] <= 0) k += 1;
  while (k > 0 && cum[k + 1] - cum[k] <= 0) k -= 1;
  const len = cum[k + 1] - cum[k];
  const a = path[k];
  const b = path[k + 1];
  const u = len > 0 ? Math.min(Math.max((t - cum[k]) / len, 0), 1) : 0;
  const d: Vec3 = len > 0 ? [(b[0] - a[0]) / len, (b[1] - a[1]) / len, (b[2] - a[2]) / len] : [1, 0, 0];
  return { point: [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2])], direction: d, leg: k };
}

/**
 * One step of the fly-through: a GLB it downloads before take-off (`t_s` 0) or on entering a cell, or
 * (`held`) a cell entered with its content already held, which downloads nothing.
 */
export interface FlightDownload {
  /** index in the schedule: 0 is the first cell, i ≥ 1 the plan's transition i - 1 */
  index: number;
  t_s: number;
  /** the cell entered (held after this download) and the one left (null before take-off) */
  cell: number;
  from: number | null;
  /**
   * cell: the whole cell GLB; delta: the delta GLB from → cell; upgrade: the upgrade GLB from → cell;
   * missing: the cell's items the client does not cover yet (POST with what it holds); held: no
   * download (a buffering plan's cell covered already)
   */
  kind: 'cell' | 'delta' | 'upgrade' | 'missing' | 'held';
  /** GET for the tile routes, POST for the missing route, null for held */
  method: 'GET' | 'POST' | null;
  /** bytes the plan counts for it (gzip, as served with Accept-Encoding: gzip) */
  plannedBytes: number;
  /** the route, relative to the server (null for held) */
  path: string | null;
  /** for the missing route with a lookahead: the cells ahead it covers too (sent as `ahead`) */
  ahead: number[];
  /** for a planned plan's missing route: the cells the path passes later (sent as `route`) */
  route: number[];
}

/** The tile route of a cell GLB. */
export function cellGlbPath(mapId: string, cell: number): string {
  return `/tiles/${encodeURIComponent(mapId)}/cells/${cell}.glb`;
}

/** The tile route of the delta GLB from one cell to its neighbour. */
export function deltaGlbPath(mapId: string, from: number, to: number): string {
  return `/tiles/${encodeURIComponent(mapId)}/cells/${from}/to/${to}.glb`;
}

/** The tile route of the upgrade GLB from one cell to its neighbour. */
export function upgradeGlbPath(mapId: string, from: number, to: number): string {
  return `/tiles/${encodeURIComponent(mapId)}/cells/${from}/upgrade/${to}.glb`;
}

/** The route answering a cell's items that a client holding a set does not cover (POST). */
export function missingPath(mapId: string, cell: number): string {
  return `/api/maps/${encodeURIComponent(mapId)}/cells/${cell}/missing`;
}

/**
 * Why a plan cannot be flown, or null when it can: the tile routes serve each cell's own levels,
 * so a plan with every feature forced to one level prices files no route serves.
 */
export function unflyableReason(plan: Pick<StreamPlan, 'lod'>): string | null {
  return plan.lod === 'auto'
    ? null
    : `the tile routes serve each cell's own levels (LOD auto); a plan forced to ${plan.lod} prices sets that no route serves: plan with LOD auto to fly it`;
}

/**
 * The steps a plan implies, in order: the first download, then one per transition; a `held`
 * transition (a buffering client entering a cell its buffer covers) is a step without a download.
 */
export function flightSchedule(
  mapId: string,
  plan: Pick<StreamPlan, 'cells' | 'initial_bytes' | 'transitions'> & Partial<Pick<StreamPlan, 'lookahead_s' | 'initial_ahead' | 'deltas'>>,
): FlightDownload[] {
  if (plan.cells.length === 0) throw new RangeError('the plan crosses no cell');
  const first = plan.cells[0];
  // a planned client names the rest of its path, so each item comes once at its finest level
  const planned = plan.deltas === 'planned';
  const later = (visit: number): number[] => (planned ? plan.cells.slice(visit + 1) : []);
  // with a lookahead (or planned) the first download is the missing route too: nothing held
  const out: FlightDownload[] = [
    (plan.lookahead_s ?? 0) > 0 || planned
      ? { index: 0, t_s: 0, cell: first, from: null, kind: 'missing', method: 'POST', plannedBytes: plan.initial_bytes, path: missingPath(mapId, first), ahead: [...(plan.initial_ahead ?? [])], route: later(0) }
      : { index: 0, t_s: 0, cell: first, from: null, kind: 'cell', method: 'GET', plannedBytes: plan.initial_bytes, path: cellGlbPath(mapId, first), ahead: [], route: [] },
  ];
  plan.transitions.forEach((t, i) => {
    const kind: string = t.kind;
    const missing = kind === 'missing';
    const base = { index: i + 1, t_s: t.t_s, cell: t.to, from: t.from, plannedBytes: t.bytes, ahead: missing ? [...(t.ahead ?? [])] : [], route: missing ? later(i + 1) : [] };
    if (kind === 'delta') out.push({ ...base, kind, method: 'GET', path: deltaGlbPath(mapId, t.from, t.to) });
    else if (kind === 'upgrade') out.push({ ...base, kind, method: 'GET', path: upgradeGlbPath(mapId, t.from, t.to) });
    else if (kind === 'cell') out.push({ ...base, kind, method: 'GET', path: cellGlbPath(mapId, t.to) });
    else if (kind === 'missing') out.push({ ...base, kind, method: 'POST', path: missingPath(mapId, t.to) });
    else if (kind === 'held') out.push({ ...base, kind, method: null, path: null, plannedBytes: 0, ahead: [], route: [] });
    else throw new RangeError(`transition ${i} is of an unknown kind ${JSON.stringify(kind)}`);
  });
  return out;
}

/** The cell the path is in at flight time `t` (s): the last transition's `to` entered by then, else the first cell. */
export function cellAt(plan: Pick<StreamPlan, 'cells' | 'transitions'>, t: number): number {
  let cell = plan.cells[0];
  for (const tr of plan.transitions) {
    if (tr.t_s > t) break;
    cell = tr.to;
  }
  return cell;
}

/**
 * How many downloads of the schedule are due by flight time `t` (s): the first always, then every
 * one whose `t_s` is at or before `t`.
 */
export function downloadsDue(schedule: readonly Pick<FlightDownload, 't_s'>[], t: number): number {
  let n = 0;
  while (n < schedule.length && (n === 0 || schedule[n].t_s <= t)) n += 1;
  return n;
}

/** Flight time (s) → wall-clock seconds at a time scale (and back). */
export function wallSeconds(flightS: number, timeScale: number): number {
  if (!(timeScale > 0)) throw new RangeError(`time scale must be positive, got ${timeScale}`);
  return flightS / timeScale;
}

/** The plan's totals as the panel shows them (bandwidth in kB/s, 1 kB = 1000 bytes). */
export function planTotals(plan: Pick<StreamPlan, 'initial_bytes' | 'total_bytes' | 'duration_s' | 'mean_bandwidth_bps' | 'cells' | 'transitions' | 'length_m' | 'outside_m'>): {
  initialBytes: number;
  totalBytes: number;
  durationS: number;
  meanKBps: number;
  cells: number;
  transitions: number;
  lengthM: number;
  outsideM: number;
} {
  return {
    initialBytes: plan.initial_bytes,
    totalBytes: plan.total_bytes,
    durationS: plan.duration_s,
    meanKBps: plan.mean_bandwidth_bps / 1000,
    cells: plan.cells.length,
    transitions: plan.transitions.length,
    lengthM: plan.length_m,
    outsideM: plan.outside_m,
  };
}
