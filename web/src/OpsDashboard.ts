import type { ApiClient } from './core/ApiClient.js';
import { ApiError } from './core/ApiError.js';
import { EventStream, type StreamStatus } from './core/EventStream.js';
import {
  EventLog,
  emptyFilters,
  filtersEqual,
  heatFilters,
  matchesFilters,
  type EventFilters,
  type OpsEvent,
} from './core/opsEvents.js';
import { eventPins, heatLayer, sensorPins, type EcefToLocal, type EventPin, type HeatLayerData, type SensorPin } from './core/opsView.js';
import type { EventPublic, MapPublic, SensorPublic } from './core/types.js';
import { ClipPlayer, type ClipInfo } from './ui/ClipPlayer.js';
import { el } from './ui/dom.js';
import { EventsTable, MAX_ROWS } from './ui/EventsTable.js';
import { OpsFilters } from './ui/OpsFilters.js';
import { OpsLegend } from './ui/OpsLegend.js';
import { SensorPanel } from './ui/SensorPanel.js';

/** Events per page of the table, and radiation readings fetched for the heat layer. */
export const PAGE_SIZE = 100;
export const HEAT_READINGS = 1000;
/** Sensor list refresh: periodically, and shortly after live events (their status changed). */
const SENSORS_POLL_MS = 10_000;
const SENSORS_AFTER_EVENT_MS = 300;
/** Ages and staleness are re-evaluated this often. */
const CLOCK_MS = 5000;
/** Load the first page without waiting longer than this for the stream to open. */
const OPEN_WAIT_MS = 1500;

export interface OpsSnapshot {
  started: boolean;
  stream: StreamStatus;
  /** Rows in the table now, events loaded (matching the filters) and whether older pages exist. */
  rows: number;
  loaded: number;
  hasMore: boolean;
  pagesLoaded: number;
  readings: number;
  sensors: number;
  health: { ok: number; stale: number; silent: number };
  staleMinutes: number;
  filters: EventFilters;
  selectedEventId: string | null;
  clip: ClipInfo;
  error: string | null;
}

export interface OpsOverlay {
  mapId: string;
  sensors: SensorPin[];
  events: EventPin[];
  heat: HeatLayerData | null;
}

function messageOf(err: unknown): string {
  if (err instanceof ApiError) return err.describe();
  return err instanceof Error ? err.message : String(err);
}

/**
 * The ops dashboard: live events (a page of `GET /api/events`, then the stream), filters, the
 * sensor status panel, the audio clip player, and what the 3D overlay and its legend show.
 */
export class OpsDashboard {
  readonly side: HTMLElement;
  readonly eventsSection: HTMLElement;
  readonly legendRoot: HTMLElement;

  private readonly api: ApiClient;
  private readonly onUnauthorized: (message: string) => void;
  private readonly onOverlayChange: () => void;
  private readonly filtersUi: OpsFilters;
  private readonly sensorsUi: SensorPanel;
  private readonly table: EventsTable;
  private readonly legend = new OpsLegend();
  private readonly player: ClipPlayer;

  private readonly log = new EventLog();
  private readonly readings = new EventLog(HEAT_READINGS * 5);
  private filters: EventFilters = emptyFilters();
  private sensors: SensorPublic[] = [];
  private labelsSeen = new Set<string>();
  private stream: EventStream | null = null;
  private started = false;
  private firstPageRequested = false;
  private pageGen = 0;
  private pagesLoaded = 0;
  private nextCursor: string | null = null;
  private loadingMore = false;
  private error: string | null = null;
  private selectedEventId: string | null = null;
  private map: MapPublic | null = null;
  private sensorsTimer: number | null = null;
  private sensorsSoon: number | null = null;
  private clock: number | null = null;
  private openWait: number | null = null;
  private renderQueued = false;
  private overlayCache: { key: string; value: OpsOverlay } | null = null;
  private heatCache: { key: string; value: HeatLayerData | null } | null = null;
  private dataRevision = 0;

