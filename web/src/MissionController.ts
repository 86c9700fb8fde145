import type { ApiClient } from './core/ApiClient.js';
import { indexCells } from './core/cells.js';
import { HeldSet } from './core/heldSet.js';
import {
  DEFAULT_HEIGHT_M,
  arcLengths,
  cellAt,
  downloadsDue,
  flightSchedule,
  missionPath,
  pointAt,
  unflyableReason,
  type AltitudeMode,
  type FlightDownload,
  type PathPreset,
} from './core/mission.js';
import type { SeriesPoint } from './core/streamChart.js';
import type { CellLod, CellPublic, FeatureLod, MapPublic, MissingRequest, StreamDeltas, StreamLod, StreamPlan, Vec3 } from './core/types.js';
import type { MapTiles, MissionLayer, Viewer } from './three/index.js';
import { MissionPanel, type FlightView, type MissionView } from './ui/MissionPanel.js';
import type { Mesh } from 'three';

/** The live counters are written to the panel at most this often, ms. */
const LIVE_INTERVAL_MS = 100;
/** The follow camera: distance behind the drone and height above it, m. */
const FOLLOW_BACK_M = 28;
const FOLLOW_UP_M = 16;

export interface MissionHooks {
  requestRender: () => void;
  messageOf: (err: unknown) => string;
}

/** One download of a fly-through, as it happened. */
export interface FlightLogEntry {
  index: number;
  path: string | null;
  method: FlightDownload['method'];
  kind: FlightDownload['kind'];
  cell: number;
  t_s: number;
  plannedBytes: number;
  transferBytes: number | null;
  decodedBytes: number;
  encoding: string;
  items: number;
  added: number;
  replaced: number;
  dropped: number;
  restored: number;
  missing: number;
}

interface Flight {
  mapId: string;
  plan: StreamPlan;
  path: Vec3[];
  cum: number[];
  schedule: FlightDownload[];
  timeScale: number;
  /** flight time at `wallStart` and the wall clock then (ms); changing the scale rebases them */
  flightAtStart: number;
  wallStart: number;
  t: number;
  due: number;
  /** the cell the path is in at `t` (-1 before the first frame) */
  cell: number;
  started: number;
  pumping: boolean;
  state: FlightView['state'];
  error: string | null;
  glbRequests: number;
  bytesReceived: number;
  bytesPlanned: number;
  unknownSizes: number;
  encodings: Set<string>;
  received: SeriesPoint[];
  log: FlightLogEntry[];
  held: HeldSet<Mesh>;
  abort: AbortController;
  lastLive: number;
}

/** The body of the missing route: every (feature, lod) the client keeps, the cells ahead and the rest of a planned path. */
function heldBody(held: HeldSet<Mesh>, ahead: readonly number[], route: readonly number[]): MissingRequest {
  return { items: held.kept(), ...(ahead.length ? { ahead: [...ahead] } : {}), ...(route.length ? { route: [...route] } : {}) };
}

/** What the mission looks like now, for `window.navtiles.mission()`. */
export interface MissionSnapshot {
  mapId: string | null;
  available: boolean;
  drawing: boolean;
  clicks: Vec3[];
  path: Vec3[];
  altitude: AltitudeMode;
  heightM: number;
  preset: PathPreset;
  planning: boolean;
  error: string | null;
  plan: StreamPlan | null;
  /** the path the plan was made for */
  planPath: Vec3[] | null;
  cellsHighlighted: number;
  pathVertices: number;
  tilesetVisible: boolean;
  flight: null | {
    state: FlightView['state'];
    t: number;
    durationS: number;
    timeScale: number;
    cell: number | null;
    glbRequests: number;
    bytesReceived: number;
    bytesPlanned: number;
    unknownSizes: number;
    encodings: string[];
    held: FeatureLod[];
    retired: number;
    streamedMeshes: number;
    error: string | null;
    log: FlightLogEntry[];
    drone: Vec3 | null;
  };
}

/**
 * Mission planning on the map shown (when it has navigation cells): the path drawn by clicking the
 * meshes, its stream plan (`POST /stream-plan`: totals, chart, crossed cells outlined) and a
 * fly-through that downloads the first cell's GLB and then, on entering each next cell, the
 * transition's delta GLB (or cell GLB), merges it into what it holds (core/heldSet) and draws that.
 */
export class MissionController {
  readonly side: HTMLElement;
  private readonly panel: MissionPanel;
  private readonly api: ApiClient;
  private readonly hooks: MissionHooks;

