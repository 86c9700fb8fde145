import { formatCount } from './format.js';
import type { LodLevel, PlanePublic, Vec3 } from './types.js';

/** Planes by id, for looking up the descriptor of a clicked mesh. */
export function indexPlanes(planes: readonly PlanePublic[]): Map<number, PlanePublic> {
  const out = new Map<number, PlanePublic>();
  for (const p of planes) out.set(p.id, p);
  return out;
}

/** A plane's outline and its holes: the rings to draw around a selected feature. */
export function planeRings(plane: PlanePublic): Vec3[][] {
  return [plane.boundary, ...(plane.holes ?? [])].filter((r) => r.length >= 2);
}

export interface DescriptorRow {
  key: string;
  label: string;
  value: string;
}

function fixed(v: number, digits: number): string {
  return Number.isFinite(v) ? v.toFixed(digits) : '–';
}

/** An area with one decimal and thousands separators: 1234.56 → "1,234.6". */
export function formatArea(m2: number): string {
  if (!Number.isFinite(m2)) return '–';
  return m2.toLocaleString('en-US', { minimumFractionDigits: 1, maximumFractionDigits: 1 });
}

/**
 * What the descriptor panel lists for a clicked mesh: the plane's id, normal, offset, inliers,
 * area and RMS (D = [normal, offset, inliers]) and the LOD of the mesh that was clicked.
 */
export function planeDescriptor(plane: PlanePublic, lod: LodLevel | null): DescriptorRow[] {
  return [
    { key: 'id', label: 'Plane', value: String(plane.id) },
    { key: 'lod', label: 'LOD', value: lod ?? '–' },
    { key: 'normal', label: 'Normal', value: plane.normal.map((c) => fixed(c, 4)).join(', ') },
    { key: 'offset', label: 'Offset', value: `${fixed(plane.offset, 3)} m` },
    { key: 'inliers', label: 'Inliers', value: formatCount(plane.inliers) },
    { key: 'area', label: 'Area', value: `${formatArea(plane.area)} m²` },
    { key: 'rms', label: 'RMS', value: `${fixed(plane.rms * 1000, 1)} mm` },
    { key: 'boundary', label: 'Outline', value: `${formatCount(plane.boundary.length)} vertices${plane.holes?.length ? `, ${plane.holes.length} holes` : ''}` },
  ];
}
