import { ApiClient } from './core/ApiClient.js';
import { ApiError } from './core/ApiError.js';
import { CellsController } from './CellsController.js';
import { debugView, type DebugView } from './DebugView.js';
import { LocalizeController } from './LocalizeController.js';
import { MissionController } from './MissionController.js';
import { RoutesController } from './RoutesController.js';
import { ToursController } from './ToursController.js';
import { VersionsController } from './VersionsController.js';
import { emptyLodFaces } from './core/lod.js';
import { indexPlanes, planeRings } from './core/planes.js';
import { Poller } from './core/polling.js';
import { canUseOps, chooseMap, initialState, isViewable, tabFromHash, viewFor, type AppState, type Tab } from './core/state.js';
import { Store } from './core/Store.js';
import { isSignedUrl, TileAccess, unsignedUrl } from './core/tileAccess.js';
import { takeTokenFromUrl, TokenStore } from './core/TokenStore.js';
import type { MapPublic, PlanePublic, StreamLod } from './core/types.js';
import { OpsDashboard } from './OpsDashboard.js';
import type { ColorMode, FeatureOutline, FeaturePick, MapTiles, MeshColorMode, OpsLayer, Viewer } from './three/index.js';
import { el } from './ui/dom.js';
import { FeaturePanel, type FeatureSelection } from './ui/FeaturePanel.js';
import { HeaderBar } from './ui/HeaderBar.js';
import { LoginView } from './ui/LoginView.js';
import { MapInfo } from './ui/MapInfo.js';
import { MapList } from './ui/MapList.js';
import { MapPicker } from './ui/MapPicker.js';
import { StoragePanel } from './ui/StoragePanel.js';
import { Tabs } from './ui/Tabs.js';
import { UploadForm } from './ui/UploadForm.js';

const DEFAULT_POINT_SIZE = 2;
/** The ops overlay is redrawn at most this often while events stream in, ms. */
const OVERLAY_MIN_INTERVAL_MS = 200;
/** A press on the canvas that moves less than this (px) is a click, not a drag. */
const CLICK_SLOP_PX = 5;
/** The size unit of the ops markers on screen (a pin head is about this tall), px. */
const MARKER_PX = 14;
/** The heat layer is re-draped on the terrain at most this often while tiles arrive, ms. */
const GROUND_MIN_INTERVAL_MS = 1000;

/** A map's details and planes, fetched once per map. */
interface MapExtras {
  details?: Promise<MapPublic>;
  planes?: Promise<Map<number, PlanePublic>>;
}

function messageOf(err: unknown): string {
  if (err instanceof ApiError) return err.describe();
  return err instanceof Error ? err.message : String(err);
}

/** Wires the API client, the state and the panels to the 3D view. */
export class App {
  private readonly store = new Store<AppState>(initialState());
  private readonly api = new ApiClient('', null);
  private readonly tokens = new TokenStore(window.localStorage);
  private readonly poller: Poller;

  private readonly header: HeaderBar;
  private readonly login: LoginView;
  private readonly upload: UploadForm;
  private readonly list: MapList;
  private readonly info: MapInfo;
  private readonly viewport: HTMLElement;
  private readonly placeholder: HTMLElement;
  private readonly tabs: Tabs;
  private readonly picker: MapPicker;
  private readonly ops: OpsDashboard;
  private readonly featurePanel: FeaturePanel;
  private readonly storage: StoragePanel;
  private readonly cells: CellsController;
  private readonly mission: MissionController;
  private readonly routes: RoutesController;
  private readonly localize: LocalizeController;
  private readonly tours: ToursController;
  private readonly versions: VersionsController;