  /**
   * @param onRouteTo "plan a route to see it" on an event row (absent: the rows offer no such action)
   */
  constructor(api: ApiClient, onUnauthorized: (message: string) => void, onOverlayChange: () => void, onRouteTo?: (e: OpsEvent) => void) {
    this.api = api;
    this.onUnauthorized = onUnauthorized;
    this.onOverlayChange = onOverlayChange;
    this.filtersUi = new OpsFilters((f) => this.setFilters(f));
    this.sensorsUi = new SensorPanel(
      (id) => this.filtersUi.selectSensor(this.filters.sensorIds.length === 1 && this.filters.sensorIds[0] === id ? null : id),
      () => this.touch(),
    );
    this.player = new ClipPlayer(
      (url, signal) => this.api.fetchBlob(url, signal),
      async (clipId) => (await this.api.getClip(clipId)).audio_url,
    );
    this.table = new EventsTable(
      {
        onSelect: (id) => this.selectEvent(id, false),
        onPlay: (e) => {
          this.selectEvent(e.id, false);
          void this.player.play(e);
        },
        onRouteTo: onRouteTo
          ? (e) => {
              this.selectEvent(e.id, false);
              onRouteTo(e);
            }
          : undefined,
        onLoadMore: () => void this.loadMore(),
        onToggleLive: () => this.toggleLive(),
      },
      this.player.root,
    );
    this.side = el('div', { id: 'ops-side', class: 'ops-only' }, this.filtersUi.root, this.sensorsUi.root);
    this.eventsSection = this.table.root;
    this.eventsSection.classList.add('ops-only');
    this.legendRoot = this.legend.root;
    this.legendRoot.classList.add('ops-only');
    this.table.setStream({ state: 'idle', failures: 0, retryInMs: null, lastSeq: null, error: null, received: 0, connects: 0 });
  }

  /** Start the stream, the first page and the sensor polling (once; again after `stop`). */
  start(): void {
    if (this.started) return;
    this.started = true;
    this.stream = new EventStream({
      url: this.api.resolve('/api/events/stream'),
      headers: () => this.api.authHeaders(),
      onEvent: (e) => this.onLiveEvent(e),
      onOpen: () => this.loadFirstPageOnce(),
      onStatus: (s) => this.table.setStream(s),
      onFatal: (err) => {
        if (err.unauthorized) this.onUnauthorized(`Your key is no longer accepted: ${err.message}`);
      },
    });
    this.stream.start();
    // If the stream is slow to open (or refused), the table still fills.
    this.openWait = window.setTimeout(() => this.loadFirstPageOnce(), OPEN_WAIT_MS);
    void this.refreshSensors();
    this.sensorsTimer = window.setInterval(() => void this.refreshSensors(), SENSORS_POLL_MS);
    this.clock = window.setInterval(() => this.touch(), CLOCK_MS);
  }

  /** Stop everything and forget the data (logout). */
  stop(): void {
    this.started = false;
    this.stream?.stop();
    this.stream = null;
    for (const t of [this.sensorsTimer, this.clock]) if (t !== null) window.clearInterval(t);
    for (const t of [this.sensorsSoon, this.openWait]) if (t !== null) window.clearTimeout(t);
    this.sensorsTimer = this.clock = this.sensorsSoon = this.openWait = null;
    this.player.close();
    this.pageGen += 1;
    this.firstPageRequested = false;
    this.log.clear();
    this.readings.clear();
    this.sensors = [];
    this.labelsSeen.clear();
    this.nextCursor = null;
    this.pagesLoaded = 0;
    this.selectedEventId = null;
    this.error = null;
    this.table.reset();
    this.touch();
  }

  get isStarted(): boolean {
    return this.started;
  }

  /** The map the overlay and the sensor panel refer to. */
  setMap(map: MapPublic | null): void {
    if (this.map?.id === map?.id && this.map?.bounds === map?.bounds) {
      this.map = map;
      return;
    }
    this.map = map;
    this.touch();
  }

