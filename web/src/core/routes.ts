/**
 * Routes on the cell graph, in the viewer (no three.js, no DOM): the endpoints a planner picks
 * (a clicked point lifted into the vehicle's band, a cell, a point or an event to see), the body of
 * `POST /api/maps/{id}/routes`, the comparison of the objectives' routes, and the colours of the
 * cells `GET /api/maps/{id}/visibility` answers.
 *
 * Points are map-local metres, z up.
 */
import { pvsRamp, rgbHex } from './pvs.js';
import type { CellKind, Route, RouteObjective, RouteRequest, SeenCell, Vec3 } from './types.js';

type RouteStart = RouteRequest['start'];
type RouteGoal = RouteRequest['goal'];

/** The objectives, in the order the comparison lists them (schemas `RouteObjective`). */
export const ROUTE_OBJECTIVES: readonly RouteObjective[] = Object.freeze(['shortest', 'least_data', 'localizable', 'safest'] as RouteObjective[]);
export const VEHICLE_BANDS: readonly CellKind[] = Object.freeze(['ground', 'aerial'] as CellKind[]);

/** What each objective minimises, for the objective select. */
export const OBJECTIVE_LABELS: Readonly<Record<RouteObjective, string>> = Object.freeze({
  shortest: 'shortest (length)',
  least_data: 'least data (bytes streamed)',
  localizable: 'localizable (planes that fix a position)',
  safest: 'safest (clearance from surfaces)',
});

/** A distinct colour per objective (sRGB 0xRRGGBB): its polyline, its cells and its table row. */
export const OBJECTIVE_COLORS: Readonly<Record<RouteObjective, number>> = Object.freeze({
  shortest: 0xff4fd8,
  least_data: 0x3fd0ff,
  localizable: 0x7dff5a,
  safest: 0xffa630,
});

/** Height above the clicked surface a start or goal point is lifted to, per band, m. */
export const DEFAULT_LIFT_M: Readonly<Record<CellKind, number>> = Object.freeze({ ground: 1.5, aerial: 8 });
export const DEFAULT_ROUTE_SPEED_MPS = 5;

export function isRouteObjective(v: unknown): v is RouteObjective {
  return typeof v === 'string' && (ROUTE_OBJECTIVES as readonly string[]).includes(v);
}

export function isVehicleBand(v: unknown): v is CellKind {
  return v === 'ground' || v === 'aerial';
}

export function cssHex(color: number): string {
  return `#${color.toString(16).padStart(6, '0')}`;
}

/** An endpoint as the planner chose it: a point, a cell, and for the goal a point or an event to see. */
export type RoutePick =
  | { kind: 'point'; point: Vec3; surface: Vec3 }
  | { kind: 'cell'; cell: number }
  | { kind: 'see'; point: Vec3 }
  | { kind: 'see_event'; eventId: string; label: string | null };

/** A clicked surface point lifted `liftM` straight up: where a start or goal point flies. */
export function liftedPick(surface: readonly number[], liftM: number): RoutePick {
  if (!Number.isFinite(liftM) || liftM < 0) throw new RangeError(`the height above the surface must be a number of metres ≥ 0, got ${liftM}`);
  const s: Vec3 = [surface[0], surface[1], surface[2]];
  return { kind: 'point', point: [s[0], s[1], s[2] + liftM], surface: s };
}

function xyz(p: readonly number[]): { x: number; y: number; z: number } {
  return { x: p[0], y: p[1], z: p[2] };
}

/** The start of the routes body; a start cannot be something to see. */
export function startBody(pick: RoutePick): RouteStart {
  if (pick.kind === 'point') return xyz(pick.point);
  if (pick.kind === 'cell') return { cell: pick.cell };
  throw new RangeError('the start must be a point or a cell, not something to see');
}

export function goalBody(pick: RoutePick): RouteGoal {
  switch (pick.kind) {
    case 'point':
      return xyz(pick.point);
    case 'cell':
      return { cell: pick.cell };
    case 'see':
      return { see: xyz(pick.point) };
    case 'see_event':
      return { see_event: pick.eventId };
  }
}

export interface VehicleInput {
  band: CellKind;
  speedMps: number;
  clearanceM: number;
}

/** The body of `POST /api/maps/{id}/routes`; a bad speed or clearance throws a RangeError naming it. */
export function routeRequest(start: RoutePick, goal: RoutePick, vehicle: VehicleInput, objective: RouteObjective): RouteRequest {
  if (!(Number.isFinite(vehicle.speedMps) && vehicle.speedMps > 0)) throw new RangeError(`the speed must be a number of m/s above 0, got ${vehicle.speedMps}`);
  if (!(Number.isFinite(vehicle.clearanceM) && vehicle.clearanceM >= 0)) throw new RangeError(`the clearance must be a number of metres ≥ 0, got ${vehicle.clearanceM}`);
  if (!isRouteObjective(objective)) throw new RangeError(`unknown objective ${String(objective)}`);
  return {
    start: startBody(start),
    goal: goalBody(goal),
    vehicle: { band: vehicle.band, speed_mps: vehicle.speedMps, clearance_m: vehicle.clearanceM },
    objective,
  };
}