  private viewer: Viewer | null = null;
  private three: Promise<typeof import('./three/index.js')> | null = null;
  private threeModule: typeof import('./three/index.js') | null = null;
  private tiles: MapTiles | null = null;
  private shownKey: string | null = null;
  /** the shown map's signed tile URLs, when the server signs them */
  private tileAccess: TileAccess | null = null;
  private loadErrors: string[] = [];
  private pointSize = DEFAULT_POINT_SIZE;
  private colorMode: ColorMode = 'source';
  private meshColorMode: MeshColorMode = 'feature';
  /** the Versions panel draws the map in neutral grey under its footprints */
  private neutralMap = false;
  private lodMode: StreamLod = 'auto';
  private pointsVisible = true;
  private readonly extras = new Map<string, MapExtras>();
  private outline: FeatureOutline | null = null;
  /** The clicked feature of the map shown (cleared when another map is shown). */
  private selection: { mapId: string; sel: FeatureSelection } | null = null;
  private statsQueued = false;
  private opsLayer: OpsLayer | null = null;
  private opsLayerMapId: string | null = null;
  private overlayShown: object | null = null;
  private overlayTimer: number | null = null;
  private overlayLast = 0;
  private groundRevision = -1;
  private groundAt = 0;
  private fitTimer: number | null = null;

  constructor(root: HTMLElement) {
    this.header = new HeaderBar(() => this.logout(null));
    this.login = new LoginView((key) => void this.tryLogin(key));
    this.upload = new UploadForm(
      (req, onProgress) => this.api.uploadMap(req, onProgress),
      (created) => {
        this.store.set({ uploadedMapId: created.map_id });
        void this.poller.poke();
      },
    );
    this.list = new MapList({
      onSelect: (id) => this.select(id),
      onDelete: async (id) => {
        await this.api.deleteMap(id);
        await this.poller.poke();
      },
      onRetry: async (jobId) => {
        await this.api.retryJob(jobId);
        await this.poller.poke();
      },
    });
    this.info = new MapInfo(
      {
        onPointSize: (px) => {
          this.pointSize = px;
          this.tiles?.setPointSize(px);
        },
        onColorMode: (mode) => {
          this.colorMode = mode;
          this.tiles?.setColorMode(mode);
        },
        onShowPoints: (visible) => {
          this.pointsVisible = visible;
          this.tiles?.setPointsVisible(visible);
        },
        onMeshColorMode: (mode) => {
          this.meshColorMode = mode;
          this.tiles?.setMeshColorMode(this.drawnMeshColorMode());
        },
        onLodMode: (mode) => {
          this.lodMode = mode;
          this.tiles?.setLodMode(mode);
        },
        onResetView: () => {
          const m = this.selectedMap();
          if (m && this.viewer) this.viewer.frameBounds(m.bounds);
        },
      },
      {
        pointSize: DEFAULT_POINT_SIZE,
        colorMode: this.colorMode,
        pointsVisible: this.pointsVisible,
        meshColorMode: this.meshColorMode,
        lodMode: this.lodMode,
      },
    );
    this.featurePanel = new FeaturePanel(() => this.clearSelection());
    this.storage = new StoragePanel();
    this.cells = new CellsController(this.api, {
      requestRender: () => this.viewer?.requestRender(),
      onCellSelected: () => this.clearSelection(),
      onLodOverride: (level) => this.info.setLodOverride(level),
      messageOf,
    });
    this.mission = new MissionController(this.api, { requestRender: () => this.viewer?.requestRender(), messageOf });
    this.routes = new RoutesController(this.api, { requestRender: () => this.viewer?.requestRender(), messageOf });
    this.mission.side.append(this.routes.root);
    this.localize = new LocalizeController(this.api, {
      requestRender: () => this.viewer?.requestRender(),
      messageOf,
      missionPath: () => this.mission.path(),
    });
    this.tours = new ToursController(this.api, { requestRender: () => this.viewer?.requestRender(), messageOf });
    this.versions = new VersionsController(this.api, {
      requestRender: () => this.viewer?.requestRender(),
      messageOf,
      onNeutralMap: (on) => {
        this.neutralMap = on;
        this.tiles?.setMeshColorMode(this.drawnMeshColorMode());
        this.viewer?.requestRender();
      },
    });
    this.tabs = new Tabs((tab) => this.setTab(tab));
    this.picker = new MapPicker((id) => this.select(id));
    this.ops = new OpsDashboard(
      this.api,
      (reason) => this.logout(reason),
      () => this.queueOverlay(),
      (e) => {
        this.setTab('maps');
        this.routes.setGoalEvent(e);
      },
    );
    this.placeholder = el('div', { id: 'viewport-message', class: 'viewport-message' });
    this.viewport = el('main', { id: 'viewport' }, this.placeholder, this.ops.legendRoot, this.featurePanel.root, this.cells.card, this.cells.legendRoot);
    const side = el(
      'aside',
      { id: 'side' },
      this.tabs.root,
      el('div', { id: 'maps-side', class: 'maps-only' }, this.upload.root, this.list.root, this.info.root, this.versions.side, this.cells.side, this.mission.side, this.tours.side, this.localize.side, this.storage.root),
      this.picker.root,
      this.ops.side,
    );
    const stage = el('div', { id: 'stage' }, this.viewport, this.ops.eventsSection);
    root.append(this.header.root, el('div', { id: 'body' }, side, stage), this.login.root);

    this.poller = new Poller(
      () => this.api.listMaps(),
      (maps) => this.onMaps(maps),
      (err) => this.onPollError(err),
    );
    this.store.subscribe((s, prev) => this.render(s, prev));
  }

