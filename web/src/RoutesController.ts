import type { ApiClient } from './core/ApiClient.js';
import { indexCells } from './core/cells.js';
import type { OpsEvent } from './core/opsEvents.js';
import {
  DEFAULT_LIFT_M,
  DEFAULT_ROUTE_SPEED_MPS,
  ROUTE_OBJECTIVES,
  liftedPick,
  routeRequest,
  visibilityColors,
  type RoutePick,
} from './core/routes.js';
import type { CellPublic, MapPublic, Route, RouteObjective, Vec3, CellKind, VisibilityPublic } from './core/types.js';
import type { MapTiles, RoutesLayer, Viewer } from './three/index.js';
import { RoutesPanel, type RouteClickMode } from './ui/RoutesPanel.js';

export interface RoutesHooks {
  requestRender: () => void;
  messageOf: (err: unknown) => string;
}

/** What the routes look like now, for `window.navtiles.routes()`. */
export interface RoutesSnapshot {
  mapId: string | null;
  clickMode: RouteClickMode;
  start: RoutePick | null;
  goal: RoutePick | null;
  planning: boolean;
  error: string | null;
  /** the routes the panel holds (one after "Plan route", four after "Compare all"), as the API answered */
  routes: Route[];
  shown: RouteObjective | null;
  /** what the route layer draws per objective: the polyline read back from its geometry, cells outlined, colour */
  drawn: ReturnType<RoutesLayer['routesDrawn']>;
  visibility: VisibilityPublic | null;
  /** the cells the layer paints for the visibility query, with their colours */
  visibilityDrawn: Array<{ cell: number; color: number }>;
}

/**
 * Routes on the cell graph of the map shown (`POST /api/maps/{id}/routes`): a start and a goal
 * clicked on the map (lifted into the vehicle's band) or an event to see, one objective planned or
 * all four compared, each route drawn in its objective's colour with the cells it crosses; and the
 * visibility query (`GET /api/maps/{id}/visibility`): the cells that see a clicked point.
 */
export class RoutesController {
  readonly root: HTMLElement;
  private readonly panel: RoutesPanel;
  private readonly api: ApiClient;
  private readonly hooks: RoutesHooks;

  private map: MapPublic | null = null;
  private cells: { mapId: string; byId: Map<number, CellPublic> } | null = null;
  private clickMode: RouteClickMode = 'off';
  private band: CellKind = 'ground';
  private start: RoutePick | null = null;
  private goal: RoutePick | null = null;
  private planning = false;
  private seq = 0;
  private visSeq = 0;
  private error: string | null = null;
  private routes: Route[] = [];
  private shown: RouteObjective | null = null;
  private visibility: { point: Vec3; answer: VisibilityPublic | null } | null = null;

  private viewer: Viewer | null = null;
  private tiles: MapTiles | null = null;
  private layer: RoutesLayer | null = null;

  constructor(api: ApiClient, hooks: RoutesHooks) {
    this.api = api;
    this.hooks = hooks;
    this.panel = new RoutesPanel(
      {
        onClickMode: (m) => {
          this.clickMode = m;
          this.render();
        },
        onBand: (band, lift) => {
          if (band !== this.band && lift === DEFAULT_LIFT_M[this.band]) this.panel.setLift(DEFAULT_LIFT_M[band]);
          this.band = band;
        },
        onPlan: (objective) => void this.plan([objective]),
        onCompare: () => void this.plan(ROUTE_OBJECTIVES),
        onShow: (objective) => {
          this.shown = objective;
          this.draw();
          this.render();
        },
        onClear: () => {
          this.seq += 1;
          this.visSeq += 1;
          this.start = this.goal = null;
          this.routes = [];
          this.shown = null;
          this.visibility = null;
          this.error = null;
          this.planning = false;
          this.draw();
          this.render();
        },
      },
      { band: this.band, liftM: DEFAULT_LIFT_M[this.band], speedMps: DEFAULT_ROUTE_SPEED_MPS, clearanceM: 0, objective: 'shortest' },
    );
    this.root = this.panel.root;
    this.render();
  }

  setMap(map: MapPublic | null): void {
    if (map?.id !== this.map?.id) {
      this.seq += 1;
      this.visSeq += 1;
      this.start = this.goal = null;
      this.routes = [];
      this.shown = null;
      this.visibility = null;
      this.error = null;
      this.planning = false;
      this.cells = null;
      this.clickMode = 'off';
      this.map = map;
      this.draw();
      this.render();
    }
    this.map = map;
  }

  attach(three: typeof import('./three/index.js'), viewer: Viewer, tiles: MapTiles): void {
    this.viewer = viewer;
    this.tiles = tiles;
    if (!this.layer) {
      this.layer = new three.RoutesLayer();
      viewer.scene.add(this.layer.group);
    }
    this.draw();
  }

  detach(): void {
    this.layer?.dispose();
    this.layer = null;
    this.tiles = null;
    this.viewer = null;
    this.hooks.requestRender();
  }

  /** True while clicks on the view pick route endpoints or visibility points. */
  get isPicking(): boolean {
    return this.clickMode !== 'off' && this.available();
  }

