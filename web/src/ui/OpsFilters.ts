import { emptyFilters, parseLabels, type EventFilters } from '../core/opsEvents.js';
import type { EventSource, ReportType } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

const DEBOUNCE_MS = 300;

/** `datetime-local` value (the viewer's time zone) → RFC 3339 UTC, or null when empty or invalid. */
export function localInputToIso(value: string): string | null {
  if (value.trim() === '') return null;
  const t = new Date(value);
  return Number.isNaN(t.getTime()) ? null : t.toISOString();
}

/** A time → the `datetime-local` value showing it in the viewer's time zone (seconds kept). */
export function isoToLocalInput(ms: number): string {
  const d = new Date(ms);
  const p = (n: number) => String(n).padStart(2, '0');
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())}T${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

/**
 * The events filters: label(s), minimum confidence, sensor, source, type and time range. They
 * go into the `GET /api/events` query and are applied to the live stream in the browser.
 */
export class OpsFilters {
  readonly root: HTMLElement;
  private readonly label: HTMLInputElement;
  private readonly labels: HTMLDataListElement;
  private readonly minConf: HTMLInputElement;
  private readonly sensor: HTMLSelectElement;
  private readonly source: HTMLSelectElement;
  private readonly type: HTMLSelectElement;
  private readonly since: HTMLInputElement;
  private readonly until: HTMLInputElement;
  private readonly problem: HTMLElement;
  private timer: number | null = null;
  private last: EventFilters = emptyFilters();

  constructor(private readonly onChange: (filters: EventFilters) => void) {
    this.labels = el('datalist', { id: 'known-labels' });
    this.label = el('input', { id: 'filter-label', type: 'text', list: 'known-labels', placeholder: 'any (e.g. siren, car_horn)', autocomplete: 'off' });
    this.minConf = el('input', { id: 'filter-min-confidence', type: 'number', min: 0, max: 1, step: 0.05, placeholder: 'any' });
    this.sensor = el('select', { id: 'filter-sensor' }, el('option', { value: '', text: 'any sensor' }));
    this.source = el(
      'select',
      { id: 'filter-source' },
      el('option', { value: '', text: 'any source' }),
      el('option', { value: 'report', text: 'report' }),
      el('option', { value: 'audio', text: 'audio' }),
    );
    this.type = el(
      'select',
      { id: 'filter-type' },
      el('option', { value: '', text: 'any type' }),
      el('option', { value: 'acoustic_event', text: 'acoustic events' }),
      el('option', { value: 'radiation', text: 'radiation' }),
    );
    this.since = el('input', { id: 'filter-since', type: 'datetime-local', step: 1 });
    this.until = el('input', { id: 'filter-until', type: 'datetime-local', step: 1 });
    this.problem = el('p', { id: 'filter-problem', class: 'error small', hidden: true });

    const range = (label: string, hours: number | null) => {
      const b = el('button', { type: 'button', class: 'range', 'data-range-h': hours ?? 'all', text: label });
      b.addEventListener('click', () => {
        this.since.value = hours === null ? '' : isoToLocalInput(Date.now() - hours * 3_600_000);
        this.until.value = '';
        this.emit(true);
      });
      return b;
    };
    const clear = el('button', { id: 'filter-clear', type: 'button', text: 'Clear filters' });
    clear.addEventListener('click', () => {
      for (const i of [this.label, this.minConf, this.since, this.until]) i.value = '';
      for (const s of [this.sensor, this.source, this.type]) s.value = '';
      this.emit(true);
    });

    for (const i of [this.label, this.minConf]) i.addEventListener('input', () => this.emit(false));
    for (const i of [this.sensor, this.source, this.type, this.since, this.until]) i.addEventListener('change', () => this.emit(true));
    for (const i of [this.label, this.minConf]) i.addEventListener('change', () => this.emit(true));

    const field = (text: string, id: string, ...inputs: HTMLElement[]) =>
      el('div', { class: 'filter-field' }, el('label', { for: id, text }), ...inputs);
    this.root = el(
      'section',
      { id: 'ops-filters', class: 'panel' },
      el('h2', { text: 'Filters' }),
      el(
        'div',
        { class: 'filter-grid' },
        field('Label', 'filter-label', this.label, this.labels),
        field('Min confidence', 'filter-min-confidence', this.minConf),
        field('Sensor', 'filter-sensor', this.sensor),
        field('Source', 'filter-source', this.source),
        field('Type', 'filter-type', this.type),
        field('From', 'filter-since', this.since),
        field('Until', 'filter-until', this.until),
      ),
      el('div', { class: 'filter-actions' }, range('Last hour', 1), range('24 h', 24), range('All time', null), clear),
      this.problem,
    );
  }

  get filters(): EventFilters {
    return this.last;
  }

  /** Offer these sensors in the sensor selector (keeps the choice). */
  setSensors(ids: readonly string[]): void {
    const current = this.sensor.value;
    const have = [...this.sensor.options].slice(1).map((o) => o.value);
    const want = [...ids].sort();
    if (current && !want.includes(current)) want.push(current);
    if (have.length === want.length && have.every((v, i) => v === want[i])) return;
    replaceChildren(this.sensor, el('option', { value: '', text: 'any sensor' }), ...want.map((id) => el('option', { value: id, text: id })));
    this.sensor.value = current;
  }

  /** Offer these labels as completions of the label field. */
  setLabels(labels: readonly string[]): void {
    const want = [...labels].sort();
    const have = [...this.labels.options].map((o) => o.value);
    if (have.length === want.length && have.every((v, i) => v === want[i])) return;
    replaceChildren(this.labels, ...want.map((l) => el('option', { value: l })));
  }

  /** Choose one sensor (a click in the sensor panel) and apply. */
  selectSensor(id: string | null): void {
    if (id !== null && ![...this.sensor.options].some((o) => o.value === id)) this.sensor.append(el('option', { value: id, text: id }));
    this.sensor.value = id ?? '';
    this.emit(true);
  }

  private read(): EventFilters | string {
    const f = emptyFilters();
    f.labels = parseLabels(this.label.value);
    const mc = this.minConf.value.trim();
    if (mc !== '') {
      const v = Number(mc);
      if (!Number.isFinite(v) || v < 0 || v > 1) return 'Min confidence must be a number from 0 to 1.';
      f.minConfidence = v;
    }
    if (this.sensor.value) f.sensorIds = [this.sensor.value];
    if (this.source.value) f.sources = [this.source.value as EventSource];
    if (this.type.value) f.types = [this.type.value as ReportType];
    if (this.since.value && localInputToIso(this.since.value) === null) return 'The "From" time is not a valid time.';
    if (this.until.value && localInputToIso(this.until.value) === null) return 'The "Until" time is not a valid time.';
    f.since = localInputToIso(this.since.value);
    f.until = localInputToIso(this.until.value);
    if (f.since !== null && f.until !== null && Date.parse(f.until) <= Date.parse(f.since)) {
      return '"Until" must be later than "From".';
    }
    return f;
  }

  private emit(now: boolean): void {
    if (this.timer !== null) window.clearTimeout(this.timer);
    this.timer = null;
    const go = () => {
      this.timer = null;
      const f = this.read();
      this.problem.hidden = typeof f !== 'string';
      if (typeof f === 'string') {
        this.problem.textContent = f;
        return;
      }
      this.last = f;
      this.onChange(f);
    };
    if (now) go();
    else this.timer = window.setTimeout(go, DEBOUNCE_MS);
  }
}