  /** Read a `?token=` login link (then drop it from the address bar), or the stored key. */
  start(): void {
    const { token, cleanedUrl } = takeTokenFromUrl(window.location.href);
    if (cleanedUrl !== window.location.href) window.history.replaceState(window.history.state, '', cleanedUrl);
    if (token) this.tokens.set(token);
    this.store.set({ tab: tabFromHash(window.location.hash) });
    const key = this.tokens.get();
    this.render(this.store.get(), null);
    if (key) void this.tryLogin(key);
    else this.login.show(null);
  }

  /** The read-only view of `window.navtiles` (see DebugView.ts). */
  debugView(): DebugView {
    return debugView({
      view: () => this.store.get().view,
      selectedMapId: () => this.store.get().selectedMapId,
      tab: () => this.currentTab(),
      tiles: () => this.tiles,
      viewer: () => this.viewer,
      loadErrors: () => this.loadErrors,
      opsLayer: () => this.opsLayer,
      overlayVisible: () => this.overlayVisible(),
      markerOnScreen: (eventId) => this.markerOnScreen(eventId),
      toScreen: (p) => this.toScreen(p),
      meshColorMode: () => this.meshColorMode,
      lodMode: () => this.lodMode,
      pointsVisible: () => this.pointsVisible,
      selection: () => this.selection?.sel ?? null,
      outline: () => this.outline,
      ops: this.ops,
      cells: this.cells,
      mission: this.mission,
      routes: this.routes,
      localize: this.localize,
      tours: this.tours,
      versions: this.versions,
    });
  }

  private async tryLogin(key: string): Promise<void> {
    this.login.setBusy(true);
    this.api.setToken(key);
    try {
      const identity = await this.api.me();
      this.tokens.set(key);
      this.login.hide();
      this.store.set({ identity, loginError: null, view: viewFor(identity, this.selectedMap()) });
      this.poller.start();
      if (this.store.get().tab === 'ops' && canUseOps(identity)) this.ops.start();
    } catch (err) {
      if (err instanceof ApiError && err.unauthorized) this.tokens.clear();
      this.api.setToken(null);
      const msg = err instanceof ApiError && err.unauthorized ? `Login failed: ${err.message}` : `Login failed: ${messageOf(err)}`;
      this.store.set({ identity: null, loginError: msg, view: 'login' });
      this.login.show(msg);
    }
  }