  snapshot(): OpsSnapshot {
    return {
      started: this.started,
      stream: this.stream?.status ?? { state: 'idle', failures: 0, retryInMs: null, lastSeq: null, error: null, received: 0, connects: 0 },
      rows: Math.min(this.log.size, MAX_ROWS),
      loaded: this.log.size,
      hasMore: this.nextCursor !== null,
      pagesLoaded: this.pagesLoaded,
      readings: this.readings.size,
      sensors: this.sensors.length,
      health: this.sensorsUi.healthCounts,
      staleMinutes: this.sensorsUi.staleWindowMinutes,
      filters: this.filters,
      selectedEventId: this.selectedEventId,
      clip: this.player.status,
      error: this.error,
    };
  }

  /**
   * What the 3D overlay draws on `mapId` (recomputed only when the data, the map or the clock changed).
   * Also renders the legend for it.
   */
  overlay(mapId: string, bounds: MapPublic['bounds'], ecefToLocal: EcefToLocal | null): OpsOverlay {
    const key = `${mapId}|${this.dataRevision}|${ecefToLocal ? 'geo' : 'local'}`;
    if (this.overlayCache?.key === key) return this.overlayCache.value;
    const now = Date.now();
    const sensors = sensorPins(this.sensors, mapId, now, this.sensorsUi.staleWindowMinutes, ecefToLocal);
    const ev = eventPins(this.log.events, mapId, ecefToLocal);
    // The heat grid is the costly part: only the readings, the map and the frame change it.
    const heatKey = `${mapId}|${bounds.min.join(',')}|${bounds.max.join(',')}|${this.readings.revision}|${this.sensors.length}|${ecefToLocal ? 'geo' : 'local'}`;
    if (this.heatCache?.key !== heatKey) {
      const value = heatLayer(this.readings.events.slice(0, HEAT_READINGS), this.sensors, mapId, bounds, ecefToLocal);
      this.heatCache = { key: heatKey, value };
    }
    const heat = this.heatCache.value;
    this.legend.render({
      classes: ev.classes,
      eventMarkers: ev.pins.length,
      unplaced: ev.unplaced,
      heat: heat ? { lo: heat.lo, hi: heat.hi, readings: heat.readings, cpmPerUsvH: heat.cpmPerUsvH } : null,
      sensorsOnMap: sensors.length,
    });
    const value = { mapId, sensors, events: ev.pins, heat };
    this.overlayCache = { key, value };
    return value;
  }

  /** Highlight an event's row (a click on its marker or its row); with `play`, play its clip. */
  selectEvent(id: string, play: boolean): void {
    this.selectedEventId = id;
    this.table.select(id);
    if (play) {
      const e = this.log.events.find((x) => x.id === id);
      if (e) void this.player.play(e);
    }
  }

  private setFilters(f: EventFilters): void {
    if (filtersEqual(f, this.filters)) return;
    this.filters = f;
    this.log.clear();
    this.readings.clear();
    this.table.reset();
    this.nextCursor = null;
    this.touch();
    if (this.started) void this.loadFirstPage();
  }

  private toggleLive(): void {
    const s = this.stream;
    if (!s) return;
    const state = s.status.state;
    if (state === 'stopped' || state === 'failed') s.start();
    else s.stop();
  }

  private loadFirstPageOnce(): void {
    if (this.openWait !== null) window.clearTimeout(this.openWait);
    this.openWait = null;
    if (this.firstPageRequested || !this.started) return;
    this.firstPageRequested = true;
    void this.loadFirstPage();
  }

