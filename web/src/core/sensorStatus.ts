/** Sensor health for the status panel, and where sensors and events sit on a map. */
import { timeKeyUs } from './opsEvents.js';
import type { EventPublic, SensorPublic, Vec3 } from './types.js';

export const DEFAULT_STALE_MINUTES = 10;

/** `ok`: reported within the window; `stale`: not; `silent`: never reported. */
export type SensorHealth = 'ok' | 'stale' | 'silent';

/**
 * Whether a sensor reported recently. The test is on `last_report_time`, the time the sensor
 * itself gave its newest report: a ferry that brings hour-old reports does not make a sensor
 * that fell silent an hour ago look alive.
 *
 * @param nowMs the present, milliseconds since the epoch.
 * @param staleMinutes the window N: no report in N minutes is stale.
 */
export function sensorHealth(s: SensorPublic, nowMs: number, staleMinutes: number): SensorHealth {
  const t = s.status.last_report_time;
  if (t === null) return 'silent';
  const us = timeKeyUs(t);
  if (!Number.isFinite(us)) return 'silent';
  return nowMs - us / 1000 > staleMinutes * 60_000 ? 'stale' : 'ok';
}

/** A map-local position (`{x, y, z}` in `mapId`'s frame) as [x, y, z], else null. */
export function localPosition(position: unknown, positionMapId: string | null, mapId: string): Vec3 | null {
  if (positionMapId !== mapId || position === null || typeof position !== 'object') return null;
  const p = position as Record<string, unknown>;
  if (typeof p.x !== 'number' || typeof p.y !== 'number' || typeof p.z !== 'number') return null;
  if (![p.x, p.y, p.z].every(Number.isFinite)) return null;
  return [p.x, p.y, p.z];
}

/** A WGS 84 position as [lat, lon, alt] (degrees, metres), else null. */
export function geoPosition(position: unknown): [number, number, number] | null {
  if (position === null || typeof position !== 'object') return null;
  const p = position as Record<string, unknown>;
  if (typeof p.lat !== 'number' || typeof p.lon !== 'number' || typeof p.alt !== 'number') return null;
  return [p.lat, p.lon, p.alt];
}

/** A sensor's map-local position on `mapId`, or null when it is elsewhere (another map, WGS 84). */
export function sensorLocalPosition(s: SensorPublic, mapId: string): Vec3 | null {
  return s.frame === 'map_local' ? localPosition(s.position, s.map_id, mapId) : null;
}

/** An event's map-local position on `mapId` (the report's, or the sensor's the server filled in). */
export function eventLocalPosition(e: EventPublic, mapId: string): Vec3 | null {
  return localPosition(e.position, e.map_id, mapId);
}

/**
 * WGS 84 geodetic coordinates to ECEF (earth-centred, earth-fixed) metres: the frame a
 * georeferenced tileset's root transform maps the map-local frame into.
 */
export function wgs84ToEcef(latDeg: number, lonDeg: number, alt: number): Vec3 {
  const a = 6378137.0;
  const f = 1 / 298.257223563;
  const e2 = f * (2 - f);
  const lat = (latDeg * Math.PI) / 180;
  const lon = (lonDeg * Math.PI) / 180;
  const sinLat = Math.sin(lat);
  const n = a / Math.sqrt(1 - e2 * sinLat * sinLat);
  return [
    (n + alt) * Math.cos(lat) * Math.cos(lon),
    (n + alt) * Math.cos(lat) * Math.sin(lon),
    (n * (1 - e2) + alt) * sinLat,
  ];
}

/** Battery as the panel shows it: "3.70 V · 71 %", "71 %", "3.70 V" or "–". */
export function formatBattery(s: SensorPublic): string {
  const parts: string[] = [];
  if (s.status.battery_v !== null && Number.isFinite(s.status.battery_v)) parts.push(`${s.status.battery_v.toFixed(2)} V`);
  if (s.status.battery_pct !== null && Number.isFinite(s.status.battery_pct)) parts.push(`${Math.round(s.status.battery_pct)} %`);
  return parts.length > 0 ? parts.join(' · ') : '–';
}