  private map: MapPublic | null = null;
  private cells: { mapId: string; byId: Map<number, CellPublic> } | null = null;
  private cellsLoading: Promise<Map<number, CellPublic>> | null = null;
  private readonly lods = new Map<string, Promise<CellLod>>();
  private drawing = false;
  private clicks: Vec3[] = [];
  private altitude: AltitudeMode = 'ground';
  private heightM = DEFAULT_HEIGHT_M.ground;
  private preset: PathPreset = 'clicked';
  private planning = false;
  private planSeq = 0;
  private plan: { plan: StreamPlan; path: Vec3[] } | null = null;
  private error: string | null = null;
  private timeScale = 10;
  private follow = true;
  private streamedOnly = true;
  private flight: Flight | null = null;
  private drone: Vec3 | null = null;

  private viewer: Viewer | null = null;
  private tiles: MapTiles | null = null;
  private layer: MissionLayer | null = null;
  private unhook: (() => void) | null = null;

  constructor(api: ApiClient, hooks: MissionHooks) {
    this.api = api;
    this.hooks = hooks;
    this.panel = new MissionPanel(
      {
        onDraw: (on) => {
          this.drawing = on;
          this.render();
        },
        onAltitude: (mode, h) => {
          if (mode !== this.altitude && h === this.heightM) h = DEFAULT_HEIGHT_M[mode];
          this.altitude = mode;
          this.heightM = h;
          const input = this.panel.root.querySelector<HTMLInputElement>('#mission-height');
          if (input) input.value = String(h);
          this.pathChanged();
        },
        onPreset: (p) => {
          this.preset = p;
          this.pathChanged();
        },
        onUndo: () => {
          this.clicks = this.clicks.slice(0, -1);
          this.pathChanged();
        },
        onClear: () => {
          this.clicks = [];
          this.pathChanged();
        },
        onPlan: (speed, lod, deltas, lookahead, refill) => void this.runPlan(speed, lod, deltas, lookahead, refill),
        onFly: (scale) => this.startFlight(scale),
        onStop: () => (this.flight?.state === 'flying' ? this.stopFlight() : this.endFlight()),
        onFollow: (on) => {
          this.follow = on;
        },
        onStreamedOnly: (on) => {
          this.streamedOnly = on;
          this.syncTilesetVisibility();
        },
        onTimeScale: (s) => this.setTimeScale(s),
      },
      { altitude: this.altitude, heightM: this.heightM, preset: this.preset, timeScale: this.timeScale, follow: this.follow, streamedOnly: this.streamedOnly },
    );
    this.side = this.panel.root;
  }

  /** The map shown (null: none). The panel is offered once the map has cells. */
  setMap(map: MapPublic | null): void {
    if (map?.id !== this.map?.id) {
      this.endFlight();
      this.clicks = [];
      this.plan = null;
      this.error = null;
      this.drawing = false;
      this.cells = null;
      this.cellsLoading = null;
      this.lods.clear();
      this.map = map;
      this.pathChanged();
    }
    this.map = map;
    this.render();
  }

  attach(three: typeof import('./three/index.js'), viewer: Viewer, tiles: MapTiles): void {
    this.viewer = viewer;
    this.tiles = tiles;
    if (!this.layer) {
      this.layer = new three.MissionLayer();
      viewer.scene.add(this.layer.group);
      this.unhook = viewer.onBeforeRender(() => this.tick());
    }
    this.drawPath();
  }

  detach(): void {
    this.endFlight();
    this.unhook?.();
    this.unhook = null;
    this.layer?.dispose();
    this.layer = null;
    this.tiles = null;
    this.hooks.requestRender();
  }

  /** True while clicks on the view add path points. */
  get isDrawing(): boolean {
    return this.drawing && this.available();
  }

  /**
   * A click (not a drag) at normalised device coordinates while drawing: the point of the mesh
   * under it becomes the next path point. @returns true when the mission took the click.
   */
  handleClick(x: number, y: number): boolean {
    if (!this.isDrawing || !this.viewer || !this.tiles) return false;
    if (this.flight?.state === 'flying') return true;
    const hit = this.tiles.pickFeature(x, y, this.viewer.camera);
    if (!hit) {
      this.error = 'No mesh under that point: click a roof, a wall or the ground.';
      this.render();
      return true;
    }
    this.clicks = [...this.clicks, hit.point];
    this.error = null;
    this.pathChanged();
    return true;
  }

  /** The path flown now: the clicked points lifted by the altitude mode and shaped by the preset. */
  path(): Vec3[] {
    return this.clicks.length ? missionPath(this.clicks, this.altitude, this.heightM, this.preset) : [];
  }