/** One line of a pick, for the panel. */
export function describePick(pick: RoutePick | null): string {
  if (!pick) return 'not set';
  const f = (v: number) => v.toFixed(1);
  switch (pick.kind) {
    case 'point':
      return `(${f(pick.point[0])}, ${f(pick.point[1])}, ${f(pick.point[2])}) m, ${(pick.point[2] - pick.surface[2]).toFixed(1)} m above the surface`;
    case 'cell':
      return `cell ${pick.cell}`;
    case 'see':
      return `a cell that sees (${f(pick.point[0])}, ${f(pick.point[1])}, ${f(pick.point[2])}) m`;
    case 'see_event':
      return `a cell that sees event ${pick.eventId}${pick.label ? ` (${pick.label})` : ''}`;
  }
}

/** The figures compared side by side, each with the direction that is better. */
export const COMPARE_COLUMNS = Object.freeze([
  { key: 'length_m', label: 'Length', better: 'low' },
  { key: 'duration_s', label: 'Duration', better: 'low' },
  { key: 'bytes', label: 'Bytes', better: 'low' },
  { key: 'worst_lambda_min', label: 'Worst λmin', better: 'high' },
  { key: 'least_clearance_m', label: 'Least clearance', better: 'high' },
] as const);
export type CompareKey = (typeof COMPARE_COLUMNS)[number]['key'];

export interface CompareRow {
  objective: RouteObjective;
  /** the figure, or null when the route does not have it (e.g. no stream plan) */
  values: Record<CompareKey, number | null>;
  /** the figures in which this route is the best of the rows compared (ties: every tied row) */
  best: CompareKey[];
  cells: number;
}

/** The figures of a route that the comparison shows. */
export function routeFigures(route: Route): Record<CompareKey, number | null> {
  const f = route.figures;
  return {
    length_m: f.length_m,
    duration_s: f.duration_s,
    bytes: f.bytes,
    worst_lambda_min: f.worst_lambda_min,
    least_clearance_m: f.least_clearance_m ?? null,
  };
}

/** The comparison table: a row per route in objective order, with the best of each column marked. */
export function compareRows(routes: readonly Route[]): CompareRow[] {
  const sorted = [...routes].sort((a, b) => ROUTE_OBJECTIVES.indexOf(a.objective) - ROUTE_OBJECTIVES.indexOf(b.objective));
  const values = sorted.map(routeFigures);
  const bestOf = new Map<CompareKey, number>();
  for (const c of COMPARE_COLUMNS) {
    const vs = values.map((v) => v[c.key]).filter((v): v is number => v !== null && Number.isFinite(v));
    if (vs.length > 1) bestOf.set(c.key, c.better === 'low' ? Math.min(...vs) : Math.max(...vs));
  }
  return sorted.map((r, i) => ({
    objective: r.objective,
    values: values[i],
    best: COMPARE_COLUMNS.filter((c) => bestOf.has(c.key) && values[i][c.key] === bestOf.get(c.key)).map((c) => c.key),
    cells: r.cells.length,
  }));
}

/** How a compared figure reads in the table. */
export function formatFigure(key: CompareKey, v: number | null): string {
  if (v === null || !Number.isFinite(v)) return '–';
  switch (key) {
    case 'length_m':
    case 'least_clearance_m':
      return `${v.toFixed(2)} m`;
    case 'duration_s':
      return `${v.toFixed(1)} s`;
    case 'bytes':
      return v >= 1e6 ? `${(v / 1e6).toFixed(2)} MB` : v >= 1e3 ? `${(v / 1e3).toFixed(1)} kB` : `${v} B`;
    case 'worst_lambda_min':
      return v.toFixed(3);
  }
}

/** Per cell that sees the point: its colour by the L(φ,d) it sees it at (the PVS heat ramp over the answer's range). */
export function visibilityColors(cells: readonly SeenCell[]): { colors: Map<number, number>; range: [number, number] } {
  const colors = new Map<number, number>();
  if (!cells.length) return { colors, range: [0, 0] };
  let lo = Infinity;
  let hi = -Infinity;
  for (const c of cells) {
    lo = Math.min(lo, c.l_value);
    hi = Math.max(hi, c.l_value);
  }
  for (const c of cells) colors.set(c.cell, rgbHex(pvsRamp(hi > lo ? (c.l_value - lo) / (hi - lo) : 1)));
  return { colors, range: [lo, hi] };
}
