/** The globe page (globe.html): which maps it can show, its address, and the legend's text. */

import type { MapPublic } from './types.js';

/** The placement a georeferenced map's answer carries (CONTRACT: `crs` and `origin_wgs84`). */
export interface Georeferenced {
  crs: string;
  /** the CRS's name (e.g. `Amersfoort / RD New`), null when not known */
  crsName: string | null;
  /** lon (degrees), lat (degrees), ellipsoidal height (m) of the map-local origin */
  origin_wgs84: [number, number, number];
}

/** The map's CRS and WGS 84 origin when it is georeferenced, else null. */
export function georeferenceOf(map: MapPublic): Georeferenced | null {
  const o: readonly unknown[] | null | undefined = map.origin_wgs84;
  if (typeof map.crs !== 'string' || map.crs.length === 0) return null;
  if (!Array.isArray(o) || o.length !== 3 || !o.every((v) => typeof v === 'number' && Number.isFinite(v))) return null;
  const [lon, lat, h] = o as number[];
  return { crs: map.crs, crsName: typeof map.crs_name === 'string' && map.crs_name ? map.crs_name : null, origin_wgs84: [lon, lat, h] };
}

/** The globe page's address for a map (relative to the viewer's origin): ready and georeferenced maps only. */
export function globeHref(map: MapPublic): string | null {
  if (map.state !== 'ready' || !map.tileset_url || georeferenceOf(map) === null) return null;
  return `/globe.html?map=${encodeURIComponent(map.id)}`;
}

/** The map id of a globe page address (`?map=ID`), or null. */
export function globeMapId(href: string): string | null {
  const id = new URL(href, 'http://localhost').searchParams.get('map');
  return id && id.trim().length > 0 ? id.trim() : null;
}

/** A longitude / latitude pair in degrees as the legend writes it: `4.35839° E, 52.00112° N`. */
export function formatLonLat(lon: number, lat: number, digits = 5): string {
  const ew = lon < 0 ? 'W' : 'E';
  const ns = lat < 0 ? 'S' : 'N';
  return `${Math.abs(lon).toFixed(digits)}° ${ew}, ${Math.abs(lat).toFixed(digits)}° ${ns}`;
}

/** The legend's rows: [key, label, text]. */
export function legendRows(map: MapPublic, geo: Georeferenced): Array<[string, string, string]> {
  const [lon, lat, h] = geo.origin_wgs84;
  const rows: Array<[string, string, string]> = [['name', 'Map', map.name], ['crs', 'CRS', geo.crs]];
  if (geo.crsName) rows.push(['crs_name', 'CRS name', geo.crsName]);
  rows.push(['origin', 'Origin', formatLonLat(lon, lat)], ['height', 'Origin height', `${h.toFixed(2)} m (WGS 84 ellipsoid)`]);
  return rows;
}
