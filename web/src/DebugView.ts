/**
 * The read-only debug view tests and curious users read from `window.navtiles`: what the viewer shows
 * now (state, tiles, overlays, selections, the panels' snapshots), read through the accessors the app
 * hands over (DebugSource), never by reaching into its fields.
 */
import type { CellsController, CellsSnapshot, SelectedCellSnapshot } from './CellsController.js';
import type { LocalizeController, LocalizeSnapshot } from './LocalizeController.js';
import type { MissionController, MissionSnapshot } from './MissionController.js';
import type { RoutesController, RoutesSnapshot } from './RoutesController.js';
import type { OpsDashboard, OpsSnapshot } from './OpsDashboard.js';
import type { ToursController, ToursSnapshot } from './ToursController.js';
import type { VersionsController, VersionsSnapshot } from './VersionsController.js';
import type { Tab, ViewState } from './core/state.js';
import type { StreamLod } from './core/types.js';
import type { FeatureOutline, MapTiles, MeshColorMode, MeshStats, OpsLayer, RenderInfo, Viewer } from './three/index.js';
import type { FeatureSelection } from './ui/FeaturePanel.js';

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
  /** The side panel's tab. */
  readonly tab: Tab;
  /** Ops overlay: sensor pins, event markers and heat texels drawn now (0 outside the Ops tab). */
  readonly sensorMarkers: number;
  readonly eventMarkers: number;
  readonly heatTexels: number;
  /** The ops dashboard's state: stream, rows, sensors, filters, clip player. */
  ops(): OpsSnapshot;
  /** The ops overlay: marker size (metres), whether the terrain of the tiles is known, shown or not; null without one. */
  overlay(): { markerSize: number; terrain: boolean; visible: boolean } | null;
  /** Where an event's marker is on the page (client pixels), or null when it is not drawn or off screen. */
  eventMarkerScreen(eventId: string): [number, number] | null;
  /** How the meshes are coloured, the LOD switch and the point toggle. */
  readonly meshColorMode: MeshColorMode;
  readonly lodMode: StreamLod;
  readonly pointsVisible: boolean;
  /** What the visible mesh tiles draw: faces (per LOD), features, colours; null without a map. */
  meshes(): MeshStats | null;
  /** The clicked feature: id (-1 for a non-planar piece), LOD, whether its descriptor is shown, highlight and outline. */
  selectedFeature(): { feature: number; lod: string | null; descriptor: boolean; highlighted: number; outlineVertices: number } | null;
  /** Where a map-local point is on the page (client pixels), or null when it is behind the camera or off the canvas. */
  project(p: [number, number, number]): [number, number] | null;
  /** The camera's position and orbit target (map-local metres), or null before the 3D view exists. */
  camera(): { position: [number, number, number]; target: [number, number, number] } | null;
  /** The LOD the meshes are drawn at now (fine while a cell is selected, else the switch's choice). */
  readonly effectiveLodMode: StreamLod | null;
  /** The navigation cells of the map shown: counts, filter, toggles, boxes and graph segments drawn, selection. */
  cells(): CellsSnapshot;
  /** The selected cell: its facts, PVS as fetched and as painted, LOD counts, thresholds, colour range; or null. */
  selectedCell(): SelectedCellSnapshot | null;
  /** The colours PVS faces ([feature, face] pairs) are drawn with now (sRGB 0xRRGGBB; null where not in view). */
  pvsFaceColors(samples: [number, number][]): Array<{ feature: number; face: number; color: number | null; inPvs: boolean | null }>;
  /** The map-local centre of a cell of the map shown, or null. */
  cellCenter(cellId: number): [number, number, number] | null;
  /** The mission: clicked points, path, stream plan, fly-through counters and what it holds. */
  mission(): MissionSnapshot;
  /** Routes: start, goal, the routes as answered and as drawn, the visibility query and the cells it paints. */
  routes(): RoutesSnapshot;
  /** The localisation replay: request, answer, scan shown, what is drawn. */
  localize(): LocalizeSnapshot;
  /** The Tours panel: the map's sensors, the tour shown, the slider's time, the aircraft, bytes per sensor, the comparison. */
  tours(): ToursSnapshot;
  /** Move the Tours panel's time slider (s). */
  setTourTime(t: number): void;
  /** The Versions panel: the map's versions, the one chosen, the change report, its legend and the footprints drawn. */
  versions(): VersionsSnapshot;
}

