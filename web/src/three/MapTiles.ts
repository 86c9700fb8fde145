import {
  BufferAttribute,
  Matrix4,
  PointsMaterial,
  Raycaster,
  Vector2,
  Vector3,
  type Mesh,
  type Object3D,
  type PerspectiveCamera,
  type Points,
  type WebGLRenderer,
} from 'three';
import { TilesRenderer } from '3d-tiles-renderer';
import { GLTFExtensionsPlugin } from '3d-tiles-renderer/plugins';
import { MeshoptDecoder } from 'three/examples/jsm/libs/meshopt_decoder.module.js';
import { heightColors, srgbToLinear } from '../core/colorRamp.js';
import { GroundGrid, type HeightField } from '../core/ground.js';
import { emptyLodFaces, type LodFaces } from '../core/lod.js';
import type { PvsPlan } from '../core/pvs.js';
import type { Bounds, LodLevel, StreamLod } from '../core/types.js';
import { FeatureMaterials, meshFeature, type MeshColorMode } from './FeatureMaterials.js';
import { ForcedLodPlugin } from './ForcedLodPlugin.js';
import { PvsPaint, type PvsPaintStats } from './PvsPaint.js';

export type ColorMode = 'source' | 'height';

/** What the meshes in the scene draw now (visible tiles only). */
export interface MeshStats {
  /** feature meshes drawn (planar and non-planar) */
  meshes: number;
  faces: number;
  /** faces drawn per LOD */
  byLod: LodFaces;
  /** distinct planar feature ids drawn */
  features: number;
  /** non-planar pieces drawn and their faces */
  residualMeshes: number;
  residualFaces: number;
  /** distinct colours (0xRRGGBB) of the planar meshes drawn, the highlight left out */
  colors: number;
  /** distinct colours of the non-planar meshes drawn, the highlight left out */
  residualColors: number[];
  /** the colour each planar feature is drawn with (highlight left out) */
  featureColors: Record<string, number>;
  /** planar features drawn in more than one colour at once (highlight left out) */
  colorConflicts: number[];
  /** meshes drawn with the highlight of the selected feature */
  highlighted: number;
}

/** A feature mesh under a screen position. */
export interface FeaturePick {
  feature: number;
  lod: LodLevel | null;
  /** the hit point, map-local metres */
  point: [number, number, number];
}

export interface MapTilesOptions {
  url: string;
  headers: Record<string, string>;
  /**
   * Signed tile URLs (core/tileAccess.ts): every URL the renderer fetches, the tileset's relative
   * content URIs resolved (which lose the tileset URL's query), goes through it and is fetched without
   * `headers`. Omitted: every request sends `headers` (the key).
   */
  signUrl?: (url: string) => string;
  bounds: Bounds;
  camera: PerspectiveCamera;
  renderer: WebGLRenderer;
  pointSize: number;
  colorMode: ColorMode;
  meshColorMode: MeshColorMode;
  lodMode: StreamLod;
  pointsVisible: boolean;
  /** Called whenever something changed that needs a new frame. */
  onChange: () => void;
  /** Called with a message when the tileset or a tile fails to load. */
  onError: (message: string) => void;
}

const HEIGHT_COLOR = 'navtilesHeightColor';
const SOURCE_COLOR = 'navtilesSourceColor';

function isPoints(o: Object3D): o is Points {
  return (o as Points).isPoints === true;
}

function isMesh(o: Object3D): o is Mesh {
  return (o as Mesh).isMesh === true;
}

function faceCount(mesh: Mesh): number {
  const g = mesh.geometry;
  const n = g.index ? g.index.count : (g.getAttribute('position')?.count ?? 0);
  return Math.floor(n / 3);
}

/**
 * One map's 3D Tiles: a TilesRenderer that sends the API key with every tile request (or puts a
 * signed URL's token on it, `signUrl`), draws
 * points as fixed-size pixels coloured from COLOR_0 or by height, and the planar meshes in their
 * own materials or coloured by feature, at the LOD the renderer picks by distance or a forced one.
 * `group` is in the map-local frame (a georeferenced tileset's root transform is undone).
 */
