import type { ApiClient } from './core/ApiClient.js';
import { ApiError } from './core/ApiError.js';
import { cellCenter, cellsOfKind, countByKind, indexCells, locateProbe, lodCounts, neighborPairs, parseCellId, type CellKindFilter } from './core/cells.js';
import { formatPercent } from './core/format.js';
import { jobIsActive } from './core/polling.js';
import { pvsPlan, type PvsPlan } from './core/pvs.js';
import type { CellKind, CellLod, CellPublic, CellPvs, MapPublic, Vec3 } from './core/types.js';
import type { CellsLayer, MapTiles, Viewer } from './three/index.js';
import { CellPanel, type CellSelectionView } from './ui/CellPanel.js';
import { CellsPanel, type CellPickMode, type CellsPanelState, type PvsRestMode } from './ui/CellsPanel.js';
import { PvsLegend } from './ui/PvsLegend.js';

/** Cached PVS and LOD answers (per map and cell). */
const ANSWER_CACHE = 16;

interface CellsData {
  key: string;
  mapId: string;
  cells: CellPublic[];
  byId: Map<number, CellPublic>;
}

interface Selection {
  mapId: string;
  view: CellSelectionView;
  plan: PvsPlan | null;
  thresholds: [number, number] | null;
  lodAnswer: CellLod | null;
}

export interface CellsHooks {
  requestRender: () => void;
  /** A cell was selected: the clicked feature's selection goes. */
  onCellSelected: () => void;
  /** A selected cell forces this level on the meshes (null: the LOD switch rules again). */
  onLodOverride: (level: 'fine' | null) => void;
  /** Describe an error for a panel. */
  messageOf: (err: unknown) => string;
}

/** What the cells look like now, for `window.navtiles.cells()`. */
export interface CellsSnapshot {
  mapId: string | null;
  loaded: boolean;
  total: number;
  byKind: Record<CellKind, number>;
  filter: CellKindFilter;
  boxesVisible: boolean;
  graphVisible: boolean;
  /** boxes and graph segments drawn now, and the boxes per kind */
  boxes: number;
  boxesByKind: Record<CellKind, number>;
  segments: number;
  pickMode: CellPickMode;
  restMode: PvsRestMode;
  selected: number | null;
  panel: CellsPanelState['kind'];
}

/** The selected cell, for `window.navtiles.selectedCell()`. */
export interface SelectedCellSnapshot {
  id: number;
  kind: CellKind;
  via: CellSelectionView['via'];
  point: [number, number, number] | null;
  pvsFaces: number;
  neighbors: number;
  loading: boolean;
  error: string | null;
  /** the PVS as fetched: triangles, those on planes */
  planFaces: number;
  planPlaneFaces: number;
  /** what the meshes in view show of it */
  painted: ReturnType<MapTiles['pvsStats']> | null;
  lod: CellSelectionView['lod'];
  thresholds: [number, number] | null;
  range: [number, number] | null;
  /** the LOD the meshes are drawn at now */
  lodMode: string | null;
}

/**
 * The navigation cells of the map shown: fetches them when the map has them (and again when its
 * nav job finishes while it is shown), draws them (CellsLayer), selects a cell by a click on its
 * box, by id or by locating the free space in front of a clicked surface, and then paints the
 * cell's PVS on the fine meshes (forced fine meanwhile) with its legend and LOD counts.
 */
export class CellsController {
  readonly side: HTMLElement;
  readonly card: HTMLElement;
  readonly legendRoot: HTMLElement;
  private readonly panel: CellsPanel;
  private readonly cellPanel: CellPanel;
  private readonly legend: PvsLegend;
  private readonly api: ApiClient;
  private readonly hooks: CellsHooks;

  private map: MapPublic | null = null;
  private data: CellsData | null = null;
  private loading: { key: string; promise: Promise<CellsData> } | null = null;
  private loadError: { key: string; message: string } | null = null;
  private readonly answers = new Map<string, Promise<[CellPvs, CellLod]>>();
  private filter: CellKindFilter = 'both';
  private boxesVisible = false;
  private graphVisible = false;
  private pickMode: CellPickMode = 'box';
  private restMode: PvsRestMode = 'dim';
  private selection: Selection | null = null;

  private viewer: Viewer | null = null;
  private tiles: MapTiles | null = null;
  private layer: CellsLayer | null = null;
  private layerKey: string | null = null;

