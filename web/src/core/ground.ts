/**
 * A coarse terrain model from a point cloud, for draping overlays (the radiation heat layer) on the
 * ground: the lowest point per grid cell, then a morphological opening (a min filter, then a max
 * filter, over a window wider than most buildings and trees) that removes objects standing on the
 * ground, holes filled from their neighbours and a 3×3 mean to smooth it.
 */
import type { Extent2 } from './heat.js';

/** A height field on a regular grid; cell (i, j) has its centre at (x0 + (i + ½)·cell, y0 + (j + ½)·cell). */
export interface HeightField {
  width: number;
  height: number;
  x0: number;
  y0: number;
  cell: number;
  /** Row-major heights, shape (height*width,). */
  z: Float32Array;
}

/** Min (or max) over a (2r+1)² square window, separably: shape (h*w,) in and out; NaN cells are ignored. */
export function windowFilter(src: Float32Array, w: number, h: number, r: number, mode: 'min' | 'max'): Float32Array {
  const pick = mode === 'min' ? Math.min : Math.max;
  const tmp = new Float32Array(src.length);
  const out = new Float32Array(src.length);
  for (let j = 0; j < h; j += 1) {
    for (let i = 0; i < w; i += 1) {
      let v = Number.NaN;
      for (let k = Math.max(0, i - r); k <= Math.min(w - 1, i + r); k += 1) {
        const s = src[j * w + k];
        if (!Number.isNaN(s)) v = Number.isNaN(v) ? s : pick(v, s);
      }
      tmp[j * w + i] = v;
    }
  }
  for (let j = 0; j < h; j += 1) {
    for (let i = 0; i < w; i += 1) {
      let v = Number.NaN;
      for (let k = Math.max(0, j - r); k <= Math.min(h - 1, j + r); k += 1) {
        const s = tmp[k * w + i];
        if (!Number.isNaN(s)) v = Number.isNaN(v) ? s : pick(v, s);
      }
      out[j * w + i] = v;
    }
  }
  return out;
}

/** Fill NaN cells with the mean of their filled 4-neighbours, growing inwards until none is left (in place). */
export function fillHoles(z: Float32Array, w: number, h: number): void {
  let holes = 0;
  for (let i = 0; i < z.length; i += 1) if (Number.isNaN(z[i])) holes += 1;
  if (holes === z.length) return;
  while (holes > 0) {
    const next = z.slice();
    for (let j = 0; j < h; j += 1) {
      for (let i = 0; i < w; i += 1) {
        const idx = j * w + i;
        if (!Number.isNaN(z[idx])) continue;
        let sum = 0;
        let n = 0;
        if (i > 0 && !Number.isNaN(z[idx - 1])) (sum += z[idx - 1]), (n += 1);
        if (i < w - 1 && !Number.isNaN(z[idx + 1])) (sum += z[idx + 1]), (n += 1);
        if (j > 0 && !Number.isNaN(z[idx - w])) (sum += z[idx - w]), (n += 1);
        if (j < h - 1 && !Number.isNaN(z[idx + w])) (sum += z[idx + w]), (n += 1);
        if (n > 0) {
          next[idx] = sum / n;
          holes -= 1;
        }
      }
    }
    z.set(next);
  }
}

/** 3×3 mean (edges use the cells they have): shape (h*w,) in and out. */
export function smooth3(z: Float32Array, w: number, h: number): Float32Array {
  const out = new Float32Array(z.length);
  for (let j = 0; j < h; j += 1) {
    for (let i = 0; i < w; i += 1) {
      let sum = 0;
      let n = 0;
      for (let dj = -1; dj <= 1; dj += 1) {
        for (let di = -1; di <= 1; di += 1) {
          const ii = i + di;
          const jj = j + dj;
          if (ii < 0 || jj < 0 || ii >= w || jj >= h) continue;
          const v = z[jj * w + ii];
          if (Number.isNaN(v)) continue;
          sum += v;
          n += 1;
        }
      }
      out[j * w + i] = n > 0 ? sum / n : Number.NaN;
    }
  }
  return out;
}