  private async loadFirstPage(): Promise<void> {
    const gen = ++this.pageGen;
    const filters = this.filters;
    this.table.setPaging(false, true);
    try {
      const [page, heat] = await Promise.all([
        this.api.listEvents(filters, { limit: PAGE_SIZE, order: 'desc' }),
        this.api.listEvents(heatFilters(filters), { limit: HEAT_READINGS, order: 'desc' }),
      ]);
      if (gen !== this.pageGen) return;
      this.log.addAll(page.events);
      this.readings.addAll(heat.events);
      for (const e of page.events) if (e.label) this.labelsSeen.add(e.label);
      this.nextCursor = page.next_cursor;
      this.pagesLoaded += 1;
      this.error = null;
      // The stream has not opened yet: let it resume after what the page holds.
      const maxSeq = Math.max(0, ...page.events.map((e) => e.seq), ...heat.events.map((e) => e.seq));
      if (this.stream && this.stream.status.lastSeq === null && maxSeq > 0) this.stream.resumeAfter(maxSeq);
    } catch (err) {
      if (gen !== this.pageGen) return;
      this.handleError(err, 'Could not load events');
    }
    if (gen === this.pageGen) this.table.setPaging(this.nextCursor !== null, false);
    this.touch();
  }

  private async loadMore(): Promise<void> {
    if (this.loadingMore || this.nextCursor === null) return;
    const gen = this.pageGen;
    this.loadingMore = true;
    this.table.setPaging(true, true);
    try {
      const page = await this.api.listEvents(this.filters, { limit: PAGE_SIZE, order: 'desc', cursor: this.nextCursor });
      if (gen !== this.pageGen) return;
      this.log.addAll(page.events);
      for (const e of page.events) if (e.label) this.labelsSeen.add(e.label);
      this.nextCursor = page.next_cursor;
      this.pagesLoaded += 1;
      this.error = null;
    } catch (err) {
      if (gen === this.pageGen) this.handleError(err, 'Could not load older events');
    } finally {
      this.loadingMore = false;
      if (gen === this.pageGen) this.table.setPaging(this.nextCursor !== null, false);
      this.touch();
    }
  }

  private onLiveEvent(e: EventPublic): void {
    const ev = e as OpsEvent;
    if (ev.label) this.labelsSeen.add(ev.label);
    if (matchesFilters(ev, this.filters)) {
      const added = this.log.addAll([ev]);
      this.table.markFresh(added.map((x) => x.id));
    }
    if (matchesFilters(ev, heatFilters(this.filters))) this.readings.addAll([ev]);
    if (this.sensorsSoon === null) {
      this.sensorsSoon = window.setTimeout(() => {
        this.sensorsSoon = null;
        void this.refreshSensors();
      }, SENSORS_AFTER_EVENT_MS);
    }
    this.touch();
  }

  private async refreshSensors(): Promise<void> {
    if (!this.started) return;
    try {
      const sensors = await this.api.listSensors();
      if (!this.started) return;
      this.sensors = sensors;
      this.sensorsUi.setError(null);
      this.filtersUi.setSensors(sensors.map((s) => s.id));
    } catch (err) {
      if (err instanceof ApiError && err.unauthorized) {
        this.onUnauthorized(`Your key is no longer accepted: ${err.message}`);
        return;
      }
      this.sensorsUi.setError(`Could not refresh the sensors: ${messageOf(err)}`);
    }
    this.touch();
  }

  private handleError(err: unknown, what: string): void {
    if (err instanceof ApiError && err.unauthorized) {
      this.onUnauthorized(`Your key is no longer accepted: ${err.message}`);
      return;
    }
    this.error = `${what}: ${messageOf(err)}`;
  }

  /** Something changed: redraw the panels at the next frame and tell the overlay. */
  private touch(): void {
    this.dataRevision += 1;
    if (this.renderQueued) return;
    this.renderQueued = true;
    requestAnimationFrame(() => {
      this.renderQueued = false;
      this.render();
    });
  }

  private render(): void {
    this.table.render(this.log.events, this.log.size);
    this.table.setError(this.error);
    this.sensorsUi.render(this.sensors, Date.now(), this.map?.id ?? null, this.map?.name ?? null);
    this.filtersUi.setLabels([...this.labelsSeen]);
    this.onOverlayChange();
  }
}
