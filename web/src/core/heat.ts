/**
 * The radiation heat layer: a ground grid of kernel-smoothed CPM readings (Nadaraya–Watson with
 * a Gaussian kernel) coloured on a logarithmic scale, transparent where no reading is near.
 */

/** Stops of the dose colour map as [t, r, g, b]: green (low) through yellow and orange to red and purple (high). */
export const HEAT_RAMP_STOPS: ReadonlyArray<readonly [number, number, number, number]> = [
  [0.0, 0.1, 0.6, 0.31],
  [0.3, 0.65, 0.85, 0.42],
  [0.5, 1.0, 0.88, 0.45],
  [0.7, 0.96, 0.43, 0.26],
  [0.88, 0.84, 0.19, 0.15],
  [1.0, 0.6, 0.0, 0.45],
];

/** Colour of t in [0, 1] (clamped) on the dose colour map, channels in [0, 1]. */
export function heatRamp(t: number): [number, number, number] {
  const x = Number.isFinite(t) ? Math.min(1, Math.max(0, t)) : 0;
  const s = HEAT_RAMP_STOPS;
  for (let i = 1; i < s.length; i += 1) {
    if (x <= s[i][0]) {
      const [t0, r0, g0, b0] = s[i - 1];
      const [t1, r1, g1, b1] = s[i];
      const f = t1 > t0 ? (x - t0) / (t1 - t0) : 0;
      return [r0 + (r1 - r0) * f, g0 + (g1 - g0) * f, b0 + (b1 - b0) * f];
    }
  }
  const last = s[s.length - 1];
  return [last[1], last[2], last[3]];
}

/**
 * The colour scale's range: whole decades around the positive values (e.g. 23..410 → [10, 1000]).
 *
 * @returns null when there is no positive finite value.
 */
export function logRange(values: ArrayLike<number>): [number, number] | null {
  let lo = Infinity;
  let hi = -Infinity;
  for (let i = 0; i < values.length; i += 1) {
    const v = values[i];
    if (!(v > 0) || !Number.isFinite(v)) continue;
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  }
  if (!Number.isFinite(lo)) return null;
  const a = 10 ** Math.floor(Math.log10(lo));
  let b = 10 ** Math.ceil(Math.log10(hi));
  if (b <= a) b = a * 10;
  return [a, b];
}

/** Position of v on a log scale from lo to hi, clamped to [0, 1]; v ≤ 0 maps to 0. */
export function logNorm(v: number, lo: number, hi: number): number {
  if (!(v > 0) || !(hi > lo) || !(lo > 0)) return 0;
  return Math.min(1, Math.max(0, Math.log(v / lo) / Math.log(hi / lo)));
}

/** The decades lo, 10·lo, … hi: the legend's ticks. */
export function decadeTicks(lo: number, hi: number): number[] {
  const out: number[] = [];
  if (!(lo > 0) || !(hi >= lo)) return out;
  for (let e = Math.round(Math.log10(lo)); e <= Math.round(Math.log10(hi)); e += 1) out.push(10 ** e);
  return out;
}

export interface Extent2 {
  minX: number;
  minY: number;
  maxX: number;
  maxY: number;
}

/** A regular grid over an extent; cell (i, j) has its centre at (x0 + (i + ½)·cell, y0 + (j + ½)·cell). */
export interface HeatGrid {
  width: number;
  height: number;
  x0: number;
  y0: number;
  /** Cell size, metres. */
  cell: number;
  /** Gaussian bandwidth used, metres. */
  bandwidth: number;
  /** Smoothed value per cell, row-major from (x0, y0): shape (height*width,); NaN where no reading is within 3 bandwidths. */
  value: Float32Array;
  /** Sum of kernel weights per cell (how much data is near), shape (height*width,). */
  weight: Float32Array;
}

/**
 * Nadaraya–Watson smoothing of point readings onto a grid:
 * value(c) = Σ K(|c − p_k|) v_k / Σ K(|c − p_k|), with K(d) = exp(−d² / 2h²) cut at 3h.
 *
 * @param x reading positions, shape (n,).
 * @param y shape (n,).
 * @param v reading values (CPM), shape (n,); non-finite readings are skipped.
 * @param extent the grid's extent (the map's bounds in x, y).
 * @param maxCells cells along the longer side.
 * @param bandwidth h in metres (default: the longer side / 25, at least 2 cells).
 */