  constructor(api: ApiClient, hooks: CellsHooks) {
    this.api = api;
    this.hooks = hooks;
    this.panel = new CellsPanel(
      {
        onBoxes: (v) => {
          this.boxesVisible = v;
          this.syncLayer();
        },
        onKind: (f) => {
          this.filter = f;
          this.syncLayer(true);
        },
        onGraph: (v) => {
          this.graphVisible = v;
          this.syncLayer();
        },
        onPickMode: (m) => {
          this.pickMode = m;
          this.renderPanel();
        },
        onRestMode: (m) => {
          this.restMode = m;
          this.repaint();
        },
        onCellId: (text) => this.selectTyped(text),
      },
      { boxes: this.boxesVisible, kind: this.filter, graph: this.graphVisible, pickMode: this.pickMode, restMode: this.restMode },
    );
    this.cellPanel = new CellPanel(() => this.clear());
    this.legend = new PvsLegend();
    this.side = this.panel.root;
    this.card = this.cellPanel.root;
    this.legendRoot = this.legend.root;
  }

  /** The map shown (null: none). Loads its cells once it has them. */
  setMap(map: MapPublic | null): void {
    if (map?.id !== this.map?.id) {
      this.clear();
      this.data = null;
      this.layerKey = null;
      this.syncLayer(true);
    }
    this.map = map;
    if (map && map.cells !== null) {
      const key = `${map.id}|${map.cells}`;
      if (this.data?.key !== key && this.loading?.key !== key && this.loadError?.key !== key) void this.load(map.id, key);
    }
    this.renderPanel();
  }

  /** The 3D view and the map's tiles appeared (the three.js layer is loaded). */
  attach(three: typeof import('./three/index.js'), viewer: Viewer, tiles: MapTiles): void {
    this.viewer = viewer;
    this.tiles = tiles;
    if (!this.layer) {
      this.layer = new three.CellsLayer();
      viewer.scene.add(this.layer.group);
    }
    this.layerKey = null;
    this.syncLayer(true);
  }

  /** The tiles went (another map, logout): drop the selection and the drawn cells. */
  detach(): void {
    this.clear();
    this.tiles = null;
    if (this.layer) {
      this.layer.dispose();
      this.layer = null;
      this.layerKey = null;
    }
    this.viewer?.requestRender();
  }

  /**
   * A click (not a drag) at normalised device coordinates on the Maps tab's view.
   * @returns true when the cells took it (a box or a located surface), false to let the planes have it.
   */
  handleClick(x: number, y: number): boolean {
    const data = this.data;
    const viewer = this.viewer;
    if (!data || !viewer || !this.map || this.map.id !== data.mapId) return false;
    if (this.pickMode === 'box') {
      if (!this.layer || this.layer.boxesDrawn === 0) return false;
      const id = this.layer.pick(x, y, viewer.camera);
      if (id === null) this.clear();
      else this.select(id, 'box', null);
      return true;
    }
    if (this.pickMode === 'surface') {
      const hit = this.tiles?.pickFeature(x, y, viewer.camera) ?? null;
      if (!hit) {
        this.clear();
        return true;
      }
      const probe = locateProbe(hit.point, viewer.camera.position.toArray() as Vec3, data.cells);
      if (!probe) {
        this.panel.setIdError('No cell lies in front of that surface (try a point with open sky in front of it).');
        return true;
      }
      void this.locate(data, probe.point);
      return true;
    }
    return false;
  }