export class MapTiles {
  readonly tiles: TilesRenderer;
  private readonly opts: MapTilesOptions;
  private readonly material: PointsMaterial;
  private loadedModels = 0;
  private failed = 0;
  private tilesetLoaded = false;
  private georef = false;
  private readonly ground: GroundGrid;
  private colorMode: ColorMode;
  private readonly meshMaterials: FeatureMaterials;
  private readonly lod = new ForcedLodPlugin();
  private readonly pvs = new PvsPaint();
  /** The LOD switch's choice, and the level a selected cell forces over it (null: none). */
  private userLod: StreamLod;
  private lodOverride: LodLevel | null = null;

  constructor(opts: MapTilesOptions) {
    this.opts = opts;
    this.colorMode = opts.colorMode;
    const { min, max } = opts.bounds;
    this.ground = new GroundGrid({ minX: min[0], minY: min[1], maxX: max[0], maxY: max[1] });
    this.material = new PointsMaterial({ size: opts.pointSize, sizeAttenuation: false, vertexColors: true });
    this.material.visible = opts.pointsVisible;
    this.meshMaterials = new FeatureMaterials(opts.meshColorMode);

    const tiles = new TilesRenderer(opts.url);
    this.tiles = tiles;
    const signUrl = opts.signUrl;
    if (signUrl) {
      tiles.fetchOptions = { headers: {} };
      tiles.registerPlugin({ name: 'NAVTILES_SIGNED_URLS', preprocessURL: (url: string | URL) => signUrl(String(url)) });
    } else {
      tiles.fetchOptions = { headers: { ...opts.headers } };
    }
    tiles.registerPlugin(new GLTFExtensionsPlugin({ meshoptDecoder: MeshoptDecoder }));
    tiles.registerPlugin(this.lod);
    this.userLod = opts.lodMode;
    this.lod.setMode(opts.lodMode);
    tiles.errorTarget = 6;
    tiles.setCamera(opts.camera);
    tiles.setResolutionFromRenderer(opts.camera, opts.renderer);

    tiles.addEventListener('load-tileset', this.onTileset);
    tiles.addEventListener('load-model', this.onModel);
    tiles.addEventListener('dispose-model', this.onDisposeModel);
    tiles.addEventListener('needs-update', this.onNeedsUpdate);
    tiles.addEventListener('tile-visibility-change', this.onNeedsUpdate);
    tiles.addEventListener('load-error', this.onLoadError);
  }

  get group(): Object3D {
    return this.tiles.group;
  }

  /** Models (tile contents) currently loaded. */
  get modelsLoaded(): number {
    return this.loadedModels;
  }

  get isTilesetLoaded(): boolean {
    return this.tilesetLoaded;
  }

  /** Fraction of the requested tiles that finished loading (1 when nothing is pending). */
  get loadProgress(): number {
    return this.tiles.loadProgress;
  }

  /** True when the tileset's root transform places the map in ECEF (the map is georeferenced). */
  get georeferenced(): boolean {
    return this.georef;
  }

  /** An ECEF position (metres) in the map-local frame, or null when the map is not georeferenced. */
  ecefToLocal(ecef: readonly [number, number, number]): [number, number, number] | null {
    if (!this.georef) return null;
    const v = new Vector3(ecef[0], ecef[1], ecef[2]).applyMatrix4(this.tiles.group.matrix);
    return [v.x, v.y, v.z];
  }

  /** The terrain seen in the loaded points so far (for draping overlays). */
  groundSurface(): HeightField | null {
    return this.ground.surface();
  }

  /** Changes whenever loaded points changed the terrain. */
  get groundRevision(): number {
    return this.ground.revision;
  }

  get failedLoads(): number {
    return this.failed;
  }

