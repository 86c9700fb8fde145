/**
 * The stream-plan chart's numbers (no DOM): cumulative bytes over flight time (a step per
 * download), bandwidth in fixed time bins, nice axis ticks, and the whole chart laid out in pixels
 * so the canvas code only strokes what this computes.
 */
import type { StreamPlan } from './types.js';

/** A point of a series: flight time (s) and a value. */
export interface SeriesPoint {
  t: number;
  v: number;
}

/** Cumulative bytes after each download: the first cell at t = 0, then each transition at its t_s. */
export function cumulativeBytes(plan: Pick<StreamPlan, 'initial_bytes' | 'transitions'>): SeriesPoint[] {
  const out: SeriesPoint[] = [{ t: 0, v: plan.initial_bytes }];
  let total = plan.initial_bytes;
  for (const tr of plan.transitions) {
    total += tr.bytes;
    out.push({ t: tr.t_s, v: total });
  }
  return out;
}

/** The bin width (s) for a flight: 1 s, or wider so there are at most `maxBins` bins. */
export function binWidth(durationS: number, maxBins = 120): number {
  if (!(durationS > 0)) return 1;
  return durationS <= maxBins ? 1 : Math.ceil(durationS / maxBins);
}

/**
 * Bandwidth in bins of `binS` seconds over [0, duration]: per bin the bytes of the downloads whose
 * time falls in [start, start + binS) (the last bin also takes t = duration), divided by binS (B/s).
 * The first cell's GLB (t = 0) is in the first bin.
 */
export function bandwidthBins(plan: Pick<StreamPlan, 'initial_bytes' | 'transitions' | 'duration_s'>, binS = binWidth(plan.duration_s)): Array<{ t0: number; t1: number; bps: number; bytes: number }> {
  if (!(binS > 0)) throw new RangeError(`bin width must be positive, got ${binS}`);
  const n = Math.max(1, Math.ceil(plan.duration_s / binS - 1e-9));
  const bytes = new Array<number>(n).fill(0);
  const put = (t: number, b: number): void => {
    bytes[Math.min(n - 1, Math.max(0, Math.floor(t / binS + 1e-9)))] += b;
  };
  put(0, plan.initial_bytes);
  for (const tr of plan.transitions) put(tr.t_s, tr.bytes);
  return bytes.map((b, i) => ({ t0: i * binS, t1: Math.min((i + 1) * binS, Math.max(plan.duration_s, binS)), bps: b / binS, bytes: b }));
}

/** Round, evenly spaced tick values covering [lo, hi] (steps of 1, 2 or 5 × 10^k), about `count` of them. */
export function niceTicks(lo: number, hi: number, count = 5): number[] {
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [];
  if (hi < lo) [lo, hi] = [hi, lo];
  if (hi === lo) hi = lo + 1;
  const raw = (hi - lo) / Math.max(1, count);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw * (1 - 1e-9)) ?? 10 * mag;
  const first = Math.floor(lo / step + 1e-9) * step;
  const out: number[] = [];
  for (let v = first; v <= hi + step * 1e-9; v += step) out.push(Number(v.toPrecision(12)));
  if (out[out.length - 1] < hi - step * 1e-9) out.push(Number((out[out.length - 1] + step).toPrecision(12)));
  return out;
}

/** A linear map from [d0, d1] to [r0, r1] (a degenerate domain maps to r0). */
export function linearScale(d0: number, d1: number, r0: number, r1: number): (v: number) => number {
  const span = d1 - d0;
  return (v) => (span === 0 ? r0 : r0 + ((v - d0) / span) * (r1 - r0));
}

export interface ChartLayout {
  width: number;
  height: number;
  /** the plot area, pixels */
  plot: { x0: number; y0: number; x1: number; y1: number };
  /** cumulative bytes as a step line (pixel vertices) */
  cumulative: Array<[number, number]>;
  /** what the fly-through received so far, as a step line, or empty */
  received: Array<[number, number]>;
  /** bandwidth bars: x, y (top), width, height in pixels, and the value (B/s) */
  bars: Array<{ x: number; y: number; w: number; h: number; bps: number }>;
  /** axis ticks: time along x; bytes on the left axis; B/s on the right */
  xTicks: Array<{ x: number; t: number }>;
  yTicks: Array<{ y: number; bytes: number }>;
  bwTicks: Array<{ y: number; bps: number }>;
  /** the flight-time cursor's x, or null */
  cursor: number | null;
  maxBytes: number;
  maxBps: number;
  durationS: number;
}

