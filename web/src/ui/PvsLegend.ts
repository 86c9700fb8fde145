import { formatSig } from '../core/format.js';
import { metresEquivalent, pvsGradientCss, pvsNorm, pvsTicks } from '../core/pvs.js';
import { el, replaceChildren } from './dom.js';

export interface PvsLegendInput {
  cellId: number;
  /** the colour map's range, 1/m */
  range: [number, number];
  /** [fine_l, medium_l] of the LOD route, 1/m */
  thresholds: [number, number];
  /** PVS triangles coloured */
  faces: number;
}

function metres(l: number): string {
  const m = metresEquivalent(l);
  if (!Number.isFinite(m)) return '∞';
  return m >= 1000 ? `${formatSig(m / 1000, 3)} km` : `${formatSig(m, 3)} m`;
}

/** A tick value in 1/m: decimals down to 0.001, powers of ten below. */
function perMetre(l: number): string {
  return l >= 0.001 || l <= 0 ? formatSig(l, 3) : `1e${Math.round(Math.log10(l))}`;
}

/**
 * The heat legend of a selected cell's PVS over the 3D view's lower right corner: the log colour
 * map of L(φ,d) = cos φ / d with decade ticks in 1/m and, under them, the same values as the
 * distance 1/L at which a surface seen head-on has them; the LOD thresholds are marked.
 */
export class PvsLegend {
  readonly root: HTMLElement;
  private readonly body: HTMLElement;

  constructor() {
    this.body = el('div', { class: 'pvs-legend-body' });
    this.root = el('div', { id: 'pvs-legend', class: 'ops-legend pvs-legend maps-only', hidden: true }, this.body);
  }

  render(s: PvsLegendInput | null): void {
    this.root.hidden = s === null;
    if (!s) {
      for (const k of ['cellId', 'lo', 'hi', 'fine', 'medium']) delete this.root.dataset[k];
      return;
    }
    const [lo, hi] = s.range;
    const [fine, medium] = s.thresholds;
    Object.assign(this.root.dataset, { cellId: String(s.cellId), lo: String(lo), hi: String(hi), fine: String(fine), medium: String(medium) });
    const pos = (l: number): string => `${(pvsNorm(l, lo, hi) * 100).toFixed(2)}%`;
    const ticks = pvsTicks(lo, hi);
    const marker = (level: 'fine' | 'medium', l: number): HTMLElement =>
      el('span', { class: `pvs-threshold pvs-threshold-${level}`, 'data-level': level, 'data-value': l, style: `left:${pos(l)}`, title: `${level} at L ≥ ${l} /m (within ${metres(l)} head-on)` });
    replaceChildren(
      this.body,
      el('h3', { text: `PVS of cell ${s.cellId}: L(φ,d) = cos φ / d` }),
      el('p', { class: 'muted small', text: 'largest over the cell, log scale; each face coloured' }),
      el('div', { class: 'pvs-bar-wrap' }, el('div', { class: 'heat-bar pvs-bar', style: `background:${pvsGradientCss()}` }), marker('medium', medium), marker('fine', fine)),
      el('div', { class: 'heat-ticks pvs-ticks-l' }, ...ticks.map((t) => el('span', { 'data-value': t, style: `left:${pos(t)}`, text: perMetre(t) }))),
      el('div', { class: 'heat-ticks muted pvs-ticks-m' }, ...ticks.map((t) => el('span', { 'data-value': metresEquivalent(t), style: `left:${pos(t)}`, text: metres(t) }))),
      el('p', { class: 'muted small', text: 'upper: 1/m · lower: the distance of a surface seen head-on' }),
      el(
        'ul',
        { class: 'legend-list pvs-levels' },
        el('li', { 'data-level': 'fine', 'data-value': fine, text: `fine: L ≥ ${formatSig(fine, 3)} /m (${metres(fine)})` }),
        el('li', { 'data-level': 'medium', 'data-value': medium, text: `medium: L ≥ ${formatSig(medium, 3)} /m (${metres(medium)})` }),
      ),
    );
  }
}
