import { ApiClient } from './core/ApiClient.js';
import { ApiError } from './core/ApiError.js';
import { Poller } from './core/polling.js';
import { chooseMap, initialState, isViewable, viewFor, type AppState, type ViewState } from './core/state.js';
import { Store } from './core/Store.js';
import { takeTokenFromUrl, TokenStore } from './core/TokenStore.js';
import type { MapPublic } from './core/types.js';
import type { ColorMode, MapTiles, RenderInfo, Viewer } from './three/index.js';
import { el } from './ui/dom.js';
import { HeaderBar } from './ui/HeaderBar.js';
import { LoginView } from './ui/LoginView.js';
import { MapInfo } from './ui/MapInfo.js';
import { MapList } from './ui/MapList.js';
import { UploadForm } from './ui/UploadForm.js';

const DEFAULT_POINT_SIZE = 2;

/** The read-only debug view tests and curious users read from `window.navtiles`. */
export interface DebugView {
  readonly state: ViewState;
  readonly selectedMapId: string | null;
  readonly tilesLoaded: number;
  readonly pointsDrawn: number;
  readonly tilesetLoaded: boolean;
  /** Fraction of requested tiles loaded (1 when idle). */
  readonly loadProgress: number;
  readonly loadErrors: readonly string[];
  renderInfo(): RenderInfo | null;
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

  private viewer: Viewer | null = null;
  private three: Promise<typeof import('./three/index.js')> | null = null;
  private tiles: MapTiles | null = null;
  private shownKey: string | null = null;
  private loadErrors: string[] = [];
  private pointSize = DEFAULT_POINT_SIZE;
  private colorMode: ColorMode = 'source';
  private statsQueued = false;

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
        onResetView: () => {
          const m = this.selectedMap();
          if (m && this.viewer) this.viewer.frameBounds(m.bounds);
        },
      },
      DEFAULT_POINT_SIZE,
      'source',
    );
    this.placeholder = el('div', { id: 'viewport-message', class: 'viewport-message' });
    this.viewport = el('main', { id: 'viewport' }, this.placeholder);
    const side = el('aside', { id: 'side' }, this.upload.root, this.list.root, this.info.root);
    root.append(this.header.root, el('div', { id: 'body' }, side, this.viewport), this.login.root);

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
    const key = this.tokens.get();
    this.render(this.store.get(), null);
    if (key) void this.tryLogin(key);
    else this.login.show(null);
  }

  debugView(): DebugView {
    const app = this;
    return Object.freeze({
      get state() {
        return app.store.get().view;
      },
      get selectedMapId() {
        return app.store.get().selectedMapId;
      },
      get tilesLoaded() {
        return app.tiles?.modelsLoaded ?? 0;
      },
      get pointsDrawn() {
        return app.tiles?.pointsDrawn() ?? 0;
      },
      get tilesetLoaded() {
        return app.tiles?.isTilesetLoaded ?? false;
      },
      get loadProgress() {
        return app.tiles?.loadProgress ?? 0;
      },
      get loadErrors() {
        return Object.freeze([...app.loadErrors]);
      },
      renderInfo() {
        return app.viewer?.renderInfo() ?? null;
      },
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
    this.tokens.clear();
    this.api.setToken(null);
    this.closeTiles();
    this.store.set({ ...initialState(), loginError: reason });
    this.login.show(reason);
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

  private render(s: AppState, prev: AppState | null): void {
    document.body.dataset.view = s.view;
    this.header.render(s.identity);
    this.list.render(s.maps, s.selectedMapId, s.identity?.role === 'admin', s.uploadedMapId);
    this.list.setStatus(s.mapsError);
    // Uploading creates maps: an admin's right (operators read maps, ingest keys post reports).
    this.upload.root.hidden = s.identity?.role !== 'admin';
    this.upload.render(s.maps);
    const selected = s.maps.find((m) => m.id === s.selectedMapId) ?? null;
    this.info.render(selected);
    if (!prev || prev.selectedMapId !== s.selectedMapId || prev.maps !== s.maps || prev.view !== s.view) {
      this.syncTiles(s, selected);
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
    const key = `${selected.id}|${selected.tileset_url}`;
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
    } catch (err) {
      this.three = null;
      this.placeholder.textContent = `Could not load the 3D view: ${messageOf(err)}`;
      return;
    }
    if (this.shownKey !== key) return;
    const viewer = this.ensureViewer(three);
    if (!viewer) return;
    this.placeholder.hidden = true;
    this.loadErrors = [];
    this.tiles = new three.MapTiles({
      url: this.api.resolve(selected.tileset_url),
      headers: this.api.authHeaders(),
      bounds: selected.bounds,
      camera: viewer.camera,
      renderer: viewer.renderer,
      pointSize: this.pointSize,
      colorMode: this.colorMode,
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
    viewer.frameBounds(selected.bounds);
    this.queueStats();
  }

  private ensureViewer(three: typeof import('./three/index.js')): Viewer | null {
    if (this.viewer) return this.viewer;
    try {
      this.viewer = new three.Viewer(this.viewport);
      this.viewer.onBeforeRender(() => {
        const loading = this.tiles?.update() ?? false;
        this.queueStats();
        return loading;
      });
      return this.viewer;
    } catch (err) {
      this.placeholder.hidden = false;
      this.placeholder.textContent = `This browser cannot show 3D tiles (WebGL failed: ${messageOf(err)}).`;
      return null;
    }
  }

  private closeTiles(): void {
    if (this.tiles) {
      this.tiles.dispose();
      this.tiles = null;
      this.viewer?.requestRender();
    }
    this.shownKey = null;
    this.queueStats();
  }

  private queueStats(): void {
    if (this.statsQueued) return;
    this.statsQueued = true;
    requestAnimationFrame(() => {
      this.statsQueued = false;
      this.info.renderStats({
        tilesLoaded: this.tiles?.modelsLoaded ?? 0,
        pointsDrawn: this.tiles?.pointsDrawn() ?? 0,
        loadErrors: this.loadErrors,
      });
    });
  }
}