  private logout(reason: string | null): void {
    this.poller.stop();
    this.ops.stop();
    this.tokens.clear();
    this.api.setToken(null);
    this.closeTiles();
    this.store.set({ ...initialState(), loginError: reason, tab: this.store.get().tab });
    this.login.show(reason);
  }

  private setTab(tab: Tab): void {
    const s = this.store.get();
    if (tab === 'ops' && !canUseOps(s.identity)) return;
    const url = new URL(window.location.href);
    url.hash = tab === 'ops' ? 'ops' : '';
    window.history.replaceState(window.history.state, '', `${url.pathname}${url.search}${url.hash}`);
    this.store.set({ tab });
    if (tab === 'ops') this.ops.start();
  }

  private select(id: string): void {
    const s = this.store.get();
    this.store.set({ selectedMapId: id, userSelected: true, view: viewFor(s.identity, s.maps.find((m) => m.id === id)) });
  }

  private onMaps(maps: MapPublic[]): void {
    const s = this.store.get();
    const choice = chooseMap(maps, s.selectedMapId, s.userSelected);
    const selected = maps.find((m) => m.id === choice.selectedMapId);
    this.store.set({ maps, mapsError: null, ...choice, view: viewFor(s.identity, selected) });
  }

  private onPollError(err: unknown): void {
    if (err instanceof ApiError && err.unauthorized) {
      this.logout(`Your key is no longer accepted: ${err.message}`);
      return;
    }
    this.store.set({ mapsError: `Could not refresh the map list: ${messageOf(err)}` });
  }

  private selectedMap(): MapPublic | undefined {
    const s = this.store.get();
    return s.maps.find((m) => m.id === s.selectedMapId);
  }

  /** The tab shown: an ingest key cannot read events, so it stays on the maps tab. */
  private currentTab(s: AppState = this.store.get()): Tab {
    return s.tab === 'ops' && (s.identity === null || canUseOps(s.identity)) ? 'ops' : 'maps';
  }

  private render(s: AppState, prev: AppState | null): void {
    const tab = this.currentTab(s);
    document.body.dataset.view = s.view;
    document.body.dataset.tab = tab;
    this.tabs.render(tab, s.identity === null || canUseOps(s.identity));
    this.header.render(s.identity);
    this.list.render(s.maps, s.selectedMapId, s.identity?.role === 'admin', s.uploadedMapId);
    this.list.setStatus(s.mapsError);
    // Uploading creates maps: an admin's right (operators read maps, ingest keys post reports).
    this.upload.root.hidden = s.identity?.role !== 'admin';
    this.upload.render(s.maps);
    const selected = s.maps.find((m) => m.id === s.selectedMapId) ?? null;
    this.info.render(selected);
    this.picker.render(s.maps, s.selectedMapId);
    this.ops.setMap(isViewable(selected) ? selected : null);
    this.cells.setMap(s.view === 'viewing' && isViewable(selected) ? selected : null);
    this.mission.setMap(s.view === 'viewing' && isViewable(selected) ? selected : null);
    this.routes.setMap(s.view === 'viewing' && isViewable(selected) ? selected : null);
    this.localize.setMap(s.view === 'viewing' && isViewable(selected) ? selected : null);
    this.tours.setMap(s.view === 'viewing' && isViewable(selected) ? selected : null);
    this.versions.setMap(s.view === 'viewing' && isViewable(selected) ? selected : null);
    if (!prev || prev.selectedMapId !== s.selectedMapId || prev.maps !== s.maps || prev.view !== s.view) {
      this.syncTiles(s, selected);
    }
    if (!prev || prev.tab !== s.tab) this.queueOverlay();
  }

  /** The mesh colours drawn: the selector's, or the tiles' own grey under the Versions panel's footprints. */
  private drawnMeshColorMode(): MeshColorMode {
    return this.neutralMap ? 'natural' : this.meshColorMode;
  }

