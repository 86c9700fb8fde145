/**
 * What the ops overlay draws over a map, computed from the dashboard's data: sensor pins, event
 * markers and the radiation heat texture. Pure functions; the three.js layer only draws them.
 */
import { classColor } from './classColors.js';
import { coveredTexels, heatGrid, heatTexels, logRange } from './heat.js';
import type { OpsEvent } from './opsEvents.js';
import { geoPosition, localPosition, sensorHealth, sensorLocalPosition, wgs84ToEcef, type SensorHealth } from './sensorStatus.js';
import { BGEIGIE_CPM_PER_USV_H, type Bounds, type SensorKind, type SensorPublic, type Vec3 } from './types.js';

/** Cells along the longer side of the heat grid. */
export const HEAT_CELLS = 160;

/** ECEF → map-local, available when the map is georeferenced. */
export type EcefToLocal = (ecef: Vec3) => Vec3 | null;

export interface SensorPin {
  id: string;
  kind: SensorKind;
  position: Vec3;
  health: SensorHealth;
}

export interface EventPin {
  id: string;
  position: Vec3;
  color: string;
}

export interface HeatLayerData {
  rgba: Uint8Array;
  width: number;
  height: number;
  x0: number;
  y0: number;
  cell: number;
  /** Log colour range, CPM. */
  lo: number;
  hi: number;
  readings: number;
  covered: number;
  cpmPerUsvH: number;
}

/** A map-local position for an {x, y, z} on this map, or a WGS 84 one on a georeferenced map. */
function place(position: unknown, positionMapId: string | null, mapId: string, ecefToLocal: EcefToLocal | null): Vec3 | null {
  const local = localPosition(position, positionMapId, mapId);
  if (local) return local;
  const geo = geoPosition(position);
  if (geo && ecefToLocal) return ecefToLocal(wgs84ToEcef(geo[0], geo[1], geo[2]));
  return null;
}

export function sensorPins(
  sensors: readonly SensorPublic[],
  mapId: string,
  nowMs: number,
  staleMinutes: number,
  ecefToLocal: EcefToLocal | null,
): SensorPin[] {
  const out: SensorPin[] = [];
  for (const s of sensors) {
    const p = sensorLocalPosition(s, mapId) ?? (s.frame === 'wgs84' ? place(s.position, null, mapId, ecefToLocal) : null);
    if (p) out.push({ id: s.id, kind: s.kind, position: p, health: sensorHealth(s, nowMs, staleMinutes) });
  }
  return out;
}

/**
 * Markers of the acoustic events (newest first, as given) that have a place on the map, their
 * classes with counts (most frequent first) and how many matching events have no place here.
 */
export function eventPins(
  events: readonly OpsEvent[],
  mapId: string,
  ecefToLocal: EcefToLocal | null,
): { pins: EventPin[]; unplaced: number; classes: { label: string | null; count: number }[] } {
  const pins: EventPin[] = [];
  const counts = new Map<string | null, number>();
  let unplaced = 0;
  for (const e of events) {
    if (e.type !== 'acoustic_event') continue;
    const p = place(e.position, e.map_id, mapId, ecefToLocal);
    if (!p) {
      unplaced += 1;
      continue;
    }
    pins.push({ id: e.id, position: p, color: classColor(e.label) });
    counts.set(e.label, (counts.get(e.label) ?? 0) + 1);
  }
  const classes = [...counts.entries()]
    .map(([label, count]) => ({ label, count }))
    .sort((a, b) => b.count - a.count || String(a.label).localeCompare(String(b.label)));
  return { pins, unplaced, classes };
}

/**
 * The heat texture of the radiation readings placed on the map, over the map's x-y bounds (the
 * 3D layer drapes it 1 m above the terrain); null when no reading is on the map.
 */
export function heatLayer(
  readings: readonly OpsEvent[],
  sensors: readonly SensorPublic[],
  mapId: string,
  bounds: Bounds,
  ecefToLocal: EcefToLocal | null,
): HeatLayerData | null {
  const xs: number[] = [];
  const ys: number[] = [];
  const vs: number[] = [];
  const factors = new Map<number, number>();
  const factorOf = new Map(sensors.map((s) => [s.id, s.cpm_per_usv_h]));
  for (const e of readings) {
    if (e.type !== 'radiation' || e.cpm === null || !Number.isFinite(e.cpm)) continue;
    const p = place(e.position, e.map_id, mapId, ecefToLocal);
    if (!p) continue;
    xs.push(p[0]);
    ys.push(p[1]);
    vs.push(e.cpm);
    const f = factorOf.get(e.sensor_id) ?? (e.usv_h && e.usv_h > 0 ? e.cpm / e.usv_h : BGEIGIE_CPM_PER_USV_H);
    factors.set(f, (factors.get(f) ?? 0) + 1);
  }
  if (xs.length === 0) return null;
  const range = logRange(vs) ?? [1, 10];
  const [lo, hi] = range;
  const extent = { minX: bounds.min[0], minY: bounds.min[1], maxX: bounds.max[0], maxY: bounds.max[1] };
  const grid = heatGrid(xs, ys, vs, extent, HEAT_CELLS);
  const rgba = heatTexels(grid, lo, hi);
  let cpmPerUsvH = BGEIGIE_CPM_PER_USV_H;
  let best = -1;
  for (const [f, n] of factors) {
    if (n > best) {
      best = n;
      cpmPerUsvH = f;
    }
  }
  return {
    rgba,
    width: grid.width,
    height: grid.height,
    x0: grid.x0,
    y0: grid.y0,
    cell: grid.cell,
    lo,
    hi,
    readings: xs.length,
    covered: coveredTexels(rgba),
    cpmPerUsvH,
  };
}
