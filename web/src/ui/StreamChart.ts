import { chartLayout, formatSiBytes, type ChartLayout, type SeriesPoint } from '../core/streamChart.js';
import type { StreamPlan } from '../core/types.js';
import { el } from './dom.js';

const CUMULATIVE = '#ffd23f';
const RECEIVED = '#ff4fd8';
const BARS = 'rgba(78, 168, 255, 0.55)';
const AXIS = '#8a949e';
const GRID = 'rgba(138, 148, 158, 0.18)';

/**
 * The stream plan's chart on a canvas: cumulative bytes over flight time (yellow step line, left
 * axis), bandwidth per time bin (blue bars, right axis, kB/s), and during a fly-through the bytes
 * received so far (magenta) with a time cursor. Drawn with the 2D context, no chart library.
 */
export class StreamChart {
  readonly root: HTMLElement;
  readonly canvas: HTMLCanvasElement;
  private plan: StreamPlan | null = null;
  private received: SeriesPoint[] = [];
  private cursorT: number | null = null;
  private last: ChartLayout | null = null;

  constructor() {
    this.canvas = el('canvas', { id: 'mission-chart', width: 320, height: 170 });
    const legend = el(
      'p',
      { class: 'muted small chart-legend' },
      el('span', { class: 'swatch pin', style: `background:${CUMULATIVE}` }),
      ' cumulative bytes (plan) ',
      el('span', { class: 'swatch pin', style: `background:${RECEIVED}` }),
      ' received ',
      el('span', { class: 'swatch pin', style: 'background:#4ea8ff' }),
      ' kB/s (right axis)',
    );
    this.root = el('div', { id: 'mission-chart-box', hidden: true }, this.canvas, legend);
  }

  /** What the chart shows now (null before a plan). */
  get layout(): ChartLayout | null {
    return this.last;
  }

  setPlan(plan: StreamPlan | null): void {
    this.plan = plan;
    this.received = [];
    this.cursorT = null;
    this.root.hidden = plan === null;
    this.draw();
  }

  /** The fly-through's progress: cumulative bytes received by flight time, and the time now. */
  setProgress(received: readonly SeriesPoint[], cursorT: number | null): void {
    this.received = [...received];
    this.cursorT = cursorT;
    this.draw();
  }

  private draw(): void {
    const ctx = this.canvas.getContext('2d');
    const plan = this.plan;
    if (!ctx || !plan) {
      this.last = null;
      return;
    }
    const dpr = Math.min(window.devicePixelRatio || 1, 2);
    const cssW = this.canvas.clientWidth || 320;
    const cssH = this.canvas.clientHeight || 170;
    if (this.canvas.width !== Math.round(cssW * dpr) || this.canvas.height !== Math.round(cssH * dpr)) {
      this.canvas.width = Math.round(cssW * dpr);
      this.canvas.height = Math.round(cssH * dpr);
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const L = chartLayout(plan, cssW, cssH, { received: this.received, cursorT: this.cursorT, margin: { left: 48, right: 44, top: 8, bottom: 22 } });
    this.last = L;
    const { plot } = L;
    ctx.clearRect(0, 0, cssW, cssH);
    ctx.font = '10px system-ui, sans-serif';
    ctx.lineWidth = 1;
    // grid and left axis (bytes)
    ctx.fillStyle = AXIS;
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    for (const t of L.yTicks) {
      ctx.strokeStyle = GRID;
      ctx.beginPath();
      ctx.moveTo(plot.x0, t.y);
      ctx.lineTo(plot.x1, t.y);
      ctx.stroke();
      ctx.fillText(formatSiBytes(t.bytes), plot.x0 - 4, t.y);
    }
    ctx.textAlign = 'left';
    for (const t of L.bwTicks) ctx.fillText(`${Number((t.bps / 1000).toPrecision(3))}`, plot.x1 + 4, t.y);
    ctx.textAlign = 'center';
    ctx.textBaseline = 'top';
    for (const t of L.xTicks) ctx.fillText(`${Number(t.t.toPrecision(4))} s`, t.x, plot.y1 + 4);
    // bandwidth bars
    ctx.fillStyle = BARS;
    for (const b of L.bars) if (b.h > 0) ctx.fillRect(b.x, b.y, b.w, b.h);
    const strokeSteps = (pts: Array<[number, number]>, color: string, width: number): void => {
      if (pts.length < 2) return;
      ctx.strokeStyle = color;
      ctx.lineWidth = width;
      ctx.beginPath();
      ctx.moveTo(pts[0][0], pts[0][1]);
      for (const [x, y] of pts.slice(1)) ctx.lineTo(x, y);
      ctx.stroke();
    };
    strokeSteps(L.cumulative, CUMULATIVE, 2);
    strokeSteps(L.received, RECEIVED, 1.5);
    if (L.cursor !== null) {
      ctx.strokeStyle = RECEIVED;
      ctx.lineWidth = 1;
      ctx.setLineDash([3, 3]);
      ctx.beginPath();
      ctx.moveTo(L.cursor, plot.y0);
      ctx.lineTo(L.cursor, plot.y1);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.strokeStyle = AXIS;
    ctx.lineWidth = 1;
    ctx.strokeRect(plot.x0, plot.y0, plot.x1 - plot.x0, plot.y1 - plot.y0);
  }
}
