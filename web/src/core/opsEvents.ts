/** Events as the ops dashboard keeps them: filters, query strings, ordering and the event log. */
import type { EventOrder, EventPublic, EventSource, ReportType } from './types.js';

/**
 * An event as the dashboard reads it. `clip_url`, when the server sends it, is where the audio
 * clip of a `source: "audio"` event can be fetched (a path under the API, or an absolute URL).
 */
export type OpsEvent = EventPublic & { clip_url?: string | null };

/** The filters of the events table; empty lists and nulls mean "any". */
export interface EventFilters {
  labels: string[];
  /** Keep events whose confidence is at least this; events without one drop out. */
  minConfidence: number | null;
  sensorIds: string[];
  sources: EventSource[];
  types: ReportType[];
  /** RFC 3339; inclusive. */
  since: string | null;
  /** RFC 3339; exclusive. */
  until: string | null;
}

export function emptyFilters(): EventFilters {
  return { labels: [], minConfidence: null, sensorIds: [], sources: [], types: [], since: null, until: null };
}

export function filtersEqual(a: EventFilters, b: EventFilters): boolean {
  const same = (x: readonly string[], y: readonly string[]) => x.length === y.length && x.every((v, i) => v === y[i]);
  return (
    same(a.labels, b.labels) &&
    same(a.sensorIds, b.sensorIds) &&
    same(a.sources, b.sources) &&
    same(a.types, b.types) &&
    a.minConfidence === b.minConfidence &&
    a.since === b.since &&
    a.until === b.until
  );
}

/** "siren, car_horn  dog_bark" → ["siren", "car_horn", "dog_bark"] (commas or blanks separate; duplicates dropped). */
export function parseLabels(text: string): string[] {
  const out: string[] = [];
  for (const part of text.split(/[\s,]+/)) {
    const t = part.trim();
    if (t.length > 0 && !out.includes(t)) out.push(t);
  }
  return out;
}

/**
 * Microseconds since the epoch of an RFC 3339 time, exactly (Date.parse keeps only milliseconds,
 * and the server orders by microseconds).
 *
 * @returns NaN when `iso` is not a time.
 */
export function timeKeyUs(iso: string): number {
  const m = /^(.*T\d{2}:\d{2}:\d{2})(?:\.(\d+))?(Z|[+-]\d{2}:\d{2})$/i.exec(iso.trim());
  if (!m) return Number.NaN;
  const ms = Date.parse(`${m[1]}${m[3].toUpperCase()}`);
  if (!Number.isFinite(ms)) return Number.NaN;
  const frac = (m[2] ?? '').slice(0, 6).padEnd(6, '0');
  return ms * 1000 + Number(frac);
}

/** The `GET /api/events` query for a page: `?order=desc&limit=100&label=siren&…` (the filters repeat a parameter per value). */
export function eventsQuery(f: EventFilters, page: { limit: number; order: EventOrder; cursor?: string | null }): string {
  const q = new URLSearchParams();
  q.set('order', page.order);
  q.set('limit', String(page.limit));
  for (const v of f.labels) q.append('label', v);
  for (const v of f.sensorIds) q.append('sensor_id', v);
  for (const v of f.sources) q.append('source', v);
  for (const v of f.types) q.append('type', v);
  if (f.minConfidence !== null) q.set('min_confidence', String(f.minConfidence));
  if (f.since !== null) q.set('since', f.since);
  if (f.until !== null) q.set('until', f.until);
  if (page.cursor) q.set('cursor', page.cursor);
  return `?${q.toString()}`;
}

/** The same test the server applies to `GET /api/events`, for the live events of the stream. */
export function matchesFilters(e: EventPublic, f: EventFilters): boolean {
  if (f.labels.length > 0 && (e.label === null || !f.labels.includes(e.label))) return false;
  if (f.sensorIds.length > 0 && !f.sensorIds.includes(e.sensor_id)) return false;
  if (f.sources.length > 0 && !f.sources.includes(e.source)) return false;
  if (f.types.length > 0 && !f.types.includes(e.type)) return false;
  if (f.minConfidence !== null && (e.confidence === null || !(e.confidence >= f.minConfidence))) return false;
  if (f.since !== null || f.until !== null) {
    const t = timeKeyUs(e.time);
    if (f.since !== null && !(t >= timeKeyUs(f.since))) return false;
    if (f.until !== null && !(t < timeKeyUs(f.until))) return false;
  }
  return true;
}

/**
 * The filters of the heat layer: the radiation readings of the table's sensors and time range
 * (a label, confidence or source filter would drop every reading, so those do not apply).
 */
export function heatFilters(f: EventFilters): EventFilters {
  return { ...emptyFilters(), types: ['radiation'], sensorIds: [...f.sensorIds], since: f.since, until: f.until };
}

/** Newest first by (time, id), the order of `GET /api/events?order=desc`. */
export function compareNewestFirst(a: EventPublic, b: EventPublic): number {
  const ta = timeKeyUs(a.time);
  const tb = timeKeyUs(b.time);
  if (ta !== tb) return tb - ta;
  return a.id < b.id ? 1 : a.id > b.id ? -1 : 0;
}

/** The clip URL an event names itself (`clip_url`), or null. */
export function clipUrlOf(e: OpsEvent): string | null {
  const url = e.clip_url;
  return typeof url === 'string' && url.trim().length > 0 ? url.trim() : null;
}

/**
 * Whether an event has an audio clip to play: it names a `clip_url`, or a `clip_id` whose
 * `GET /api/clips/{clip_id}` gives the `audio_url`. Reports have neither and get no play button.
 */
export function hasClip(e: OpsEvent): boolean {
  return clipUrlOf(e) !== null || (typeof e.clip_id === 'string' && e.clip_id.length > 0);
}

/**
 * The events the table shows, newest first by (time, id), each once (by id). Pages and live events
 * merge in any order; beyond `capacity` the oldest are dropped.
 */
export class EventLog {
  private list: OpsEvent[] = [];
  private readonly ids = new Set<string>();
  private version = 0;

  constructor(readonly capacity = 20000) {}

  /** Newest first. The array is replaced, not mutated, when the log changes. */
  get events(): readonly OpsEvent[] {
    return this.list;
  }

  get size(): number {
    return this.list.length;
  }

  /** Increases at every change (for cheap "did it change" checks). */
  get revision(): number {
    return this.version;
  }

  has(id: string): boolean {
    return this.ids.has(id);
  }

  clear(): void {
    if (this.list.length === 0) return;
    this.list = [];
    this.ids.clear();
    this.version += 1;
  }

  /** Add events not yet in the log; returns the ones added. */
  addAll(events: readonly OpsEvent[]): OpsEvent[] {
    const fresh: OpsEvent[] = [];
    for (const e of events) {
      if (this.ids.has(e.id)) continue;
      this.ids.add(e.id);
      fresh.push(e);
    }
    if (fresh.length === 0) return fresh;
    let next: OpsEvent[];
    if (fresh.length === 1) {
      next = this.list.slice();
      next.splice(this.insertionIndex(fresh[0]), 0, fresh[0]);
    } else {
      next = this.list.concat(fresh).sort(compareNewestFirst);
    }
    if (next.length > this.capacity) {
      for (const dropped of next.slice(this.capacity)) this.ids.delete(dropped.id);
      next = next.slice(0, this.capacity);
    }
    this.list = next;
    this.version += 1;
    return fresh.filter((e) => this.ids.has(e.id));
  }

  private insertionIndex(e: OpsEvent): number {
    let lo = 0;
    let hi = this.list.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (compareNewestFirst(this.list[mid], e) <= 0) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }
}
