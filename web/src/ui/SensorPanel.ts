import { SENSOR_KIND_COLORS } from '../core/classColors.js';
import { formatAge, formatCount, formatTime, formatVec3 } from '../core/format.js';
import { DEFAULT_STALE_MINUTES, formatBattery, sensorHealth, type SensorHealth } from '../core/sensorStatus.js';
import type { SensorPublic } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

interface Row {
  li: HTMLLIElement;
  health: HTMLElement;
  last: HTMLElement;
  received: HTMLElement;
  battery: HTMLElement;
  reports: HTMLElement;
  where: HTMLElement;
  kind: HTMLElement;
}

const HEALTH_TEXT: Record<SensorHealth, string> = { ok: 'reporting', stale: 'stale', silent: 'no reports' };

function where(s: SensorPublic, mapId: string | null, mapName: string | null): string {
  const p = s.position as unknown as Record<string, number>;
  if (s.frame === 'wgs84') return `WGS 84 ${p.lat.toFixed(5)}°, ${p.lon.toFixed(5)}°, ${p.alt.toFixed(1)} m`;
  const on = s.map_id === null ? 'map-local (map deleted)' : s.map_id === mapId ? `on ${mapName ?? s.map_id}` : `on map ${s.map_id}`;
  return `${on} (${formatVec3([p.x, p.y, p.z])})`;
}

/**
 * Each sensor's status: kind, last report time (and how long ago), when the server last heard
 * from it, battery, reports accepted and position. Sensors without a report in the last N minutes
 * are highlighted as stale.
 */
export class SensorPanel {
  readonly root: HTMLElement;
  private readonly list: HTMLUListElement;
  private readonly empty: HTMLElement;
  private readonly summary: HTMLElement;
  private readonly error: HTMLElement;
  private readonly staleInput: HTMLInputElement;
  private readonly rows = new Map<string, Row>();
  private staleMinutes = DEFAULT_STALE_MINUTES;
  private counts = { ok: 0, stale: 0, silent: 0 };

  constructor(
    private readonly onSensorClick: (id: string) => void,
    private readonly onStaleMinutes: (minutes: number) => void,
  ) {
    this.staleInput = el('input', { id: 'stale-minutes', type: 'number', min: 1, max: 10080, step: 1, value: DEFAULT_STALE_MINUTES });
    this.staleInput.addEventListener('change', () => {
      const v = Number(this.staleInput.value);
      if (Number.isFinite(v) && v >= 1) {
        this.staleMinutes = v;
        this.onStaleMinutes(v);
      } else {
        this.staleInput.value = String(this.staleMinutes);
      }
    });
    this.list = el('ul', { id: 'sensor-list', class: 'sensor-list' });
    this.empty = el('p', { id: 'sensor-list-empty', class: 'muted', text: 'No sensors registered (POST /api/sensors).' });
    this.summary = el('p', { id: 'sensor-summary', class: 'muted small' });
    this.error = el('p', { id: 'sensor-error', class: 'error small', hidden: true });
    this.root = el(
      'section',
      { id: 'sensor-panel', class: 'panel' },
      el('h2', { text: 'Sensors' }),
      el('div', { class: 'stale-line' }, el('label', { for: 'stale-minutes', text: 'Stale after no report for' }), this.staleInput, el('span', { class: 'muted', text: 'min' })),
      this.summary,
      this.error,
      this.empty,
      this.list,
    );
  }

  get staleWindowMinutes(): number {
    return this.staleMinutes;
  }

  /** How many sensors are reporting, stale and silent, as last rendered. */
  get healthCounts(): { ok: number; stale: number; silent: number } {
    return { ...this.counts };
  }

  setError(message: string | null): void {
    this.error.hidden = message === null;
    this.error.textContent = message ?? '';
  }

  render(sensors: readonly SensorPublic[], nowMs: number, mapId: string | null, mapName: string | null): void {
    this.empty.hidden = sensors.length > 0;
    const seen = new Set<string>();
    const counts = { ok: 0, stale: 0, silent: 0 };
    sensors.forEach((s, index) => {
      seen.add(s.id);
      let row = this.rows.get(s.id);
      if (!row) {
        row = this.createRow(s.id);
        this.rows.set(s.id, row);
      }
      const health = sensorHealth(s, nowMs, this.staleMinutes);
      counts[health] += 1;
      this.update(row, s, health, nowMs, mapId, mapName);
      if (this.list.children[index] !== row.li) this.list.insertBefore(row.li, this.list.children[index] ?? null);
    });
    for (const [id, row] of this.rows) {
      if (!seen.has(id)) {
        row.li.remove();
        this.rows.delete(id);
      }
    }
    this.counts = counts;
    this.summary.textContent =
      sensors.length === 0 ? '' : `${counts.ok} reporting · ${counts.stale} stale · ${counts.silent} without reports`;
  }

  private createRow(id: string): Row {
    const kind = el('span', { class: 'kind-dot' });
    const health = el('span', { class: 'badge sensor-health' });
    const name = el('button', { type: 'button', class: 'sensor-name link', text: id, title: 'Show only this sensor’s events' });
    name.addEventListener('click', () => this.onSensorClick(id));
    const last = el('span', { class: 'last-report' });
    const received = el('span', { class: 'last-received muted' });
    const battery = el('span', { class: 'battery' });
    const reports = el('span', { class: 'report-count' });
    const whereEl = el('div', { class: 'sensor-where muted' });
    const li = el(
      'li',
      { class: 'sensor-item', 'data-sensor-id': id },
      el('div', { class: 'sensor-head' }, kind, name, health),
      el('div', { class: 'sensor-line' }, el('span', { class: 'muted', text: 'last report ' }), last),
      el('div', { class: 'sensor-line' }, el('span', { class: 'muted', text: 'heard ' }), received),
      el(
        'div',
        { class: 'sensor-line' },
        el('span', { class: 'muted', text: 'battery ' }),
        battery,
        el('span', { class: 'muted', text: ' · reports ' }),
        reports,
      ),
      whereEl,
    );
    return { li, health, last, received, battery, reports, where: whereEl, kind };
  }

  private update(row: Row, s: SensorPublic, health: SensorHealth, nowMs: number, mapId: string | null, mapName: string | null): void {
    row.li.dataset.health = health;
    row.li.dataset.kind = s.kind;
    row.li.classList.toggle('stale', health !== 'ok');
    row.kind.style.background = SENSOR_KIND_COLORS[s.kind];
    row.kind.title = s.kind;
    row.health.textContent = `${s.kind} · ${HEALTH_TEXT[health]}`;
    row.health.className = `badge sensor-health health-${health}`;
    const t = s.status.last_report_time;
    row.last.dataset.time = t ?? '';
    replaceChildren(row.last, t ? `${formatTime(t)} (${formatAge(t, nowMs)})` : 'never');
    row.last.title = t ?? '';
    const r = s.status.last_received_at;
    row.received.textContent = r ? formatAge(r, nowMs) : 'never';
    row.received.title = r ?? '';
    row.battery.textContent = formatBattery(s);
    row.battery.title = s.status.battery_time ? `reported ${s.status.battery_time}` : '';
    row.reports.textContent = formatCount(s.status.reports);
    row.reports.dataset.count = String(s.status.reports);
    row.where.textContent = where(s, mapId, mapName);
  }
}