export function heatGrid(
  x: ArrayLike<number>,
  y: ArrayLike<number>,
  v: ArrayLike<number>,
  extent: Extent2,
  maxCells = 128,
  bandwidth?: number,
): HeatGrid {
  const spanX = Math.max(extent.maxX - extent.minX, 1e-6);
  const spanY = Math.max(extent.maxY - extent.minY, 1e-6);
  const cell = Math.max(spanX, spanY) / Math.max(1, Math.floor(maxCells));
  const width = Math.max(1, Math.ceil(spanX / cell - 1e-9));
  const height = Math.max(1, Math.ceil(spanY / cell - 1e-9));
  const h = bandwidth !== undefined && bandwidth > 0 ? bandwidth : Math.max(Math.max(spanX, spanY) / 25, 2 * cell);
  const sum = new Float64Array(width * height);
  const weight = new Float32Array(width * height);
  const wsum = new Float64Array(width * height);
  const reach = 3 * h;
  const inv2h2 = 1 / (2 * h * h);
  const n = Math.min(x.length, y.length, v.length);
  for (let k = 0; k < n; k += 1) {
    const px = x[k];
    const py = y[k];
    const pv = v[k];
    if (!Number.isFinite(px) || !Number.isFinite(py) || !Number.isFinite(pv)) continue;
    const i0 = Math.max(0, Math.floor((px - reach - extent.minX) / cell));
    const i1 = Math.min(width - 1, Math.floor((px + reach - extent.minX) / cell));
    const j0 = Math.max(0, Math.floor((py - reach - extent.minY) / cell));
    const j1 = Math.min(height - 1, Math.floor((py + reach - extent.minY) / cell));
    for (let j = j0; j <= j1; j += 1) {
      const dy = extent.minY + (j + 0.5) * cell - py;
      for (let i = i0; i <= i1; i += 1) {
        const dx = extent.minX + (i + 0.5) * cell - px;
        const d2 = dx * dx + dy * dy;
        if (d2 > reach * reach) continue;
        const w = Math.exp(-d2 * inv2h2);
        const idx = j * width + i;
        wsum[idx] += w;
        sum[idx] += w * pv;
      }
    }
  }
  const value = new Float32Array(width * height);
  for (let idx = 0; idx < value.length; idx += 1) {
    weight[idx] = wsum[idx];
    value[idx] = wsum[idx] > 0 ? sum[idx] / wsum[idx] : Number.NaN;
  }
  return { width, height, x0: extent.minX, y0: extent.minY, cell, bandwidth: h, value, weight };
}

/**
 * RGBA texels of a heat grid: colour from the log scale [lo, hi] at t = logNorm(value), opacity
 * alpha = maxAlpha · (1 − exp(−weight / w0)) · (0.35 + 0.65 t): it fades out away from the
 * readings, and background levels stay fainter than hot spots.
 *
 * @returns Uint8Array of shape (height*width*4,), row 0 at y0 (a texture without flipY).
 */
export function heatTexels(grid: HeatGrid, lo: number, hi: number, maxAlpha = 0.8, w0 = 0.25): Uint8Array {
  const out = new Uint8Array(grid.width * grid.height * 4);
  for (let idx = 0; idx < grid.value.length; idx += 1) {
    const val = grid.value[idx];
    if (!Number.isFinite(val)) continue;
    const t = logNorm(val, lo, hi);
    const [r, g, b] = heatRamp(t);
    // Low (background) levels stay faint so the hot spots stand out.
    const a = maxAlpha * (1 - Math.exp(-grid.weight[idx] / w0)) * (0.35 + 0.65 * t);
    out[idx * 4] = Math.round(r * 255);
    out[idx * 4 + 1] = Math.round(g * 255);
    out[idx * 4 + 2] = Math.round(b * 255);
    out[idx * 4 + 3] = Math.round(Math.min(1, Math.max(0, a)) * 255);
  }
  return out;
}

/** Texels with any opacity (what the layer visibly covers). */
export function coveredTexels(rgba: Uint8Array): number {
  let n = 0;
  for (let i = 3; i < rgba.length; i += 4) if (rgba[i] > 0) n += 1;
  return n;
}
