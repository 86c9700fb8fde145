import { classColor } from '../core/classColors.js';
import type { StreamStatus } from '../core/EventStream.js';
import { formatCount, formatSig, formatTime } from '../core/format.js';
import { hasClip, type OpsEvent } from '../core/opsEvents.js';
import { el, replaceChildren } from './dom.js';

/** Rows drawn at most; older loaded events stay in memory and show again when filters narrow. */
export const MAX_ROWS = 500;
/** How long a live event's row stays highlighted, ms. */
const FRESH_MS = 4000;

export interface EventsTableHandlers {
  onSelect: (id: string) => void;
  onPlay: (event: OpsEvent) => void;
  /** "Plan a route to see it" (events with a map-local position); absent: no such action. */
  onRouteTo?: (event: OpsEvent) => void;
  onLoadMore: () => void;
  onToggleLive: () => void;
}

interface Row {
  tr: HTMLTableRowElement;
}

function cell(text: string, cls: string): HTMLTableCellElement {
  return el('td', { class: cls, text });
}

function streamText(s: StreamStatus): string {
  switch (s.state) {
    case 'open':
      return 'live';
    case 'connecting':
      return s.failures > 0 ? `connecting (attempt ${s.failures + 1})…` : 'connecting…';
    case 'retrying':
      return `reconnecting in ${Math.ceil((s.retryInMs ?? 0) / 1000)} s${s.error ? ` (${s.error})` : ''}`;
    case 'stopped':
      return 'paused';
    case 'failed':
      return `stopped: ${s.error ?? 'the server refused the stream'}`;
    default:
      return 'not connected';
  }
}

/**
 * The live events table, newest first: time, sensor, type, label (with its class colour),
 * confidence, CPM and µSv/h, source, and a play button for audio events with a clip. Rows are
 * kept by event id and moved, not rebuilt, so a busy stream does not lose clicks.
 */
export class EventsTable {
  readonly root: HTMLElement;
  private readonly body: HTMLTableSectionElement;
  private readonly count: HTMLElement;
  private readonly status: HTMLElement;
  private readonly toggle: HTMLButtonElement;
  private readonly more: HTMLButtonElement;
  private readonly error: HTMLElement;
  private readonly empty: HTMLElement;
  private readonly rows = new Map<string, Row>();
  private readonly fresh = new Map<string, number>();
  private selected: string | null = null;

  constructor(private readonly handlers: EventsTableHandlers, player: HTMLElement) {
    this.count = el('span', { id: 'events-count', class: 'muted' });
    this.status = el('span', { id: 'stream-status', class: 'stream-status', 'data-state': 'idle' });
    this.toggle = el('button', { id: 'stream-toggle', type: 'button', text: 'Pause live' });
    this.toggle.addEventListener('click', () => handlers.onToggleLive());
    this.more = el('button', { id: 'events-more', type: 'button', text: 'Load older events', hidden: true });
    this.more.addEventListener('click', () => handlers.onLoadMore());
    this.error = el('p', { id: 'events-error', class: 'error small', hidden: true });
    this.empty = el('p', { id: 'events-empty', class: 'muted', text: 'No events match the filters yet.', hidden: true });
    this.body = el('tbody', { id: 'events-body' });
    const head = el(
      'thead',
      {},
      el(
        'tr',
        {},
        ...['Time', 'Sensor', 'Type', 'Label', 'Confidence', 'CPM / µSv/h', 'Source', ''].map((t) => el('th', { text: t })),
      ),
    );
    const table = el('table', { id: 'events-table', class: 'events-table' }, head, this.body);
    table.addEventListener('click', (ev) => {
      const target = ev.target as HTMLElement;
      const tr = target.closest('tr[data-event-id]') as HTMLTableRowElement | null;
      if (!tr || target.closest('button')) return;
      handlers.onSelect(tr.dataset.eventId ?? '');
    });
    this.root = el(
      'section',
      { id: 'ops-events', class: 'ops-events' },
      el('div', { class: 'events-bar' }, el('h2', { text: 'Events' }), this.status, this.toggle, this.count),
      player,
      this.error,
      el('div', { class: 'events-scroll' }, table, this.empty, el('div', { class: 'events-more' }, this.more)),
    );
  }

  /** Mark events that arrived live (their rows flash for a few seconds). */
  markFresh(ids: readonly string[]): void {
    const until = Date.now() + FRESH_MS;
    for (const id of ids) this.fresh.set(id, until);
  }

  setStream(s: StreamStatus): void {
    this.status.dataset.state = s.state;
    this.status.textContent = streamText(s);
    this.toggle.textContent = s.state === 'stopped' || s.state === 'failed' ? 'Resume live' : 'Pause live';
  }