  /**
   * A click (not a drag) at normalised device coordinates: the mesh point under it becomes the
   * start, the goal (both lifted by the height input), the point the goal must see, or the point
   * of a visibility query. @returns true when the routes took the click.
   */
  handleClick(x: number, y: number): boolean {
    if (!this.isPicking || !this.viewer || !this.tiles) return false;
    const hit = this.tiles.pickFeature(x, y, this.viewer.camera);
    if (!hit) {
      this.error = 'No mesh under that point: click a roof, a wall or the ground.';
      this.render();
      return true;
    }
    this.error = null;
    try {
      if (this.clickMode === 'start') {
        this.start = liftedPick(hit.point, Number(this.panel.lift.value));
        this.clickMode = 'goal';
      } else if (this.clickMode === 'goal') {
        this.goal = liftedPick(hit.point, Number(this.panel.lift.value));
        this.clickMode = 'off';
      } else if (this.clickMode === 'see') {
        this.goal = { kind: 'see', point: [...hit.point] as Vec3 };
        this.clickMode = 'off';
      } else if (this.clickMode === 'visibility') {
        void this.queryVisibility([...hit.point] as Vec3);
      }
    } catch (err) {
      this.error = this.hooks.messageOf(err);
    }
    this.draw();
    this.render();
    return true;
  }

  /** "Plan a route to see it": the goal becomes a cell that sees the event (the start stays). */
  setGoalEvent(e: Pick<OpsEvent, 'id' | 'label'>): void {
    this.goal = { kind: 'see_event', eventId: e.id, label: e.label ?? null };
    this.error = null;
    if (!this.start) this.clickMode = 'start';
    this.draw();
    this.render();
  }

  snapshot(): RoutesSnapshot {
    return {
      mapId: this.map?.id ?? null,
      clickMode: this.clickMode,
      start: this.start,
      goal: this.goal,
      planning: this.planning,
      error: this.error,
      routes: this.routes,
      shown: this.shown,
      drawn: this.layer?.routesDrawn() ?? {},
      visibility: this.visibility?.answer ?? null,
      visibilityDrawn: this.layer?.visibilityDrawn() ?? [],
    };
  }

  private available(): boolean {
    return this.map !== null && this.map.cells !== null && this.map.cells > 0;
  }

  private async cellsOf(mapId: string): Promise<Map<number, CellPublic>> {
    if (this.cells?.mapId === mapId) return this.cells.byId;
    const byId = indexCells(await this.api.getCells(mapId));
    if (this.map?.id === mapId) this.cells = { mapId, byId };
    return byId;
  }

  /** Plan the objectives' routes between the start and the goal (all of them, or none on an error). */
  private async plan(objectives: readonly RouteObjective[]): Promise<void> {
    const map = this.map;
    if (!map || !this.start || !this.goal) return;
    let bodies;
    try {
      const vehicle = { band: this.band, speedMps: Number(this.panel.speed.value), clearanceM: Number(this.panel.clearance.value) };
      bodies = objectives.map((o) => routeRequest(this.start as RoutePick, this.goal as RoutePick, vehicle, o));
    } catch (err) {
      this.error = this.hooks.messageOf(err);
      this.render();
      return;
    }
    const seq = ++this.seq;
    this.planning = true;
    this.error = null;
    this.render();
    try {
      const [routes] = await Promise.all([Promise.all(bodies.map((b) => this.api.planRoute(map.id, b))), this.cellsOf(map.id)]);
      if (seq !== this.seq) return;
      this.routes = routes;
      this.shown = routes[0]?.objective ?? null;
    } catch (err) {
      if (seq !== this.seq) return;
      this.routes = [];
      this.shown = null;
      this.error = `Could not plan the route: ${this.hooks.messageOf(err)}`;
    } finally {
      if (seq === this.seq) this.planning = false;
    }
    this.draw();
    this.render();
  }

  private async queryVisibility(point: Vec3): Promise<void> {
    const map = this.map;
    if (!map) return;
    const seq = ++this.visSeq;
    this.visibility = { point, answer: null };
    this.render();
    try {
      const [answer] = await Promise.all([this.api.visibility(map.id, point), this.cellsOf(map.id)]);
      if (seq !== this.visSeq) return;
      this.visibility = { point, answer };
    } catch (err) {
      if (seq !== this.visSeq) return;
      this.visibility = null;
      this.error = `Could not find the cells that see the point: ${this.hooks.messageOf(err)}`;
    }
    this.draw();
    this.render();
  }

  private draw(): void {
    const layer = this.layer;
    if (!layer) return;
    const byId = this.cells?.byId;
    const cellsOf = (ids: readonly number[]): CellPublic[] => (byId ? ids.map((id) => byId.get(id)).filter((c): c is CellPublic => c !== undefined) : []);
    for (const objective of ROUTE_OBJECTIVES) {
      const r = this.routes.find((x) => x.objective === objective);
      // every compared route's polyline is drawn; the cells only of the one shown
      layer.setRoute(objective, r ? { polyline: r.polyline, cells: objective === this.shown ? cellsOf(r.cells) : [] } : null);
    }
    const point = (p: RoutePick | null): Vec3 | null => (p?.kind === 'point' || p?.kind === 'see' ? p.point : null);
    layer.setEndpoints(point(this.start), point(this.goal));
    const answer = this.visibility?.answer ?? null;
    const { colors } = visibilityColors(answer?.cells ?? []);
    layer.setVisibility(this.visibility?.point ?? null, cellsOf(answer?.cells.map((c) => c.cell) ?? []), colors);
    this.hooks.requestRender();
  }

  private render(): void {
    this.panel.render({
      clickMode: this.clickMode,
      start: this.start,
      goal: this.goal,
      planning: this.planning,
      error: this.error,
      routes: this.routes,
      shown: this.shown,
      visibility: this.visibility?.answer ?? null,
      visibilityLoading: this.visibility !== null && this.visibility.answer === null,
    });
  }
}