  private overlayVisible(): boolean {
    return this.currentTab() === 'ops' && this.opsLayer !== null && this.opsLayer.group.visible;
  }

  /** Redraw the ops overlay soon (at most every OVERLAY_MIN_INTERVAL_MS). */
  private queueOverlay(): void {
    if (this.overlayTimer !== null) return;
    const wait = Math.max(0, this.overlayLast + OVERLAY_MIN_INTERVAL_MS - performance.now());
    this.overlayTimer = window.setTimeout(() => {
      this.overlayTimer = null;
      this.overlayLast = performance.now();
      this.syncOverlay();
    }, wait);
  }

  /** Put the dashboard's sensors, events and heat layer over the shown map (Ops tab only). */
  private syncOverlay(): void {
    const s = this.store.get();
    const selected = this.selectedMap();
    const three = this.threeModule;
    const showing = this.currentTab(s) === 'ops' && s.identity !== null && this.viewer !== null && this.tiles !== null && isViewable(selected) && three !== null;
    if (!showing) {
      if (this.opsLayer) {
        this.opsLayer.group.visible = false;
        this.viewer?.requestRender();
      }
      return;
    }
    const viewer = this.viewer as Viewer;
    const tiles = this.tiles as MapTiles;
    if (!this.opsLayer || this.opsLayerMapId !== selected.id) {
      this.disposeOverlay();
      const [sx, sy, sz] = [0, 1, 2].map((i) => selected.bounds.max[i] - selected.bounds.min[i]);
      this.opsLayer = new three.OpsLayer(Math.hypot(sx, sy, sz), selected.bounds.min[2]);
      this.groundRevision = -1;
      this.groundAt = 0;
      this.opsLayerMapId = selected.id;
      viewer.scene.add(this.opsLayer.group);
      this.fitOverlay();
    }
    const layer = this.opsLayer;
    layer.group.visible = true;
    const ecef = tiles.georeferenced ? (p: [number, number, number]) => tiles.ecefToLocal(p) : null;
    const o = this.ops.overlay(selected.id, selected.bounds, ecef);
    if (o !== this.overlayShown) {
      const prev = this.overlayShown as typeof o | null;
      layer.setSensors(o.sensors);
      layer.setEvents(o.events);
      if (!prev || prev.heat !== o.heat) layer.setHeat(o.heat, o.heat?.covered ?? 0);
      this.overlayShown = o;
    }
    viewer.requestRender();
  }

  /** Keep the ops markers about MARKER_PX pixels big at the orbit distance, and on the ground the tiles show. */
  private fitOverlay(): void {
    const layer = this.opsLayer;
    const viewer = this.viewer;
    if (!layer || !viewer || !layer.group.visible) return;
    const cam = viewer.camera;
    const dist = cam.position.distanceTo(viewer.controls.target);
    const h = Math.max(1, viewer.container.clientHeight);
    const metresPerPx = (2 * dist * Math.tan((cam.fov * Math.PI) / 360)) / h;
    let changed = layer.setMarkerSize(metresPerPx * MARKER_PX);
    // The terrain firms up as tiles arrive: drape again at most once a second.
    const tiles = this.tiles;
    if (tiles && tiles.groundRevision !== this.groundRevision) {
      const now = performance.now();
      if (now - this.groundAt >= GROUND_MIN_INTERVAL_MS) {
        this.groundRevision = tiles.groundRevision;
        this.groundAt = now;
        layer.setGround(tiles.groundSurface());
        changed = true;
      } else {
        this.queueOverlayFit();
      }
    }
    if (changed) viewer.requestRender();
  }

  private markerOnScreen(eventId: string): [number, number] | null {
    const p = this.overlayVisible() ? this.opsLayer?.eventMarkerPosition(eventId) : null;
    return p ? this.toScreen(p) : null;
  }