  /** Select a cell and show its PVS and LOD. */
  select(cellId: number, via: CellSelectionView['via'], point: [number, number, number] | null): void {
    const data = this.data;
    const cell = data?.byId.get(cellId);
    if (!data || !cell) return;
    this.panel.setIdError(null);
    this.hooks.onCellSelected();
    const view: CellSelectionView = { cell, via, point, lod: null, painted: null, loading: true, error: null };
    const sel: Selection = { mapId: data.mapId, view, plan: null, thresholds: null, lodAnswer: null };
    this.selection = sel;
    this.layer?.setSelected(cell);
    this.tiles?.setLodOverride('fine');
    this.hooks.onLodOverride('fine');
    this.tiles?.setPvs(null, false);
    this.legend.render(null);
    this.cellPanel.render(view);
    this.renderPanel();
    this.hooks.requestRender();
    this.answersOf(data.mapId, cellId).then(
      ([pvs, lod]) => {
        if (this.selection !== sel) return;
        let plan: PvsPlan;
        try {
          plan = pvsPlan(pvs, lod.thresholds);
        } catch (err) {
          this.fail(sel, this.hooks.messageOf(err));
          return;
        }
        sel.plan = plan;
        sel.thresholds = plan.thresholds;
        sel.lodAnswer = lod;
        sel.view = { ...sel.view, lod: lodCounts(lod), loading: false };
        this.tiles?.setPvs(plan, this.restMode === 'hide');
        this.legend.render({ cellId, range: plan.range, thresholds: plan.thresholds, faces: plan.faces });
        this.refresh();
      },
      (err) => {
        if (this.selection === sel) this.fail(sel, `Could not load the cell’s PVS and LOD: ${this.hooks.messageOf(err)}`);
      },
    );
  }

  /** Drop the selected cell: the meshes follow the LOD switch again, unpainted. */
  clear(): void {
    if (!this.selection) return;
    this.selection = null;
    this.layer?.setSelected(null);
    this.tiles?.setPvs(null, false);
    this.tiles?.setLodOverride(null);
    this.hooks.onLodOverride(null);
    this.cellPanel.render(null);
    this.legend.render(null);
    this.renderPanel();
    this.hooks.requestRender();
  }

  /** Update the selected cell's card with what the meshes in view show now (tiles keep arriving). */
  refresh(): void {
    const sel = this.selection;
    if (!sel) return;
    if (sel.plan && this.tiles) {
      const p = this.tiles.pvsStats();
      sel.view = { ...sel.view, painted: { faces: p.faces, unnamedResidualFaces: p.unnamedResidualFaces, missing: p.missing } };
    }
    this.cellPanel.render(sel.view);
  }

  snapshot(): CellsSnapshot {
    const d = this.data;
    const l = this.layer;
    return {
      mapId: d?.mapId ?? null,
      loaded: d !== null,
      total: d?.cells.length ?? 0,
      byKind: d ? countByKind(d.cells) : { ground: 0, aerial: 0 },
      filter: this.filter,
      boxesVisible: this.boxesVisible,
      graphVisible: this.graphVisible,
      boxes: l?.boxesDrawn ?? 0,
      boxesByKind: l?.boxesByKind ?? { ground: 0, aerial: 0 },
      segments: l?.segmentsDrawn ?? 0,
      pickMode: this.pickMode,
      restMode: this.restMode,
      selected: this.selection?.view.cell.id ?? null,
      panel: this.panelState().kind,
    };
  }

  selectedSnapshot(): SelectedCellSnapshot | null {
    const s = this.selection;
    if (!s) return null;
    const c = s.view.cell;
    return {
      id: c.id,
      kind: c.kind,
      via: s.view.via,
      point: s.view.point,
      pvsFaces: c.pvs_faces,
      neighbors: c.neighbors.length,
      loading: s.view.loading,
      error: s.view.error,
      planFaces: s.plan?.faces ?? 0,
      planPlaneFaces: s.plan?.planeFaces ?? 0,
      painted: s.plan && this.tiles ? this.tiles.pvsStats() : null,
      lod: s.view.lod,
      thresholds: s.thresholds,
      range: s.plan?.range ?? null,
      lodMode: this.tiles?.effectiveLodMode ?? null,
    };
  }

  /** The colours PVS faces are drawn with now (sRGB 0xRRGGBB, null where not in view). */
  faceColors(samples: readonly (readonly [number, number])[]): Array<{ feature: number; face: number; color: number | null; inPvs: boolean | null }> {
    return samples.map(([feature, face]) => {
      const c = this.tiles?.pvsFaceColor(feature, face) ?? null;
      return { feature, face, color: c?.color ?? null, inPvs: c?.inPvs ?? null };
    });
  }

  /** Map-local centre of a cell of the map shown, or null. */
  cellCenter(cellId: number): Vec3 | null {
    const c = this.data?.byId.get(cellId);
    return c ? cellCenter(c) : null;
  }