/**
 * The chart of a plan in a `width` × `height` pixel box: cumulative bytes (left axis, from 0 to the
 * plan's total) and bandwidth bars (right axis) over [0, duration]. `received` (flight time, bytes
 * received by then) and `cursorT` draw the fly-through's progress over it.
 */
export function chartLayout(
  plan: Pick<StreamPlan, 'initial_bytes' | 'transitions' | 'duration_s' | 'total_bytes'>,
  width: number,
  height: number,
  opts: { received?: readonly SeriesPoint[]; cursorT?: number | null; margin?: { left: number; right: number; top: number; bottom: number } } = {},
): ChartLayout {
  const m = opts.margin ?? { left: 56, right: 56, top: 10, bottom: 26 };
  const plot = { x0: m.left, y0: m.top, x1: Math.max(m.left + 1, width - m.right), y1: Math.max(m.top + 1, height - m.bottom) };
  const duration = Math.max(plan.duration_s, 1e-9);
  const cum = cumulativeBytes(plan);
  const bins = bandwidthBins(plan);
  const received = opts.received ?? [];
  const maxBytes = Math.max(plan.total_bytes, ...received.map((p) => p.v), 1);
  const maxBps = Math.max(...bins.map((b) => b.bps), 1);
  const yTicks = niceTicks(0, maxBytes, 4);
  const bwTicks = niceTicks(0, maxBps, 4);
  const xTicks = niceTicks(0, duration, 6).filter((t) => t <= duration * (1 + 1e-9));
  const x = linearScale(0, duration, plot.x0, plot.x1);
  const y = linearScale(0, yTicks[yTicks.length - 1], plot.y1, plot.y0);
  const yb = linearScale(0, bwTicks[bwTicks.length - 1], plot.y1, plot.y0);
  const steps = (series: readonly SeriesPoint[], end: number): Array<[number, number]> => {
    const out: Array<[number, number]> = [];
    series.forEach((p, i) => {
      if (i > 0) out.push([x(p.t), y(series[i - 1].v)]);
      out.push([x(p.t), y(p.v)]);
    });
    if (series.length) out.push([x(end), y(series[series.length - 1].v)]);
    return out;
  };
  const cursorT = opts.cursorT ?? null;
  return {
    width,
    height,
    plot,
    cumulative: steps(cum, duration),
    received: received.length ? steps(received, Math.min(duration, Math.max(cursorT ?? 0, received[received.length - 1].t))) : [],
    bars: bins.map((b) => {
      const x0 = x(b.t0);
      const top = yb(b.bps);
      return { x: x0, y: top, w: Math.max(1, x(b.t1) - x0 - 1), h: plot.y1 - top, bps: b.bps };
    }),
    xTicks: xTicks.map((t) => ({ x: x(t), t })),
    yTicks: yTicks.map((v) => ({ y: y(v), bytes: v })),
    bwTicks: bwTicks.map((v) => ({ y: yb(v), bps: v })),
    cursor: cursorT === null ? null : x(Math.min(Math.max(cursorT, 0), duration)),
    maxBytes,
    maxBps,
    durationS: plan.duration_s,
  };
}

/** Bytes for an axis label with SI prefixes (kB = 1000 B, as bandwidth is quoted): 12500 → "12.5 kB". */
export function formatSiBytes(n: number): string {
  if (!Number.isFinite(n)) return '–';
  const a = Math.abs(n);
  if (a >= 1e6) return `${Number((n / 1e6).toPrecision(3))} MB`;
  if (a >= 1e3) return `${Number((n / 1e3).toPrecision(3))} kB`;
  return `${Math.round(n)} B`;
}
