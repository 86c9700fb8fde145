/**
 * Navigation cells in the viewer (no three.js): kind filters, the undirected neighbour graph, the
 * line geometry of boxes and graph edges, picking a cell along a view ray, locating the free space
 * in front of a clicked surface, and the per-level counts of a cell's LOD.
 *
 * A cell is an axis-aligned box of free space in the map-local frame (`GET /api/maps/{id}/cells`).
 */
import type { CellKind, CellLod, CellPublic, LodLevel, Vec3 } from './types.js';

export type CellKindFilter = 'both' | CellKind;

export const CELL_KIND_FILTERS: readonly CellKindFilter[] = Object.freeze(['both', 'ground', 'aerial'] as CellKindFilter[]);
export const CELL_KINDS: readonly CellKind[] = Object.freeze(['ground', 'aerial'] as CellKind[]);

/** Line segments of one box's wireframe: its 12 edges. */
export const BOX_EDGES = 12;

export function isCellKindFilter(v: unknown): v is CellKindFilter {
  return v === 'both' || v === 'ground' || v === 'aerial';
}

/** The cells the filter lets through, in their order. */
export function cellsOfKind(cells: readonly CellPublic[], filter: CellKindFilter): CellPublic[] {
  return filter === 'both' ? [...cells] : cells.filter((c) => c.kind === filter);
}

export function countByKind(cells: readonly CellPublic[]): Record<CellKind, number> {
  const out: Record<CellKind, number> = { ground: 0, aerial: 0 };
  for (const c of cells) out[c.kind] += 1;
  return out;
}

export function indexCells(cells: readonly CellPublic[]): Map<number, CellPublic> {
  return new Map(cells.map((c) => [c.id, c]));
}

export function cellCenter(c: CellPublic): Vec3 {
  return [(c.min[0] + c.max[0]) / 2, (c.min[1] + c.max[1]) / 2, (c.min[2] + c.max[2]) / 2];
}

export function cellSize(c: CellPublic): Vec3 {
  return [c.max[0] - c.min[0], c.max[1] - c.min[1], c.max[2] - c.min[2]];
}

/**
 * The undirected edges of the neighbour graph among `cells`: each pair once, as [lower id, higher
 * id], both ends in `cells` (a neighbour outside the set, e.g. of another kind under a filter, is
 * left out). Sorted by the first id, then the second.
 */
export function neighborPairs(cells: readonly CellPublic[]): Array<[number, number]> {
  const present = new Set(cells.map((c) => c.id));
  const seen = new Set<string>();
  const out: Array<[number, number]> = [];
  for (const c of cells) {
    for (const n of c.neighbors) {
      if (n === c.id || !present.has(n)) continue;
      // A one-sided listing (n lists c, c does not list n) still gives the edge, once.
      const pair: [number, number] = n > c.id ? [c.id, n] : [n, c.id];
      const key = `${pair[0]}:${pair[1]}`;
      if (seen.has(key)) continue;
      seen.add(key);
      out.push(pair);
    }
  }
  out.sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  return out;
}

/**
 * Line-segment vertices of the boxes' wireframes: 12 edges (24 vertices) per box, shape
 * (cells·24·3,), in the order of `cells`.
 */
export function boxEdgePositions(cells: readonly Pick<CellPublic, 'min' | 'max'>[]): Float32Array {
  const out = new Float32Array(cells.length * BOX_EDGES * 2 * 3);
  let k = 0;
  const put = (x: number, y: number, z: number): void => {
    out[k] = x;
    out[k + 1] = y;
    out[k + 2] = z;
    k += 3;
  };
  for (const c of cells) {
    const [x0, y0, z0] = c.min;
    const [x1, y1, z1] = c.max;
    // four edges along x, four along y, four along z
    for (const [y, z] of [[y0, z0], [y1, z0], [y0, z1], [y1, z1]]) {
      put(x0, y, z);
      put(x1, y, z);
    }
    for (const [x, z] of [[x0, z0], [x1, z0], [x0, z1], [x1, z1]]) {
      put(x, y0, z);
      put(x, y1, z);
    }
    for (const [x, y] of [[x0, y0], [x1, y0], [x0, y1], [x1, y1]]) {
      put(x, y, z0);
      put(x, y, z1);
    }
  }
  return out;
}

/** Line-segment vertices between the centres of each pair's cells, shape (pairs·2·3,). */
export function pairSegmentPositions(byId: ReadonlyMap<number, CellPublic>, pairs: readonly (readonly [number, number])[]): Float32Array {
  const out = new Float32Array(pairs.length * 6);
  pairs.forEach(([a, b], i) => {
    const ca = byId.get(a);
    const cb = byId.get(b);
    if (!ca || !cb) return;
    out.set(cellCenter(ca), i * 6);
    out.set(cellCenter(cb), i * 6 + 3);
  });
  return out;
}

/**
 * The parameter interval [t0, t1] of the line o + t·d inside the box [min, max] (slab test), or
 * null when the line misses it.
 */
export function rayBox(o: Readonly<Vec3>, d: Readonly<Vec3>, min: Readonly<Vec3>, max: Readonly<Vec3>): [number, number] | null {
  let t0 = -Infinity;
  let t1 = Infinity;
  for (let i = 0; i < 3; i += 1) {
    if (d[i] === 0) {
      if (o[i] < min[i] || o[i] > max[i]) return null;
      continue;
    }
    let a = (min[i] - o[i]) / d[i];
    let b = (max[i] - o[i]) / d[i];
    if (a > b) [a, b] = [b, a];
    if (a > t0) t0 = a;
    if (b < t1) t1 = b;
    if (t0 > t1) return null;
  }
  return [t0, t1];
}