  private async load(mapId: string, key: string): Promise<void> {
    const promise = this.api.getCells(mapId).then((cells): CellsData => ({ key, mapId, cells, byId: indexCells(cells) }));
    this.loading = { key, promise };
    this.loadError = null;
    this.renderPanel();
    try {
      const data = await promise;
      if (this.loading?.key !== key) return;
      this.loading = null;
      if (this.map?.id !== mapId) return;
      this.data = data;
      this.syncLayer(true);
    } catch (err) {
      if (this.loading?.key !== key) return;
      this.loading = null;
      this.loadError = { key, message: `Could not load the cells: ${this.hooks.messageOf(err)}` };
    }
    this.renderPanel();
  }

  private answersOf(mapId: string, cellId: number): Promise<[CellPvs, CellLod]> {
    const key = `${mapId}:${cellId}`;
    let p = this.answers.get(key);
    if (p) {
      this.answers.delete(key);
      this.answers.set(key, p);
      return p;
    }
    p = Promise.all([this.api.getCellPvs(mapId, cellId), this.api.getCellLod(mapId, cellId)]);
    this.answers.set(key, p);
    p.catch(() => {
      if (this.answers.get(key) === p) this.answers.delete(key);
    });
    while (this.answers.size > ANSWER_CACHE) this.answers.delete(this.answers.keys().next().value as string);
    return p;
  }

  private async locate(data: CellsData, point: Vec3): Promise<void> {
    let id: number;
    try {
      id = await this.api.locateCell(data.mapId, point);
    } catch (err) {
      const msg = err instanceof ApiError && err.status === 404 ? 'No cell holds the point in front of that surface.' : `Could not locate the cell: ${this.hooks.messageOf(err)}`;
      this.panel.setIdError(msg);
      return;
    }
    if (this.data !== data) return;
    this.select(id, 'locate', [point[0], point[1], point[2]]);
  }

  private selectTyped(text: string): void {
    const data = this.data;
    if (!data) return;
    const id = parseCellId(text, data.byId);
    if (id === null) {
      this.panel.setIdError(`No cell ${JSON.stringify(text.trim())}: the ids of this map's cells are 0 to ${data.cells.length - 1}.`);
      return;
    }
    this.select(id, 'id', null);
  }

  private fail(sel: Selection, message: string): void {
    sel.view = { ...sel.view, loading: false, error: message };
    this.cellPanel.render(sel.view);
  }

  /** Paint the selected cell again (the rest mode changed). */
  private repaint(): void {
    const sel = this.selection;
    if (sel?.plan) this.tiles?.setPvs(sel.plan, this.restMode === 'hide');
    this.refresh();
  }

  /** Draw the cells of the filter, their graph and the toggles' visibility. */
  private syncLayer(rebuild = false): void {
    const layer = this.layer;
    const data = this.data;
    if (layer) {
      const key = data ? `${data.key}|${this.filter}` : null;
      if (rebuild || key !== this.layerKey) {
        const shown = data ? cellsOfKind(data.cells, this.filter) : [];
        layer.setBoxes(shown);
        layer.setGraph(data?.byId ?? new Map(), neighborPairs(shown));
        this.layerKey = key;
      }
      layer.setBoxesVisible(this.boxesVisible && data !== null);
      layer.setGraphVisible(this.graphVisible && data !== null);
    }
    this.renderPanel();
    this.hooks.requestRender();
  }

  private panelState(): CellsPanelState {
    const m = this.map;
    if (!m) return { kind: 'none' };
    if (m.cells === null) {
      const job = m.job;
      if (job && job.kind === 'build_nav' && jobIsActive(job)) {
        return { kind: 'building', text: `The navigation cells are being built: ${job.state}${job.stage ? ` · ${job.stage}` : ''} · ${formatPercent(job.progress)}` };
      }
      const failed = job && job.kind === 'build_nav' && job.state === 'failed';
      return { kind: 'unavailable', text: failed ? `The navigation job failed: ${job.error?.message ?? 'no message'}` : 'This map has no navigation cells.' };
    }
    const d = this.data;
    if (d && d.mapId === m.id) {
      return { kind: 'ready', total: d.cells.length, byKind: countByKind(d.cells), boxes: this.layer?.boxesDrawn ?? 0, segments: this.layer?.segmentsDrawn ?? 0 };
    }
    if (this.loadError) return { kind: 'error', text: this.loadError.message };
    return { kind: 'loading' };
  }

  private renderPanel(): void {
    this.panel.render(this.panelState());
  }
}