  snapshot(): MissionSnapshot {
    const f = this.flight;
    return {
      mapId: this.map?.id ?? null,
      available: this.available(),
      drawing: this.isDrawing,
      clicks: this.clicks.map((p) => [...p] as Vec3),
      path: this.path(),
      altitude: this.altitude,
      heightM: this.heightM,
      preset: this.preset,
      planning: this.planning,
      error: this.error,
      plan: this.plan?.plan ?? null,
      planPath: this.plan?.path ?? null,
      cellsHighlighted: this.layer?.cellsDrawn ?? 0,
      pathVertices: this.layer?.pathVertices ?? 0,
      tilesetVisible: this.tiles?.group.visible ?? false,
      flight: f
        ? {
            state: f.state,
            t: f.t,
            durationS: f.plan.duration_s,
            timeScale: f.timeScale,
            cell: f.due > 0 ? f.cell : null,
            glbRequests: f.glbRequests,
            bytesReceived: f.bytesReceived,
            bytesPlanned: f.bytesPlanned,
            unknownSizes: f.unknownSizes,
            encodings: [...f.encodings],
            held: f.held.levels(),
            retired: f.held.retiredSize,
            streamedMeshes: this.layer?.streamedMeshes ?? 0,
            error: f.error,
            log: f.log.map((e) => ({ ...e })),
            drone: this.drone ? ([...this.drone] as Vec3) : null,
          }
        : null,
    };
  }

  private available(): boolean {
    return this.map !== null && this.map.cells !== null && this.map.cells > 0;
  }

  private pathChanged(): void {
    // A plan is for the path it was made for: a new path needs a new plan.
    if (this.plan && this.flight?.state !== 'flying') {
      this.plan = null;
      this.endFlight();
    }
    this.drawPath();
    this.render();
  }

  private drawPath(): void {
    const layer = this.layer;
    if (!layer) return;
    const path = this.plan?.path ?? this.path();
    layer.setPath(path.length ? path : this.clicks);
    const byId = this.cells?.byId;
    const cells = this.plan && byId ? [...new Set(this.plan.plan.cells)].map((id) => byId.get(id)).filter((c): c is CellPublic => c !== undefined) : [];
    layer.setCells(cells);
    layer.setCellsVisible(cells.length > 0);
    this.hooks.requestRender();
  }

  private cellsOf(mapId: string): Promise<Map<number, CellPublic>> {
    if (this.cells?.mapId === mapId) return Promise.resolve(this.cells.byId);
    if (!this.cellsLoading) {
      const p = this.api.getCells(mapId).then((cells) => {
        const byId = indexCells(cells);
        if (this.map?.id === mapId) this.cells = { mapId, byId };
        return byId;
      });
      this.cellsLoading = p;
      p.catch(() => {
        if (this.cellsLoading === p) this.cellsLoading = null;
      });
    }
    return this.cellsLoading;
  }

  private lodOf(mapId: string, cell: number): Promise<CellLod> {
    const key = `${mapId}:${cell}`;
    let p = this.lods.get(key);
    if (!p) {
      p = this.api.getCellLod(mapId, cell);
      this.lods.set(key, p);
      p.catch(() => this.lods.delete(key));
    }
    return p;
  }

  private async runPlan(speedMps: number, lod: StreamLod, deltas: StreamDeltas, lookaheadS = 0, refillS: number | null = null): Promise<void> {
    const map = this.map;
    const path = this.path();
    if (!map || path.length < 2) return;
    const seq = ++this.planSeq;
    this.endFlight();
    this.planning = true;
    this.error = null;
    this.plan = null;
    this.render();
    try {
      const [plan] = await Promise.all([this.api.streamPlan(map.id, { path, speed_mps: speedMps, lod, ...(deltas === 'exact' ? {} : { deltas }), ...((deltas === 'cached' || deltas === 'planned') && lookaheadS > 0 ? { lookahead_s: lookaheadS, ...(refillS !== null ? { refill_s: refillS } : {}) } : {}) }), this.cellsOf(map.id)]);
      if (seq !== this.planSeq || this.map?.id !== map.id) return;
      this.plan = { plan, path };
    } catch (err) {
      if (seq !== this.planSeq) return;
      this.error = `Could not plan the stream: ${this.hooks.messageOf(err)}`;
    } finally {
      if (seq === this.planSeq) this.planning = false;
    }
    this.drawPath();
    this.render();
  }