/** What the debug view reads from the app: its state, its 3D objects and its panels. */
export interface DebugSource {
  view(): ViewState;
  selectedMapId(): string | null;
  tab(): Tab;
  tiles(): MapTiles | null;
  viewer(): Viewer | null;
  loadErrors(): readonly string[];
  opsLayer(): OpsLayer | null;
  overlayVisible(): boolean;
  markerOnScreen(eventId: string): [number, number] | null;
  toScreen(p: readonly [number, number, number]): [number, number] | null;
  meshColorMode(): MeshColorMode;
  lodMode(): StreamLod;
  pointsVisible(): boolean;
  selection(): FeatureSelection | null;
  outline(): FeatureOutline | null;
  readonly ops: OpsDashboard;
  readonly cells: CellsController;
  readonly mission: MissionController;
  readonly routes: RoutesController;
  readonly localize: LocalizeController;
  readonly tours: ToursController;
  readonly versions: VersionsController;
}

/** The frozen debug view over `app`. */
export function debugView(app: DebugSource): DebugView {
  /** Ops overlay counts are 0 while the overlay is not shown. */
  const shown = (n: number | undefined): number => (app.overlayVisible() ? (n ?? 0) : 0);
  return Object.freeze({
    get state() {
      return app.view();
    },
    get selectedMapId() {
      return app.selectedMapId();
    },
    get tilesLoaded() {
      return app.tiles()?.modelsLoaded ?? 0;
    },
    get pointsDrawn() {
      return app.tiles()?.pointsDrawn() ?? 0;
    },
    get tilesetLoaded() {
      return app.tiles()?.isTilesetLoaded ?? false;
    },
    get loadProgress() {
      return app.tiles()?.loadProgress ?? 0;
    },
    get loadErrors() {
      return Object.freeze([...app.loadErrors()]);
    },
    renderInfo() {
      return app.viewer()?.renderInfo() ?? null;
    },
    get tab() {
      return app.tab();
    },
    get sensorMarkers() {
      return shown(app.opsLayer()?.sensorMarkers);
    },
    get eventMarkers() {
      return shown(app.opsLayer()?.eventMarkers);
    },
    get heatTexels() {
      return shown(app.opsLayer()?.heatTexels);
    },
    ops() {
      return app.ops.snapshot();
    },
    eventMarkerScreen(eventId: string) {
      return app.markerOnScreen(eventId);
    },
    overlay() {
      const l = app.opsLayer();
      return l ? { markerSize: l.markerSize, terrain: l.hasTerrain, visible: app.overlayVisible() } : null;
    },
    get meshColorMode() {
      return app.meshColorMode();
    },
    get lodMode() {
      return app.lodMode();
    },
    get pointsVisible() {
      return app.pointsVisible();
    },
    meshes() {
      return app.tiles()?.meshStats() ?? null;
    },
    selectedFeature() {
      const s = app.selection();
      if (!s) return null;
      return {
        feature: s.kind === 'plane' ? s.feature : -1,
        lod: s.lod,
        descriptor: s.kind === 'residual' || s.plane !== null,
        highlighted: app.tiles()?.meshStats().highlighted ?? 0,
        outlineVertices: app.outline()?.vertices ?? 0,
      };
    },
    project(p: [number, number, number]) {
      return app.toScreen(p);
    },
    camera() {
      const v = app.viewer();
      return v ? { position: v.camera.position.toArray(), target: v.controls.target.toArray() } : null;
    },
    get effectiveLodMode() {
      return app.tiles()?.effectiveLodMode ?? null;
    },
    cells() {
      return app.cells.snapshot();
    },
    selectedCell() {
      return app.cells.selectedSnapshot();
    },
    pvsFaceColors(samples: [number, number][]) {
      return app.cells.faceColors(samples);
    },
    cellCenter(cellId: number) {
      return app.cells.cellCenter(cellId);
    },
    mission() {
      return app.mission.snapshot();
    },
    routes() {
      return app.routes.snapshot();
    },
    localize() {
      return app.localize.snapshot();
    },
    tours() {
      return app.tours.snapshot();
    },
    setTourTime(t: number) {
      app.tours.setTime(t);
    },
    versions() {
      return app.versions.snapshot();
    },
  });
}
