import type { LodLevel, StorageReport } from './types.js';

/** One row of the storage table: the cloud, or the meshes of one LOD (the dissertation's Table 5.1). */
export interface StorageRow {
  key: 'cloud' | LodLevel;
  label: string;
  /** points of the cloud, vertices of a LOD */
  elements: number;
  elementsLabel: 'points' | 'vertices';
  /** faces of a LOD (non-planar pieces included); null for the cloud */
  faces: number | null;
  /** of those, the faces of the non-planar pieces */
  nonPlanarFaces: number | null;
  /** planar features with a mesh at this LOD */
  features: number | null;
  bytes: number;
  /** as served with Content-Encoding: gzip (null for the cloud, which is not served as such) */
  gzipBytes: number | null;
  /** cloud bytes / these bytes (1 for the cloud) */
  reduction: number | null;
  /** largest Hausdorff distance of a feature to its fine surface, m */
  maxHausdorffM: number | null;
}

/** The storage report as table rows: the cloud, then fine, medium and coarse. */
export function storageRows(report: StorageReport): StorageRow[] {
  const rows: StorageRow[] = [
    {
      key: 'cloud',
      label: 'cloud',
      elements: report.cloud.points,
      elementsLabel: 'points',
      faces: null,
      nonPlanarFaces: null,
      features: null,
      bytes: report.cloud.bytes,
      gzipBytes: null,
      reduction: 1,
      maxHausdorffM: null,
    },
  ];
  for (const lod of ['fine', 'medium', 'coarse'] as const) {
    const s = report.lods[lod];
    rows.push({
      key: lod,
      label: lod,
      elements: s.vertices,
      elementsLabel: 'vertices',
      faces: s.faces,
      nonPlanarFaces: s.residual_faces,
      features: s.features,
      bytes: s.bytes,
      gzipBytes: s.gzip_bytes,
      reduction: s.reduction,
      maxHausdorffM: s.max_hausdorff_m,
    });
  }
  return rows;
}

/** A reduction factor: 4.84 → "4.8×", null → "–". */
export function formatReduction(r: number | null | undefined): string {
  if (r === null || r === undefined || !Number.isFinite(r)) return '–';
  return `${r >= 100 ? Math.round(r) : r.toFixed(1)}×`;
}