/**
 * The cell a view ray aims at. Cells tile the free space, so a ray crosses many of them; among
 * the boxes it meets in front of the camera (t1 > 0) this is the one whose centre lies nearest to
 * the ray, relative to the box's half diagonal (the nearer along the ray on a tie). A click on a
 * cell's projected centre therefore picks that cell.
 *
 * @param o ray origin (the camera), map-local metres.
 * @param d ray direction (any length > 0).
 */
export function pickCell(o: Readonly<Vec3>, d: Readonly<Vec3>, cells: readonly CellPublic[]): number | null {
  const dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
  if (!(dd > 0)) return null;
  let best: number | null = null;
  let bestScore = Infinity;
  let bestT = Infinity;
  for (const c of cells) {
    const hit = rayBox(o, d, c.min, c.max);
    if (!hit || hit[1] < 0) continue;
    const m = cellCenter(c);
    const v = [m[0] - o[0], m[1] - o[1], m[2] - o[2]];
    const t = (v[0] * d[0] + v[1] * d[1] + v[2] * d[2]) / dd;
    const px = v[0] - t * d[0];
    const py = v[1] - t * d[1];
    const pz = v[2] - t * d[2];
    const s = cellSize(c);
    const half = Math.max(Math.hypot(s[0], s[1], s[2]) / 2, 1e-9);
    const score = Math.hypot(px, py, pz) / half;
    if (score < bestScore - 1e-12 || (Math.abs(score - bestScore) <= 1e-12 && t < bestT)) {
      best = c.id;
      bestScore = score;
      bestT = t;
    }
  }
  return best;
}

/** True when p lies in the closed box of the cell. */
export function cellHolds(c: Pick<CellPublic, 'min' | 'max'>, p: Readonly<Vec3>): boolean {
  return [0, 1, 2].every((i) => p[i] >= c.min[i] && p[i] <= c.max[i]);
}

/** Distances (metres) stepped back from a clicked surface towards the camera to find free space. */
export const LOCATE_STEPS_M: readonly number[] = Object.freeze([0.5, 1, 1.5, 2, 3, 4, 6, 8, 12]);

/**
 * Where to ask `GET /cells/locate` for the cell in front of a clicked surface: the first point
 * stepped back from the hit towards the camera (by LOCATE_STEPS_M, never past the camera) that
 * some cell holds, with that cell; null when none does. Geometry is ringed by the cells'
 * clearance, so the hit itself is in no cell.
 *
 * @param hit the clicked surface point, map-local metres.
 * @param camera the camera position.
 */
export function locateProbe(hit: Readonly<Vec3>, camera: Readonly<Vec3>, cells: readonly CellPublic[]): { point: Vec3; cellId: number } | null {
  const v = [camera[0] - hit[0], camera[1] - hit[1], camera[2] - hit[2]];
  const len = Math.hypot(v[0], v[1], v[2]);
  if (!(len > 0)) return null;
  for (const s of LOCATE_STEPS_M) {
    if (s >= len) break;
    const p: Vec3 = [hit[0] + (v[0] / len) * s, hit[1] + (v[1] / len) * s, hit[2] + (v[2] / len) * s];
    const c = cells.find((x) => cellHolds(x, p));
    if (c) return { point: p, cellId: c.id };
  }
  return null;
}

/** Features per level in a cell's LOD answer, and how many of them are planes. */
export function lodCounts(lod: Pick<CellLod, 'features'>): { levels: Record<LodLevel, number>; planes: Record<LodLevel, number>; features: number } {
  const levels: Record<LodLevel, number> = { fine: 0, medium: 0, coarse: 0 };
  const planes: Record<LodLevel, number> = { fine: 0, medium: 0, coarse: 0 };
  for (const f of lod.features) {
    levels[f.lod] += 1;
    if (f.feature >= 0) planes[f.lod] += 1;
  }
  return { levels, planes, features: lod.features.length };
}

/** The level an L value (1/m) gets under the thresholds [fine_l, medium_l] of the lod route. */
export function levelOfL(l: number, thresholds: readonly [number, number] | readonly number[]): LodLevel {
  if (l >= thresholds[0]) return 'fine';
  if (l >= thresholds[1]) return 'medium';
  return 'coarse';
}

/** "x0, y0, z0 → x1, y1, z1 (sx × sy × sz m)" for the panel. */
export function formatCellBox(c: Pick<CellPublic, 'min' | 'max'>): string {
  const f = (v: number): string => (Number.isInteger(v) ? String(v) : v.toFixed(2));
  const s = [0, 1, 2].map((i) => c.max[i] - c.min[i]);
  return `${c.min.map(f).join(', ')} → ${c.max.map(f).join(', ')} (${s.map(f).join(' × ')} m)`;
}

/** A cell id typed by the user: a whole number the map has a cell for, else null. */
export function parseCellId(text: string, known: { has(id: number): boolean }): number | null {
  const t = text.trim();
  if (!/^\d+$/.test(t)) return null;
  const id = Number(t);
  return known.has(id) ? id : null;
}

/** Wireframe colours of the cells by kind (sRGB), the neighbour graph's and the selected cell's. */
export const CELL_KIND_COLORS: Readonly<Record<CellKind, number>> = Object.freeze({ ground: 0x3ddc97, aerial: 0x4ea8ff });
export const CELL_GRAPH_COLOR = 0xffa630;
export const CELL_SELECTED_COLOR = 0xffffff;