  /** A map-local point in page pixels, or null when it is not in the view. */
  private toScreen(p: readonly [number, number, number]): [number, number] | null {
    const viewer = this.viewer;
    if (!viewer) return null;
    const ndc = viewer.project(p);
    if (!ndc || Math.abs(ndc[0]) > 1 || Math.abs(ndc[1]) > 1) return null;
    const r = viewer.renderer.domElement.getBoundingClientRect();
    return [r.left + ((ndc[0] + 1) / 2) * r.width, r.top + ((1 - ndc[1]) / 2) * r.height];
  }

  /** Run fitOverlay again a little later (the terrain changed while a re-drape was too recent). */
  private queueOverlayFit(): void {
    if (this.fitTimer !== null) return;
    this.fitTimer = window.setTimeout(() => {
      this.fitTimer = null;
      this.fitOverlay();
    }, GROUND_MIN_INTERVAL_MS);
  }

  private disposeOverlay(): void {
    if (this.opsLayer) {
      this.opsLayer.dispose();
      this.opsLayer = null;
      this.opsLayerMapId = null;
      this.overlayShown = null;
      this.viewer?.requestRender();
    }
  }

  /** Show the selected map's tileset, or a message saying why nothing is shown. */
  private syncTiles(s: AppState, selected: MapPublic | null): void {
    if (s.view !== 'viewing' || !isViewable(selected)) {
      this.closeTiles();
      let msg = '';
      if (s.view === 'maps') {
        if (selected && selected.state === 'processing') msg = `“${selected.name}” is still being built…`;
        else if (selected && selected.state === 'failed') msg = `“${selected.name}” failed to build.`;
        else if (s.maps.length === 0) msg = 'No maps yet.';
        else {
          const building = s.maps.find((m) => m.state === 'processing');
          msg = building ? `“${building.name}” is being built…` : 'Select a map to view it.';
        }
      }
      this.placeholder.textContent = msg;
      this.placeholder.hidden = msg === '';
      return;
    }
    // a signed URL's token changes with every map answer: the same tileset whatever token it carries
    const key = `${selected.id}|${unsignedUrl(selected.tileset_url)}`;
    if (key === this.shownKey) return;
    this.closeTiles();
    this.shownKey = key;
    void this.showTiles(key, selected);
  }

  /** Load the three.js layer on first use, then open the map's tileset (unless the choice changed meanwhile). */
  private async showTiles(key: string, selected: MapPublic & { tileset_url: string }): Promise<void> {
    this.placeholder.hidden = false;
    this.placeholder.textContent = 'Loading the 3D view…';
    let three: typeof import('./three/index.js');
    try {
      this.three ??= import('./three/index.js');
      three = await this.three;
      this.threeModule = three;
    } catch (err) {
      this.three = null;
      this.placeholder.textContent = `Could not load the 3D view: ${messageOf(err)}`;
      return;
    }
    if (this.shownKey !== key) return;
    let access: TileAccess | null = null;
    if (isSignedUrl(selected.tileset_url)) {
      // the server signs tile URLs: a token of our own, renewed while the map is shown, on every tile URL
      access = new TileAccess(this.api, selected.id);
      try {
        await access.refresh();
      } catch (err) {
        this.placeholder.textContent = `Could not get a tile token: ${messageOf(err)}`;
        return;
      }
      if (this.shownKey !== key) return;
      access.onError = (message) => {
        this.loadErrors.push(message);
        this.queueStats();
      };
      access.start();
      this.tileAccess = access;
      this.api.setTileAccess(access);
    }
    const viewer = this.ensureViewer(three);
    if (!viewer) return;
    this.placeholder.hidden = true;
    this.loadErrors = [];
    this.tiles = new three.MapTiles({
      url: this.api.resolve(access ? access.tilesetUrl : selected.tileset_url),
      headers: this.api.authHeaders(),
      signUrl: access ? (url) => access.sign(url) : undefined,
      bounds: selected.bounds,
      camera: viewer.camera,
      renderer: viewer.renderer,
      pointSize: this.pointSize,
      colorMode: this.colorMode,
      meshColorMode: this.drawnMeshColorMode(),
      lodMode: this.lodMode,
      pointsVisible: this.pointsVisible,
      onChange: () => {
        viewer.requestRender();
        this.queueStats();
      },
      onError: (message) => {
        this.loadErrors.push(message);
        this.queueStats();
      },
    });
    viewer.scene.add(this.tiles.group);
    this.cells.attach(three, viewer, this.tiles);
    this.mission.attach(three, viewer, this.tiles);
    this.routes.attach(three, viewer, this.tiles);
    this.localize.attach(three, viewer);
    this.tours.attach(three, viewer);
    this.versions.attach(three, viewer, this.tiles);
    this.outline ??= new three.FeatureOutline();
    viewer.scene.add(this.outline.group);
    viewer.frameBounds(selected.bounds);
    this.queueStats();
    this.queueOverlay();
    this.loadExtras(selected.id);
  }