  /** Sum of the vertex counts of the Points objects now in the scene and visible. */
  pointsDrawn(): number {
    if (!this.material.visible) return 0;
    let n = 0;
    this.tiles.group.traverseVisible((o) => {
      if (isPoints(o)) n += o.geometry.getAttribute('position')?.count ?? 0;
    });
    return n;
  }

  /** True while tiles are queued, downloading or parsing. */
  get isLoading(): boolean {
    return (this.tiles as unknown as { isLoading: boolean }).isLoading === true;
  }

  /**
   * Call before rendering a frame, after the camera moved.
   * @returns true while tiles are loading: call again next frame so they are shown when they arrive.
   */
  update(): boolean {
    this.tiles.setResolutionFromRenderer(this.opts.camera, this.opts.renderer);
    this.tiles.update();
    return this.isLoading;
  }

  setPointSize(px: number): void {
    this.material.size = px;
    this.opts.onChange();
  }

  /** Switch between the points' own colours (where they have COLOR_0) and the height ramp. */
  setColorMode(mode: ColorMode): void {
    this.colorMode = mode;
    this.tiles.forEachLoadedModel((scene) => scene.traverse((o) => isPoints(o) && this.applyColors(o)));
    this.opts.onChange();
  }

  get pointsVisible(): boolean {
    return this.material.visible;
  }

  /** Show or hide the point cloud (its tiles stay loaded). */
  setPointsVisible(visible: boolean): void {
    this.material.visible = visible;
    this.opts.onChange();
  }

  /** The LOD switch's choice. */
  get lodMode(): StreamLod {
    return this.userLod;
  }

  /** The LOD the meshes are drawn at now: the override while one is set, else the switch's choice. */
  get effectiveLodMode(): StreamLod {
    return this.lod.mode;
  }

  /** "auto": the renderer refines by distance; a level: every mesh of the map is drawn at that LOD. */
  setLodMode(mode: StreamLod): void {
    this.userLod = mode;
    this.lod.setMode(this.lodOverride ?? mode);
    this.opts.onChange();
  }

  /** Draw every mesh at `level` whatever the LOD switch says (a selected cell's PVS needs fine), or null to follow it again. */
  setLodOverride(level: LodLevel | null): void {
    this.lodOverride = level;
    this.lod.setMode(level ?? this.userLod);
    this.opts.onChange();
  }

  /**
   * Paint a cell's PVS on the fine meshes (see PvsPaint), or with null restore the meshes.
   * @param hideRest hide the faces and meshes outside the PVS instead of dimming them.
   */
  setPvs(plan: PvsPlan | null, hideRest: boolean): void {
    this.pvs.set(plan, hideRest);
    this.restyleMeshes();
  }

  /** How many non-planar pieces the map has (from its storage report), to match them with the PVS. */
  setResidualPieces(n: number | null): void {
    this.pvs.setResidualPieces(n);
    if (this.pvs.active) this.restyleMeshes();
  }

  /** What the meshes in view show of the painted PVS. */
  pvsStats(): PvsPaintStats {
    return this.pvs.stats(this.tiles.group);
  }

  /** The colour a PVS face is drawn with now (sRGB), or null when that feature's painted fine mesh is not in view. */
  pvsFaceColor(feature: number, face: number): { color: number; inPvs: boolean } | null {
    return this.pvs.faceColor(this.tiles.group, feature, face);
  }

  get meshColorMode(): MeshColorMode {
    return this.meshMaterials.mode;
  }

  /** Draw the meshes in their own shaded materials, or coloured by feature id. */
  setMeshColorMode(mode: MeshColorMode): void {
    this.meshMaterials.setMode(mode);
    this.restyleMeshes();
  }

  get selectedFeature(): number | null {
    return this.meshMaterials.selected;
  }

  /** Highlight every mesh of one feature (at every LOD), or none. */
  setSelectedFeature(feature: number | null): void {
    if (feature === this.meshMaterials.selected) return;
    this.meshMaterials.setSelected(feature);
    this.restyleMeshes();
  }