  private startFlight(timeScale: number): void {
    const plan = this.plan;
    const map = this.map;
    if (!plan || !map || !this.layer) return;
    this.endFlight();
    this.timeScale = timeScale;
    let schedule: FlightDownload[];
    try {
      const reason = unflyableReason(plan.plan);
      if (reason) throw new Error(reason);
      schedule = flightSchedule(map.id, plan.plan);
    } catch (err) {
      this.error = `Cannot fly this plan: ${this.hooks.messageOf(err)}`;
      this.render();
      return;
    }
    const f: Flight = {
      mapId: map.id,
      plan: plan.plan,
      path: plan.path,
      cum: arcLengths(plan.path),
      schedule,
      timeScale,
      flightAtStart: 0,
      wallStart: performance.now(),
      t: 0,
      due: 0,
      cell: -1,
      started: 0,
      pumping: false,
      state: 'flying',
      error: null,
      glbRequests: 0,
      bytesReceived: 0,
      bytesPlanned: 0,
      unknownSizes: 0,
      encodings: new Set(),
      received: [],
      log: [],
      // a client that asks for what it does not cover keeps everything it received
      held: new HeldSet<Mesh>(plan.plan.deltas === 'cached' || plan.plan.deltas === 'planned' ? Infinity : undefined),
      abort: new AbortController(),
      lastLive: 0,
    };
    this.flight = f;
    this.layer.setStreamedVisible(true);
    this.syncTilesetVisibility();
    this.tick();
    this.render();
  }

  private setTimeScale(scale: number): void {
    if (!(scale > 0)) return;
    this.timeScale = scale;
    const f = this.flight;
    if (f && f.state === 'flying') {
      f.flightAtStart = f.t;
      f.wallStart = performance.now();
      f.timeScale = scale;
    }
  }

  /** Stop the drone where it is (what it holds stays drawn). */
  private stopFlight(): void {
    const f = this.flight;
    if (!f || f.state !== 'flying') return;
    f.state = 'stopped';
    f.abort.abort();
    this.render();
  }

  /** Drop the fly-through: its meshes go and the tileset comes back. */
  private endFlight(): void {
    const f = this.flight;
    if (!f) return;
    f.abort.abort();
    this.flight = null;
    this.drone = null;
    this.layer?.discard(f.held.clear());
    this.layer?.setDrone(null);
    this.layer?.setCurrentCell(null);
    this.syncTilesetVisibility();
    this.hooks.requestRender();
    this.render();
  }

  private syncTilesetVisibility(): void {
    if (this.tiles) this.tiles.group.visible = !(this.flight && this.streamedOnly);
    this.hooks.requestRender();
  }

  /** Each frame while flying: advance the drone, start the downloads now due, follow it. */
  private tick(): boolean {
    const f = this.flight;
    if (!f || f.state !== 'flying' || !this.layer) return false;
    const now = performance.now();
    f.t = Math.min(f.plan.duration_s, f.flightAtStart + ((now - f.wallStart) / 1000) * f.timeScale);
    const s = f.t * f.plan.speed_mps;
    const at = pointAt(f.path, s, f.cum);
    this.drone = at.point;
    this.layer.setDrone(at.point, at.direction, 2.4);
    const due = downloadsDue(f.schedule, f.t);
    f.due = due;
    const inCell = cellAt(f.plan, f.t);
    if (inCell !== f.cell) {
      f.cell = inCell;
      this.layer.setCurrentCell(this.cells?.byId.get(inCell) ?? null);
    }
    if (f.started < f.due) void this.pump(f);
    if (this.follow && this.viewer) {
      const v = this.viewer;
      const [dx, dy] = at.direction;
      const h = Math.hypot(dx, dy) || 1;
      v.camera.position.set(at.point[0] - (dx / h) * FOLLOW_BACK_M, at.point[1] - (dy / h) * FOLLOW_BACK_M, at.point[2] + FOLLOW_UP_M);
      v.controls.target.set(at.point[0], at.point[1], at.point[2]);
      v.controls.update();
    }
    if (f.t >= f.plan.duration_s && f.started === f.schedule.length && !f.pumping) f.state = 'done';
    if (f.state !== 'flying' || now - f.lastLive >= LIVE_INTERVAL_MS) {
      f.lastLive = now;
      this.render();
    }
    this.hooks.requestRender();
    return f.state === 'flying';
  }

