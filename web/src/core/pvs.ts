/**
 * A cell's potentially visible set as the viewer paints it (no three.js): each PVS triangle is
 * coloured by its L(φ,d) = cos φ / d, maximised over the cell (1/m, from
 * `GET /api/maps/{id}/cells/{cell}/pvs`), on a logarithmic colour map whose legend marks the
 * thresholds of the LOD route. A value L is also shown as the distance 1/L (metres) at which a
 * surface seen head-on has it.
 *
 * Triangle i of the PVS is face `face[i]` of feature `feature[i]`'s fine mesh, the face order of
 * the fine tiles' meshes, so the viewer can colour the faces of the tiles themselves.
 */
import type { CellPvs } from './types.js';

/** The colour map (sRGB stops of matplotlib's viridis): its lightness grows monotonically with t. */
export const PVS_RAMP_STOPS: readonly number[] = Object.freeze([
  0x440154, 0x482475, 0x414487, 0x355f8d, 0x2a788e, 0x21918c, 0x22a884, 0x44bf70, 0x7ad151, 0xbddf26, 0xfde725,
]);

/** Faces not in the PVS are drawn in this grey (sRGB), lit, when they are dimmed. */
export const PVS_DIM_COLOR = 0x50565e;

/** Colour of t in [0, 1] (clamped; NaN → 0) on the colour map, sRGB channels in [0, 1]. */
export function pvsRamp(t: number): [number, number, number] {
  const x = Number.isFinite(t) ? Math.min(1, Math.max(0, t)) : 0;
  const n = PVS_RAMP_STOPS.length - 1;
  const i = Math.min(n - 1, Math.floor(x * n));
  const f = x * n - i;
  const a = PVS_RAMP_STOPS[i];
  const b = PVS_RAMP_STOPS[i + 1];
  const ch = (c: number, s: number): number => ((c >> s) & 0xff) / 255;
  return [16, 8, 0].map((s) => ch(a, s) + (ch(b, s) - ch(a, s)) * f) as [number, number, number];
}

/** Relative luminance (WCAG) of an sRGB colour with channels in [0, 1]. */
export function luminance(rgb: readonly number[]): number {
  const lin = (c: number): number => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4);
  return 0.2126 * lin(rgb[0]) + 0.7152 * lin(rgb[1]) + 0.0722 * lin(rgb[2]);
}

/** 0xRRGGBB of sRGB channels in [0, 1]. */
export function rgbHex(rgb: readonly number[]): number {
  const b = (c: number): number => Math.min(255, Math.max(0, Math.round(c * 255)));
  return (b(rgb[0]) << 16) | (b(rgb[1]) << 8) | b(rgb[2]);
}

/**
 * The colour map's range (1/m): whole decades around the positive values and both thresholds
 * [fine_l, medium_l], so the legend always shows where the levels change.
 */
export function pvsRange(values: ArrayLike<number>, thresholds: readonly number[]): [number, number] {
  let lo = Infinity;
  let hi = -Infinity;
  const take = (v: number): void => {
    if (!(v > 0) || !Number.isFinite(v)) return;
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  };
  for (let i = 0; i < values.length; i += 1) take(values[i]);
  for (const t of thresholds) take(t);
  if (!Number.isFinite(lo)) return [0.01, 1];
  const a = 10 ** Math.floor(Math.log10(lo) + 1e-9);
  let b = 10 ** Math.ceil(Math.log10(hi) - 1e-9);
  if (b <= a) b = a * 10;
  return [a, b];
}

/** Position of L on the log colour map [lo, hi], clamped to [0, 1]; L ≤ 0 maps to 0. */
export function pvsNorm(l: number, lo: number, hi: number): number {
  if (!(l > 0) || !(hi > lo) || !(lo > 0)) return 0;
  return Math.min(1, Math.max(0, Math.log(l / lo) / Math.log(hi / lo)));
}

/** The legend's ticks: the decades lo, 10·lo, … hi. */
export function pvsTicks(lo: number, hi: number): number[] {
  const out: number[] = [];
  if (!(lo > 0) || !(hi >= lo)) return out;
  for (let e = Math.round(Math.log10(lo)); e <= Math.round(Math.log10(hi)); e += 1) out.push(Number((10 ** e).toPrecision(12)));
  return out;
}

/** The distance (metres) at which a surface seen head-on has L (1/m): 1 / L. */
export function metresEquivalent(l: number): number {
  return l > 0 ? 1 / l : Infinity;
}

/** One feature's PVS triangles: face indices in its fine mesh, their L and colours (sRGB, 3 per face). */
export interface PvsFeatureFaces {
  faces: Int32Array;
  lMax: Float32Array;
  colors: Float32Array;
}

/** What the viewer paints for a selected cell. */
export interface PvsPlan {
  cellId: number;
  /** feature id (planes ≥ 0, non-planar pieces −1 − i) → its PVS triangles */
  byFeature: Map<number, PvsFeatureFaces>;
  /** PVS triangles in all */
  faces: number;
  /** of those, on planes (feature ≥ 0) */
  planeFaces: number;
  /** the colour map's range, 1/m */
  range: [number, number];
  /** [fine_l, medium_l] of the LOD route, 1/m */
  thresholds: [number, number];
}

/**
 * Group a PVS answer by feature and colour each triangle by log L on [range].
 *
 * @throws Error when the parallel arrays differ in length.
 */
export function pvsPlan(pvs: CellPvs, thresholds: readonly number[]): PvsPlan {
  const n = pvs.feature.length;
  if (pvs.face.length !== n || pvs.l_max.length !== n) {
    throw new Error(`cell ${pvs.cell_id}: the PVS arrays differ in length (${n}, ${pvs.face.length}, ${pvs.l_max.length})`);
  }
  const th: [number, number] = [thresholds[0], thresholds[1]];
  const range = pvsRange(pvs.l_max, th);
  const counts = new Map<number, number>();
  for (const f of pvs.feature) counts.set(f, (counts.get(f) ?? 0) + 1);
  const byFeature = new Map<number, PvsFeatureFaces>();
  for (const [f, k] of counts) byFeature.set(f, { faces: new Int32Array(k), lMax: new Float32Array(k), colors: new Float32Array(3 * k) });
  const fill = new Map<number, number>();
  let planeFaces = 0;
  for (let i = 0; i < n; i += 1) {
    const f = pvs.feature[i];
    const entry = byFeature.get(f) as PvsFeatureFaces;
    const j = fill.get(f) ?? 0;
    fill.set(f, j + 1);
    entry.faces[j] = pvs.face[i];
    entry.lMax[j] = pvs.l_max[i];
    entry.colors.set(pvsRamp(pvsNorm(pvs.l_max[i], range[0], range[1])), 3 * j);
    if (f >= 0) planeFaces += 1;
  }
  return { cellId: pvs.cell_id, byFeature, faces: n, planeFaces, range, thresholds: th };
}

/** CSS gradient of the colour map, left (lo) to right (hi). */
export function pvsGradientCss(): string {
  const stops = PVS_RAMP_STOPS.map((c, i) => `#${c.toString(16).padStart(6, '0')} ${((i / (PVS_RAMP_STOPS.length - 1)) * 100).toFixed(1)}%`);
  return `linear-gradient(to right, ${stops.join(', ')})`;
}