  /** Faces of the feature meshes drawn now, in total and per LOD. */
  facesDrawn(): { total: number; byLod: LodFaces } {
    const byLod = emptyLodFaces();
    let total = 0;
    this.tiles.group.traverseVisible((o) => {
      if (!isMesh(o)) return;
      const info = meshFeature(o);
      if (!info) return;
      const n = faceCount(o);
      total += n;
      if (info.lod) byLod[info.lod] += n;
    });
    return { total, byLod };
  }

  /** What the visible mesh tiles draw now. */
  meshStats(): MeshStats {
    const s: MeshStats = {
      meshes: 0,
      faces: 0,
      byLod: emptyLodFaces(),
      features: 0,
      residualMeshes: 0,
      residualFaces: 0,
      colors: 0,
      residualColors: [],
      featureColors: {},
      colorConflicts: [],
      highlighted: 0,
    };
    const features = new Set<number>();
    const colors = new Set<number>();
    const residualColors = new Set<number>();
    const conflicts = new Set<number>();
    const selected = this.meshMaterials.selected;
    this.tiles.group.traverseVisible((o) => {
      if (!isMesh(o)) return;
      const info = meshFeature(o);
      if (!info) return;
      const faces = faceCount(o);
      s.meshes += 1;
      s.faces += faces;
      if (info.lod) s.byLod[info.lod] += faces;
      const residual = info.feature < 0;
      if (residual) {
        s.residualMeshes += 1;
        s.residualFaces += faces;
      } else {
        features.add(info.feature);
      }
      if (selected !== null && info.feature === selected) {
        s.highlighted += 1;
        return;
      }
      const color = this.meshMaterials.colorOf(o);
      if (color === null) return;
      if (residual) {
        residualColors.add(color);
        return;
      }
      colors.add(color);
      const key = String(info.feature);
      const seen = s.featureColors[key];
      if (seen === undefined) s.featureColors[key] = color;
      else if (seen !== color) conflicts.add(info.feature);
    });
    s.features = features.size;
    s.colors = colors.size;
    s.residualColors = [...residualColors];
    s.colorConflicts = [...conflicts];
    return s;
  }

  /** The nearest feature mesh drawn under normalised device coordinates (x, y), or null. */
  pickFeature(x: number, y: number, camera: PerspectiveCamera): FeaturePick | null {
    const meshes: Mesh[] = [];
    this.tiles.group.traverseVisible((o) => {
      if (isMesh(o) && meshFeature(o)) meshes.push(o);
    });
    if (meshes.length === 0) return null;
    this.tiles.group.updateMatrixWorld(true);
    camera.updateMatrixWorld();
    const ray = new Raycaster();
    ray.setFromCamera(new Vector2(x, y), camera);
    const hit = ray.intersectObjects(meshes, false)[0];
    if (!hit) return null;
    const info = meshFeature(hit.object as Mesh);
    if (!info) return null;
    return { feature: info.feature, lod: info.lod, point: [hit.point.x, hit.point.y, hit.point.z] };
  }

  dispose(): void {
    const t = this.tiles;
    t.removeEventListener('load-tileset', this.onTileset);
    t.removeEventListener('load-model', this.onModel);
    t.removeEventListener('dispose-model', this.onDisposeModel);
    t.removeEventListener('needs-update', this.onNeedsUpdate);
    t.removeEventListener('tile-visibility-change', this.onNeedsUpdate);
    t.removeEventListener('load-error', this.onLoadError);
    t.group.removeFromParent();
    t.dispose();
    this.material.dispose();
    this.meshMaterials.dispose();
    this.pvs.dispose();
  }

  /** Re-apply the mesh materials of every loaded model after the colour mode or the selection changed. */
  private restyleMeshes(): void {
    this.tiles.forEachLoadedModel((scene) => scene.traverse((o) => isMesh(o) && this.styleMesh(o)));
    this.opts.onChange();
  }

  /** A mesh's material by the colour mode and the selection, then the PVS paint over it. */
  private styleMesh(o: Mesh): void {
    this.pvs.unpaint(o);
    this.meshMaterials.apply(o);
    this.pvs.paint(o);
  }