/** Height of a field at (x, y): bilinear between cell centres, clamped at the edges. */
export function heightAt(f: HeightField, x: number, y: number): number {
  const fx = Math.min(f.width - 1, Math.max(0, (x - f.x0) / f.cell - 0.5));
  const fy = Math.min(f.height - 1, Math.max(0, (y - f.y0) / f.cell - 0.5));
  const i0 = Math.floor(fx);
  const j0 = Math.floor(fy);
  const i1 = Math.min(f.width - 1, i0 + 1);
  const j1 = Math.min(f.height - 1, j0 + 1);
  const tx = fx - i0;
  const ty = fy - j0;
  const z = f.z;
  const a = z[j0 * f.width + i0] * (1 - tx) + z[j0 * f.width + i1] * tx;
  const b = z[j1 * f.width + i0] * (1 - tx) + z[j1 * f.width + i1] * tx;
  return a * (1 - ty) + b * ty;
}

/** Collects the lowest point per cell as points arrive (tile by tile) and derives the ground from them. */
export class GroundGrid {
  readonly width: number;
  readonly height: number;
  readonly x0: number;
  readonly y0: number;
  readonly cell: number;
  private readonly low: Float32Array;
  private count = 0;
  private version = 0;
  private cached: { version: number; field: HeightField } | null = null;

  /**
   * @param extent the x-y extent of the map.
   * @param maxCells cells along the longer side.
   */
  constructor(extent: Extent2, maxCells = 96) {
    const spanX = Math.max(extent.maxX - extent.minX, 1e-6);
    const spanY = Math.max(extent.maxY - extent.minY, 1e-6);
    this.cell = Math.max(spanX, spanY) / Math.max(1, Math.floor(maxCells));
    this.width = Math.max(1, Math.ceil(spanX / this.cell - 1e-9));
    this.height = Math.max(1, Math.ceil(spanY / this.cell - 1e-9));
    this.x0 = extent.minX;
    this.y0 = extent.minY;
    this.low = new Float32Array(this.width * this.height).fill(Number.NaN);
  }

  /** Points added so far. */
  get points(): number {
    return this.count;
  }

  /** Increases whenever a point lowered a cell. */
  get revision(): number {
    return this.version;
  }

  /** Add points: x, y, z of shape (n,). */
  addPoints(x: ArrayLike<number>, y: ArrayLike<number>, z: ArrayLike<number>): void {
    let changed = false;
    const n = Math.min(x.length, y.length, z.length);
    for (let k = 0; k < n; k += 1) {
      const i = Math.floor((x[k] - this.x0) / this.cell);
      const j = Math.floor((y[k] - this.y0) / this.cell);
      if (i < 0 || j < 0 || i >= this.width || j >= this.height || !Number.isFinite(z[k])) continue;
      const idx = j * this.width + i;
      const cur = this.low[idx];
      if (Number.isNaN(cur) || z[k] < cur) {
        this.low[idx] = z[k];
        changed = true;
      }
    }
    this.count += n;
    if (changed) this.version += 1;
  }

  /**
   * The ground height field: lowest points, opened over a window of `windowM` metres, holes filled,
   * smoothed. Null before any point arrived.
   */
  surface(windowM = 16): HeightField | null {
    if (this.count === 0) return null;
    if (this.cached && this.cached.version === this.version) return this.cached.field;
    const r = Math.max(1, Math.round(windowM / 2 / this.cell));
    const opened = windowFilter(windowFilter(this.low, this.width, this.height, r, 'min'), this.width, this.height, r, 'max');
    fillHoles(opened, this.width, this.height);
    const z = smooth3(opened, this.width, this.height);
    const field: HeightField = { width: this.width, height: this.height, x0: this.x0, y0: this.y0, cell: this.cell, z };
    this.cached = { version: this.version, field };
    return field;
  }
}
