/**
 * Map versions in the viewer (docs/updates.md): the versions a map lists, the change report's legend,
 * and its GeoJSON footprints as map-local rings to draw in the before or the after view.
 */
import type { Change, ChangeFeatureCollection, ChangeReport, MapPublic } from './types.js';

export const CHANGE_ORDER: readonly Change[] = ['kept', 'moved', 'reshaped', 'removed', 'new'];

/** How each change is drawn and named; kept features are not drawn (the tiles show them). */
export const CHANGE_STYLES: Readonly<Record<Change, { color: number; label: string }>> = {
  kept: { color: 0x8c8c8c, label: 'kept (not drawn)' },
  moved: { color: 0xffb000, label: 'moved' },
  reshaped: { color: 0x3fa9ff, label: 'reshaped' },
  removed: { color: 0xff3b3b, label: 'removed' },
  new: { color: 0x3ddc84, label: 'new' },
};

export type ChangeView = 'before' | 'after';

/** The changes each view draws: before, what `from` held that changed; after, what `to` holds that changed. */
export const VIEW_CHANGES: Readonly<Record<ChangeView, readonly Change[]>> = {
  before: ['moved', 'reshaped', 'removed'],
  after: ['moved', 'reshaped', 'new'],
};

/** The versions of a map, oldest first (always at least its current one). */
export function versionNumbers(map: MapPublic): number[] {
  const listed = (map.versions ?? []).map((v) => v.version);
  const all = new Set([...listed, map.version ?? 1]);
  return [...all].sort((a, b) => a - b);
}

/** The version a chosen version is compared with: the one before it in the list (null for the first). */
export function previousVersion(versions: readonly number[], v: number): number | null {
  const i = versions.indexOf(v);
  return i > 0 ? versions[i - 1] : null;
}

export interface LegendRow {
  change: Change;
  label: string;
  color: number;
  count: number;
}

/** One legend row per change with the report's total. */
export function legendRows(report: ChangeReport): LegendRow[] {
  const totals = report.totals as unknown as Record<string, number>;
  return CHANGE_ORDER.map((change) => ({ change, ...CHANGE_STYLES[change], count: totals[change] ?? 0 }));
}

export interface FootprintRing {
  id: number;
  change: Change;
  /** closed ring (first point not repeated), map-local [x, y] */
  ring: [number, number][];
}

/**
 * The footprints of a change GeoJSON as map-local rings: `map_local` coordinates as they are, `wgs84`
 * ones through `fromLonLat` (null when the map cannot place them: they are left out). Features
 * without a geometry (no plane) are left out; the closing point of each ring is dropped.
 */
export function footprintRings(
  fc: ChangeFeatureCollection,
  fromLonLat: ((lon: number, lat: number) => [number, number] | null) | null,
): FootprintRing[] {
  const out: FootprintRing[] = [];
  for (const f of fc.features) {
    const ring = f.geometry?.coordinates[0];
    if (!ring || ring.length < 3) continue;
    const pts: [number, number][] = [];
    let ok = true;
    for (const c of ring) {
      const p: [number, number] | null = fc.frame === 'wgs84' ? (fromLonLat ? fromLonLat(c[0], c[1]) : null) : [c[0], c[1]];
      if (!p) {
        ok = false;
        break;
      }
      pts.push(p);
    }
    if (!ok) continue;
    const [a, b] = [pts[0], pts[pts.length - 1]];
    if (pts.length > 1 && a[0] === b[0] && a[1] === b[1]) pts.pop();
    if (pts.length >= 3) out.push({ id: f.properties.id, change: f.properties.change, ring: pts });
  }
  return out;
}

/** The rings one view draws. */
export function ringsFor(rings: readonly FootprintRing[], view: ChangeView): FootprintRing[] {
  const shown = VIEW_CHANGES[view];
  return rings.filter((r) => shown.includes(r.change));
}

/** The RMS residual of the report's registration, as text. */
export function residualText(report: ChangeReport): string {
  const r = report.registration?.residual_m;
  return r === null || r === undefined ? '–' : `${(r * 100).toFixed(1)} cm`;
}

/** The rotation (degrees) and translation (m) of a 4 x 4 row-major transform. */
export function transformSummary(t: readonly (readonly number[])[]): { rotationDeg: number; translationM: number } {
  const trace = t[0][0] + t[1][1] + t[2][2];
  const cos = Math.min(1, Math.max(-1, (trace - 1) / 2));
  return { rotationDeg: (Math.acos(cos) * 180) / Math.PI, translationM: Math.hypot(t[0][3], t[1][3], t[2][3]) };
}