  private onNeedsUpdate = (): void => {
    this.opts.onChange();
  };

  private onTileset = (e: { tileset: { root?: { transform?: number[] } }; url: string }): void => {
    // Only the root tileset's transform places the map; nested tilesets inherit it.
    if (this.tilesetLoaded) return;
    this.tilesetLoaded = true;
    const transform = e.tileset.root?.transform;
    if (Array.isArray(transform) && transform.length === 16) {
      const identity = new Matrix4().toArray();
      this.georef = transform.some((v, i) => Math.abs(v - identity[i]) > 1e-12);
      // The fitted transform is affine (the projection's scale, not a rotation alone): set the inverse
      // as the group's matrix as it is; position/quaternion/scale cannot hold it exactly.
      const g = this.tiles.group;
      g.matrixAutoUpdate = false;
      g.matrix.fromArray(transform).invert();
      g.matrix.decompose(g.position, g.quaternion, g.scale);
      g.matrixWorldNeedsUpdate = true;
      g.updateMatrixWorld(true);
    }
    this.opts.onChange();
  };

  private onModel = (e: { scene: Object3D }): void => {
    this.loadedModels += 1;
    const scene = e.scene;
    scene.updateMatrixWorld(true);
    let renamed = false;
    scene.traverse((o) => {
      if (isMesh(o)) {
        if (this.pvs.observe(o)) renamed = true;
        this.styleMesh(o);
        return;
      }
      if (!isPoints(o)) return;
      const source = o.geometry.getAttribute('color');
      if (source) o.geometry.userData[SOURCE_COLOR] = source;
      o.geometry.setAttribute(HEIGHT_COLOR, this.heightAttribute(o, scene));
      o.material = this.material;
      this.applyColors(o);
    });
    // The tiles name their non-planar pieces: the pieces painted before can be matched now.
    if (renamed && this.pvs.active) this.restyleMeshes();
    this.opts.onChange();
  };

  private onDisposeModel = (e: { scene?: Object3D }): void => {
    if (e.scene) this.pvs.forget(e.scene);
    this.loadedModels = Math.max(0, this.loadedModels - 1);
    this.opts.onChange();
  };

  private onLoadError = (e: { error: Error; url: string | URL }): void => {
    this.failed += 1;
    this.opts.onError(`Could not load ${String(e.url)}: ${e.error?.message ?? e.error}`);
  };

  private applyColors(o: Points): void {
    const source = o.geometry.userData[SOURCE_COLOR] as BufferAttribute | undefined;
    const height = o.geometry.getAttribute(HEIGHT_COLOR) as BufferAttribute;
    o.geometry.setAttribute('color', this.colorMode === 'source' && source ? source : height);
  }

  /** Height-ramp colours of one Points object, from its vertices' z in the map-local frame. */
  private heightAttribute(o: Points, scene: Object3D): BufferAttribute {
    const pos = o.geometry.getAttribute('position');
    // The model is not attached yet: its matrixWorld is in the tileset frame; the group maps
    // the tileset frame to the map-local frame.
    const toLocal = new Matrix4().copy(o.matrixWorld);
    if (scene.parent === null) toLocal.premultiply(this.tiles.group.matrixWorld);
    const v = new Vector3();
    const x = new Float32Array(pos.count);
    const y = new Float32Array(pos.count);
    const z = new Float32Array(pos.count);
    for (let i = 0; i < pos.count; i += 1) {
      v.fromBufferAttribute(pos, i).applyMatrix4(toLocal);
      x[i] = v.x;
      y[i] = v.y;
      z[i] = v.z;
    }
    this.ground.addPoints(x, y, z);
    const { min, max } = this.opts.bounds;
    const rgb = heightColors(z, min[2], max[2]);
    for (let i = 0; i < rgb.length; i += 1) rgb[i] = srgbToLinear(rgb[i]);
    return new BufferAttribute(rgb, 3);
  }
}