  /** The map's details (for the storage report) and planes (for the descriptors), fetched once per map. */
  private extrasOf(mapId: string): MapExtras {
    let e = this.extras.get(mapId);
    if (!e) {
      e = {};
      this.extras.set(mapId, e);
    }
    return e;
  }

  private planesOf(mapId: string): Promise<Map<number, PlanePublic>> {
    const e = this.extrasOf(mapId);
    if (!e.planes) {
      const p = this.api.getPlanes(mapId).then(indexPlanes);
      e.planes = p;
      // A failed fetch may be retried by the next click.
      p.catch(() => {
        if (e.planes === p) e.planes = undefined;
      });
    }
    return e.planes;
  }

  /** Fetch what the panels need of a shown map: its storage report, and its planes ahead of a click. */
  private loadExtras(mapId: string): void {
    const e = this.extrasOf(mapId);
    if (!e.details) {
      const p = this.api.getMap(mapId);
      e.details = p;
      p.catch(() => {
        if (e.details === p) e.details = undefined;
      });
    }
    this.storage.render(mapId, null, 'Loading the storage report…');
    e.details.then(
      (m) => {
        if (this.store.get().selectedMapId !== mapId) return;
        const report = m.report?.storage ?? null;
        this.storage.render(mapId, report, report ? null : 'This map has no storage report.');
        this.tiles?.setResidualPieces(report?.residual?.pieces ?? null);
      },
      (err) => {
        if (this.store.get().selectedMapId === mapId) this.storage.render(mapId, null, `Could not load the storage report: ${messageOf(err)}`);
      },
    );
    this.planesOf(mapId).catch(() => {
      // reported when a plane is clicked
    });
  }

  /** Show what was clicked on the map: a plane's descriptor (highlighted, outlined) or a non-planar piece. */
  private async selectFeature(pick: FeaturePick | null): Promise<void> {
    const mapId = this.store.get().selectedMapId;
    if (!pick || !mapId || !this.tiles) {
      this.clearSelection();
      return;
    }
    if (pick.feature < 0) {
      this.cells.clear();
      this.setSelection(mapId, { kind: 'residual', lod: pick.lod });
      this.tiles.setSelectedFeature(null);
      this.outline?.clear();
      this.viewer?.requestRender();
      return;
    }
    const feature = pick.feature;
    this.cells.clear();
    this.tiles.setSelectedFeature(feature);
    this.outline?.clear();
    const sel: FeatureSelection = { kind: 'plane', feature, lod: pick.lod, plane: null, loading: true, error: null };
    this.setSelection(mapId, sel);
    let plane: PlanePublic | null = null;
    let error: string | null = null;
    try {
      plane = (await this.planesOf(mapId)).get(feature) ?? null;
    } catch (err) {
      error = `Could not load the planes: ${messageOf(err)}`;
    }
    if (this.selection?.sel !== sel) return;
    this.setSelection(mapId, { ...sel, plane, loading: false, error });
    if (plane) this.outline?.show(planeRings(plane));
    this.viewer?.requestRender();
  }