  setError(message: string | null): void {
    this.error.hidden = message === null;
    this.error.textContent = message ?? '';
  }

  /** Show that more pages exist (and whether one is loading). */
  setPaging(hasMore: boolean, loading: boolean): void {
    this.more.hidden = !hasMore && !loading;
    this.more.disabled = loading;
    this.more.textContent = loading ? 'Loading…' : 'Load older events';
  }

  /** Scroll to and highlight an event's row. */
  select(id: string | null): void {
    this.selected = id;
    for (const [rid, row] of this.rows) row.tr.classList.toggle('selected', rid === id);
    if (id) this.rows.get(id)?.tr.scrollIntoView({ block: 'nearest' });
  }

  /** @param events newest first; the first MAX_ROWS are drawn. */
  render(events: readonly OpsEvent[], total: number): void {
    const now = Date.now();
    const shown = events.slice(0, MAX_ROWS);
    const seen = new Set<string>();
    shown.forEach((e, index) => {
      seen.add(e.id);
      let row = this.rows.get(e.id);
      if (!row) {
        row = { tr: this.createRow(e) };
        this.rows.set(e.id, row);
      }
      const until = this.fresh.get(e.id);
      const isFresh = until !== undefined && until > now;
      if (until !== undefined && !isFresh) this.fresh.delete(e.id);
      row.tr.classList.toggle('fresh', isFresh);
      row.tr.classList.toggle('selected', e.id === this.selected);
      if (this.body.children[index] !== row.tr) this.body.insertBefore(row.tr, this.body.children[index] ?? null);
    });
    for (const [id, row] of this.rows) {
      if (!seen.has(id)) {
        row.tr.remove();
        this.rows.delete(id);
      }
    }
    this.empty.hidden = shown.length > 0;
    this.count.textContent =
      total > shown.length
        ? `${formatCount(shown.length)} of ${formatCount(total)} loaded events shown`
        : `${formatCount(total)} event${total === 1 ? '' : 's'}`;
    this.count.dataset.count = String(shown.length);
  }

  /** True while some row is still highlighted as fresh (the caller renders again later to clear it). */
  get hasFresh(): boolean {
    return this.fresh.size > 0;
  }

  private createRow(e: OpsEvent): HTMLTableRowElement {
    const label = el('td', { class: 'c-label' });
    if (e.label) {
      label.append(el('span', { class: 'class-chip', style: `background:${classColor(e.label)}` }), e.label);
    } else {
      label.textContent = '–';
    }
    const dose = e.cpm !== null ? `${formatSig(e.cpm)} / ${formatSig(e.usv_h)}` : '–';
    const source =
      e.source === 'audio' && e.onset_s !== null
        ? `audio @ ${e.onset_s.toFixed(1)}–${(e.offset_s ?? e.onset_s).toFixed(1)} s`
        : e.source;
    const play = el('td', { class: 'c-play' });
    const playable = hasClip(e);
    if (playable) {
      const b = el('button', { type: 'button', class: 'play-clip', title: 'Play the audio clip', text: '▶ play' });
      b.addEventListener('click', () => this.handlers.onPlay(e));
      play.append(b);
    }
    if (this.handlers.onRouteTo && e.position !== null && 'x' in e.position) {
      const r = el('button', { type: 'button', class: 'route-to', title: 'Plan a route to a cell that sees where it happened', text: 'plan a route to see it' });
      r.addEventListener('click', () => this.handlers.onRouteTo?.(e));
      play.append(r);
    }
    const time = cell(formatTime(e.time), 'c-time');
    time.title = e.time;
    time.dataset.time = e.time;
    const tr = el(
      'tr',
      {
        class: 'event-row',
        'data-event-id': e.id,
        'data-seq': e.seq,
        'data-sensor-id': e.sensor_id,
        'data-source': e.source,
        'data-type': e.type,
        'data-label': e.label ?? '',
        'data-confidence': e.confidence ?? '',
        'data-report-id': e.report_id ?? undefined,
        'data-clip': playable ? (e.clip_id ?? 'url') : undefined,
      },
      time,
      cell(e.sensor_id, 'c-sensor'),
      cell(e.type === 'acoustic_event' ? 'acoustic' : 'radiation', 'c-type'),
      label,
      cell(e.confidence !== null ? e.confidence.toFixed(2) : '–', 'c-confidence'),
      cell(dose, 'c-dose'),
      cell(source, 'c-source'),
      play,
    );
    return tr;
  }

  /** Drop every row (after the filters changed). */
  reset(): void {
    replaceChildren(this.body);
    this.rows.clear();
    this.fresh.clear();
  }
}