  /** Download, one at a time and in order, what is due and not yet started. */
  private async pump(f: Flight): Promise<void> {
    if (f.pumping) return;
    f.pumping = true;
    try {
      while (this.flight === f && f.state === 'flying' && f.started < f.due) {
        const d = f.schedule[f.started];
        f.started += 1;
        if (d.path === null) {
          // held: nothing to download, the cell's items are held already; draw the cell's set
          const features = (await this.lodOf(f.mapId, d.cell)).features.map((x) => x.feature);
          if (this.flight !== f || !this.layer) return;
          const change = f.held.mergeDelta([], features);
          this.layer.showItems(change.shown, change.hidden);
          this.layer.discard(change.discarded);
          f.log.push({ index: d.index, path: null, method: null, kind: d.kind, cell: d.cell, t_s: d.t_s, plannedBytes: 0, transferBytes: 0, decodedBytes: 0, encoding: 'none', items: 0, added: 0, replaced: 0, dropped: change.dropped, restored: change.restored, missing: change.missing.length });
          this.hooks.requestRender();
          continue;
        }
        const whole = d.kind === 'cell';
        const target = whole ? null : this.lodOf(f.mapId, d.cell);
        target?.catch(() => {});
        const dl = await this.api.fetchTile(d.path, f.abort.signal, d.method === 'POST' ? heldBody(f.held, d.ahead, d.route) : undefined);
        if (this.flight !== f || !this.layer) return;
        f.glbRequests += 1;
        if (dl.transferBytes === null) f.unknownSizes += 1;
        f.bytesReceived += dl.transferBytes ?? dl.data.byteLength;
        f.bytesPlanned += d.plannedBytes;
        f.encodings.add(dl.encoding);
        f.received.push({ t: d.t_s, v: f.bytesReceived });
        const items = await this.layer.parseGlb(dl.data);
        const features = target ? (await target).features.map((x) => x.feature) : null;
        if (this.flight !== f || !this.layer) {
          this.layer?.discard(items.map((i) => i.payload));
          return;
        }
        const change = whole ? f.held.loadCell(items) : f.held.mergeDelta(items, features);
        this.layer.showItems(change.shown, change.hidden);
        this.layer.discard(change.discarded);
        f.log.push({
          index: d.index,
          path: d.path,
          method: d.method,
          kind: d.kind,
          cell: d.cell,
          t_s: d.t_s,
          plannedBytes: d.plannedBytes,
          transferBytes: dl.transferBytes,
          decodedBytes: dl.data.byteLength,
          encoding: dl.encoding,
          items: items.length,
          added: change.added,
          replaced: change.replaced,
          dropped: change.dropped,
          restored: change.restored,
          missing: change.missing.length,
        });
        this.hooks.requestRender();
      }
    } catch (err) {
      if (this.flight === f && !f.abort.signal.aborted) {
        f.error = this.hooks.messageOf(err);
        f.state = 'stopped';
        f.abort.abort();
      }
    } finally {
      f.pumping = false;
    }
    if (this.flight === f) {
      // downloads that came due while the last one ran (tick() runs every frame while flying and
      // ends the flight once the time is up and nothing is left to download)
      if (f.state === 'flying' && f.started < f.due) void this.pump(f);
      this.render();
      this.hooks.requestRender();
    }
  }

  private render(): void {
    const map = this.map;
    const available = this.available();
    let status = '';
    if (map && !available) status = map.cells === null ? 'Mission planning needs the map’s navigation cells (not built yet).' : '';
    else if (available) status = this.drawing ? 'Click the map to add path points.' : 'Tick “draw a path” and click the map, then plan the stream.';
    this.panel.setAvailable(available, map ? status : '');
    const path = this.path();
    const f = this.flight;
    const view: MissionView = {
      drawing: this.isDrawing,
      clicks: this.clicks.length,
      pathPoints: path.length,
      pathLengthM: arcLengths(path)[path.length - 1] ?? 0,
      planning: this.planning,
      plan: this.plan?.plan ?? null,
      error: this.error,
      flight: f
        ? {
            state: f.state,
            tS: f.t,
            durationS: f.plan.duration_s,
            cell: f.due > 0 ? f.cell : null,
            glbRequests: f.glbRequests,
            glbsPlanned: f.schedule.filter((d) => d.path !== null).length,
            bytesReceived: f.bytesReceived,
            bytesPlanned: f.bytesPlanned,
            encodings: [...f.encodings],
            heldFeatures: f.held.size,
            streamedMeshes: this.layer?.streamedMeshes ?? 0,
            error: f.error,
          }
        : null,
    };
    this.panel.render(view);
    if (f) this.panel.chart.setProgress(f.received, f.t);
  }
}