  private setSelection(mapId: string, sel: FeatureSelection): void {
    this.selection = { mapId, sel };
    this.featurePanel.render(sel);
  }

  private clearSelection(): void {
    this.selection = null;
    this.featurePanel.render(null);
    this.tiles?.setSelectedFeature(null);
    this.outline?.clear();
    this.viewer?.requestRender();
  }

  private ensureViewer(three: typeof import('./three/index.js')): Viewer | null {
    if (this.viewer) return this.viewer;
    try {
      this.viewer = new three.Viewer(this.viewport);
      this.viewer.onBeforeRender(() => {
        const loading = this.tiles?.update() ?? false;
        this.queueStats();
        this.fitOverlay();
        return loading;
      });
      this.listenForPicks(this.viewer);
      return this.viewer;
    } catch (err) {
      this.placeholder.hidden = false;
      this.placeholder.textContent = `This browser cannot show 3D tiles (WebGL failed: ${messageOf(err)}).`;
      return null;
    }
  }

  /**
   * A click (not a drag) on an event marker in the Ops tab selects the event and plays its clip;
   * on a mesh in the Maps tab it shows the feature's descriptor (elsewhere it clears it).
   */
  private listenForPicks(viewer: Viewer): void {
    const canvas = viewer.renderer.domElement;
    let down: { x: number; y: number } | null = null;
    canvas.addEventListener('pointerdown', (ev) => {
      down = ev.button === 0 ? { x: ev.clientX, y: ev.clientY } : null;
    });
    canvas.addEventListener('pointerup', (ev) => {
      const start = down;
      down = null;
      if (!start || Math.hypot(ev.clientX - start.x, ev.clientY - start.y) > CLICK_SLOP_PX) return;
      const r = canvas.getBoundingClientRect();
      const x = ((ev.clientX - r.left) / r.width) * 2 - 1;
      const y = -(((ev.clientY - r.top) / r.height) * 2 - 1);
      if (this.overlayVisible() && this.opsLayer) {
        const id = this.opsLayer.pickEvent(x, y, viewer.camera);
        if (id) this.ops.selectEvent(id, true);
        return;
      }
      if (this.currentTab() !== 'maps' || !this.tiles) return;
      if (this.routes.handleClick(x, y)) return;
      if (this.mission.handleClick(x, y)) return;
      if (this.cells.handleClick(x, y)) return;
      void this.selectFeature(this.tiles.pickFeature(x, y, viewer.camera));
    });
  }

  private closeTiles(): void {
    this.disposeOverlay();
    this.cells.detach();
    this.mission.detach();
    this.routes.detach();
    this.localize.detach();
    this.tours.detach();
    this.versions.detach();
    if (this.selection) this.clearSelection();
    this.storage.render(null, null, null);
    if (this.tiles) {
      this.tiles.dispose();
      this.tiles = null;
      this.viewer?.requestRender();
    }
    if (this.tileAccess) {
      this.tileAccess.stop();
      this.tileAccess = null;
      this.api.setTileAccess(null);
    }
    this.shownKey = null;
    this.queueStats();
  }

  private queueStats(): void {
    if (this.statsQueued) return;
    this.statsQueued = true;
    requestAnimationFrame(() => {
      this.statsQueued = false;
      this.cells.refresh();
      const faces = this.tiles?.facesDrawn() ?? { total: 0, byLod: emptyLodFaces() };
      this.info.renderStats({
        tilesLoaded: this.tiles?.modelsLoaded ?? 0,
        pointsDrawn: this.tiles?.pointsDrawn() ?? 0,
        facesDrawn: faces.total,
        facesByLod: faces.byLod,
        loadErrors: this.loadErrors,
      });
    });
  }
}
