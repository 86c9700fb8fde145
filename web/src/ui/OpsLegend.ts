import { BGEIGIE_CPM_PER_USV_H } from '../core/types.js';
import { classColor, SENSOR_KIND_COLORS, STALE_SENSOR_COLOR } from '../core/classColors.js';
import { formatCount, formatSig } from '../core/format.js';
import { decadeTicks, heatRamp } from '../core/heat.js';
import { el, replaceChildren } from './dom.js';

export interface LegendInput {
  /** Classes of the events on the map with their counts, most frequent first. */
  classes: readonly { label: string | null; count: number }[];
  /** Events drawn as markers, and matching events that have no place on this map. */
  eventMarkers: number;
  unplaced: number;
  /** The heat layer's log range (CPM) and the readings in it; null without readings. */
  heat: { lo: number; hi: number; readings: number; cpmPerUsvH: number } | null;
  sensorsOnMap: number;
}

function gradient(): string {
  const stops: string[] = [];
  for (let i = 0; i <= 10; i += 1) {
    const [r, g, b] = heatRamp(i / 10);
    stops.push(`rgb(${Math.round(r * 255)}, ${Math.round(g * 255)}, ${Math.round(b * 255)}) ${i * 10}%`);
  }
  return `linear-gradient(to right, ${stops.join(', ')})`;
}

/** The map legend over the 3D view: event classes, sensor kinds and the radiation colour scale. */
export class OpsLegend {
  readonly root: HTMLElement;
  private readonly classes: HTMLElement;
  private readonly note: HTMLElement;
  private readonly heat: HTMLElement;

  constructor() {
    this.classes = el('ul', { id: 'legend-classes', class: 'legend-list' });
    this.note = el('p', { id: 'legend-note', class: 'muted small' });
    this.heat = el('div', { id: 'legend-heat' });
    const kinds = el(
      'ul',
      { class: 'legend-list' },
      ...Object.entries(SENSOR_KIND_COLORS).map(([k, c]) => el('li', {}, el('span', { class: 'swatch pin', style: `background:${c}` }), k)),
      el('li', { class: 'legend-stale' }, el('span', { class: 'swatch pin', style: `background:${STALE_SENSOR_COLOR}` }), 'stale / silent'),
    );
    this.root = el(
      'div',
      { id: 'ops-legend', class: 'ops-legend' },
      el('h3', { text: 'Events by class' }),
      this.classes,
      this.note,
      el('h3', { text: 'Sensors' }),
      kinds,
      this.heat,
    );
  }

  render(s: LegendInput): void {
    replaceChildren(
      this.classes,
      ...s.classes.map((c) =>
        el(
          'li',
          { 'data-label': c.label ?? '' },
          el('span', { class: 'swatch', style: `background:${classColor(c.label)}` }),
          c.label ?? 'unlabelled',
          el('span', { class: 'muted', text: ` ${formatCount(c.count)}` }),
        ),
      ),
    );
    if (s.classes.length === 0) this.classes.append(el('li', { class: 'muted', text: 'no acoustic events shown' }));
    this.note.textContent = s.unplaced > 0 ? `${formatCount(s.unplaced)} matching events have no position on this map` : '';
    this.note.hidden = s.unplaced === 0;
    if (!s.heat) {
      replaceChildren(this.heat, el('h3', { text: 'Radiation' }), el('p', { class: 'muted small', text: 'no readings on this map' }));
      return;
    }
    const { lo, hi, readings, cpmPerUsvH } = s.heat;
    const ticks = decadeTicks(lo, hi);
    const span = Math.log(hi / lo);
    replaceChildren(
      this.heat,
      el('h3', { text: `Radiation · ${formatCount(readings)} reading${readings === 1 ? '' : 's'}` }),
      el('p', { class: 'muted small legend-unit', text: 'CPM (log scale), dose rate 1 m above ground' }),
      el('div', { class: 'heat-bar', style: `background:${gradient()}` }),
      el(
        'div',
        { class: 'heat-ticks' },
        ...ticks.map((t) =>
          el('span', { style: `left:${(Math.log(t / lo) / span) * 100}%`, text: formatCount(t) }),
        ),
      ),
      el(
        'div',
        { class: 'heat-ticks muted' },
        ...ticks.map((t) => el('span', { style: `left:${(Math.log(t / lo) / span) * 100}%`, text: formatSig(t / cpmPerUsvH, 2) })),
      ),
      el('p', {
        class: 'muted small',
        text: `µSv/h at ${formatSig(cpmPerUsvH)} CPM per µSv/h${cpmPerUsvH === BGEIGIE_CPM_PER_USV_H ? ' (bGeigie)' : ''}`,
      }),
    );
  }
}
