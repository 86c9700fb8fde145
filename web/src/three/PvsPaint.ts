import {
  BufferAttribute,
  BufferGeometry,
  Color,
  DoubleSide,
  Float32BufferAttribute,
  MeshBasicMaterial,
  MeshLambertMaterial,
  SRGBColorSpace,
  type Material,
  type Mesh,
  type Object3D,
} from 'three';
import { PVS_DIM_COLOR, type PvsPlan } from '../core/pvs.js';
import { RESIDUAL_FEATURE } from '../core/featureColors.js';
import { meshFeature } from './FeatureMaterials.js';

/** userData keys of a painted mesh. */
const STATE = 'navtilesPvs';

interface PaintState {
  /** the tile's own geometry and the material the mesh had before painting */
  geometry: BufferGeometry;
  material: Material | Material[];
  /** a non-indexed copy of the geometry (one vertex triple per face, in face order), coloured per face */
  painted: BufferGeometry | null;
  /** PVS faces drawn in heat colours on this mesh */
  heatFaces: number;
  /** the mesh was hidden (not in the PVS, "hide" mode) */
  hidden: boolean;
}

function isMesh(o: Object3D): o is Mesh {
  return (o as Mesh).isMesh === true;
}

/** What the painted meshes in view show of the plan. */
export interface PvsPaintStats {
  /** PVS triangles drawn in heat colours */
  faces: number;
  /** fine meshes carrying them, and their distinct features */
  meshes: number;
  features: number;
  /** PVS face indices beyond their feature's fine mesh (must be 0) */
  outOfRange: number;
  /** PVS triangles of features with no fine mesh drawn now (named pieces and planes) */
  missing: number;
  /** PVS triangles on non-planar pieces the tiles do not name (every piece is feature −1 there) */
  unnamedResidualFaces: number;
  residualNamed: boolean;
}

/**
 * Paints a cell's potentially visible set on the fine meshes of the map tiles. Triangle i of the
 * PVS is face `face[i]` of its feature's fine mesh, and the tiles keep that face order, so each
 * fine mesh gets a non-indexed copy of its geometry (three vertices per face, in face order) with a
 * colour per face: the heat colour of its L(φ,d) for PVS faces (unlit, as in the legend), and a lit
 * dim grey for the rest, or the rest hidden. The PVS faces come first in the copy's index, so the
 * two looks are two groups of one mesh. Meshes of features outside the PVS (and medium or coarse
 * meshes, drawn only while the fine tiles load) are dimmed or hidden whole.
 *
 * Non-planar pieces are feature −1 in the tiles' extras, but −1 − i (piece i) in the PVS: they can
 * be matched only when the tiles name their pieces (some mesh has a feature below −1) or the map
 * has a single piece. Otherwise their PVS faces are counted as unnamed and the pieces dimmed.
 */
export class PvsPaint {
  private plan: PvsPlan | null = null;
  private hideRest = false;
  private named = false;
  private residualPieces: number | null = null;
  private readonly heat = new MeshBasicMaterial({ vertexColors: true, side: DoubleSide });
  private readonly dim = new MeshLambertMaterial({ color: PVS_DIM_COLOR, side: DoubleSide });

  constructor() {
    this.heat.name = 'navtiles-pvs-heat';
    this.dim.name = 'navtiles-pvs-dim';
  }

  get active(): PvsPlan | null {
    return this.plan;
  }

  get hidesRest(): boolean {
    return this.hideRest;
  }

  /** Whether the tiles' non-planar pieces can be told apart (see the class doc). */
  get residualNamed(): boolean {
    return this.named || this.residualPieces === 1;
  }

  /** The plan to paint (null: none) and whether faces outside the PVS are hidden rather than dimmed. */
  set(plan: PvsPlan | null, hideRest: boolean): void {
    this.plan = plan;
    this.hideRest = hideRest;
  }

  /** How many non-planar pieces the map has (its storage report), when known. */
  setResidualPieces(n: number | null): void {
    this.residualPieces = n;
  }

  /**
   * Note a mesh of a newly loaded tile.
   * @returns true when it shows that the tiles name their non-planar pieces and did not before (repaint all then).
   */
  observe(mesh: Mesh): boolean {
    const info = meshFeature(mesh);
    if (!this.named && info && info.feature < RESIDUAL_FEATURE) {
      this.named = true;
      return true;
    }
    return false;
  }

  /** Give a mesh its tile's own geometry (and visibility) and the material it had before painting. */
  unpaint(mesh: Mesh): void {
    const s = mesh.userData[STATE] as PaintState | undefined;
    if (!s) return;
    mesh.geometry = s.geometry;
    mesh.material = s.material;
    if (s.hidden) mesh.visible = true;
    s.painted?.dispose();
    delete mesh.userData[STATE];
  }

  /** Paint one feature mesh by the plan (no-op without a plan or for other objects). Call after unpaint and restyling. */
  paint(mesh: Mesh): void {
    const plan = this.plan;
    const info = meshFeature(mesh);
    if (!plan || !info) return;
    const state: PaintState = { geometry: mesh.geometry, material: mesh.material, painted: null, heatFaces: 0, hidden: false };
    mesh.userData[STATE] = state;
    const unnamed = info.feature === RESIDUAL_FEATURE && !this.residualNamed;
    const faces = unnamed ? undefined : plan.byFeature.get(info.feature);
    if (info.lod !== 'fine' || !faces) {
      mesh.material = this.dim;
      if (this.hideRest) {
        mesh.visible = false;
        state.hidden = true;
      }
      return;
    }
    const source = mesh.geometry;
    const copy = source.index ? source.toNonIndexed() : source.clone();
    if (!copy.getAttribute('normal')) copy.computeVertexNormals();
    const n = Math.floor(copy.getAttribute('position').count / 3);
    const colors = new Float32Array(n * 9);
    const dim = new Color(PVS_DIM_COLOR);
    for (let v = 0; v < n * 3; v += 1) dim.toArray(colors, v * 3);
    const inPvs = new Uint8Array(n);
    const c = new Color();
    let heat = 0;
    for (let j = 0; j < faces.faces.length; j += 1) {
      const f = faces.faces[j];
      if (f < 0 || f >= n || inPvs[f]) continue;
      inPvs[f] = 1;
      heat += 1;
      // The plan's colours are sRGB; the attribute holds linear values, as three.js expects.
      c.setRGB(faces.colors[3 * j], faces.colors[3 * j + 1], faces.colors[3 * j + 2], SRGBColorSpace);
      for (let v = 0; v < 3; v += 1) c.toArray(colors, (3 * f + v) * 3);
    }
    copy.setAttribute('color', new Float32BufferAttribute(colors, 3));
    const order = new Uint32Array(this.hideRest ? 3 * heat : 3 * n);
    let k = 0;
    let r = 3 * heat;
    for (let f = 0; f < n; f += 1) {
      if (inPvs[f]) {
        order[k] = 3 * f;
        order[k + 1] = 3 * f + 1;
        order[k + 2] = 3 * f + 2;
        k += 3;
      } else if (!this.hideRest) {
        order[r] = 3 * f;
        order[r + 1] = 3 * f + 1;
        order[r + 2] = 3 * f + 2;
        r += 3;
      }
    }
    copy.setIndex(new BufferAttribute(order, 1));
    copy.clearGroups();
    copy.addGroup(0, 3 * heat, 0);
    if (!this.hideRest) copy.addGroup(3 * heat, 3 * (n - heat), 1);
    copy.userData[STATE] = inPvs;
    state.painted = copy;
    state.heatFaces = heat;
    mesh.geometry = copy;
    mesh.material = [this.heat, this.dim];
  }

  /** The colour a PVS face is drawn with now (sRGB 0xRRGGBB) and whether it is in the heat group; null when no painted fine mesh of the feature is in view. */
  faceColor(root: Object3D, feature: number, face: number): { color: number; inPvs: boolean } | null {
    let out: { color: number; inPvs: boolean } | null = null;
    root.traverseVisible((o) => {
      if (out || !isMesh(o)) return;
      const s = o.userData[STATE] as PaintState | undefined;
      const info = meshFeature(o);
      if (!s?.painted || !info || info.feature !== feature) return;
      const col = s.painted.getAttribute('color');
      if (face < 0 || face * 3 >= col.count) return;
      const c = new Color().setRGB(col.getX(3 * face), col.getY(3 * face), col.getZ(3 * face));
      const inPvs = (s.painted.userData[STATE] as Uint8Array)[face] === 1;
      out = { color: c.getHex(), inPvs };
    });
    return out;
  }

  /** What the meshes in view under `root` show of the plan (zeros without one). */
  stats(root: Object3D): PvsPaintStats {
    const s: PvsPaintStats = { faces: 0, meshes: 0, features: 0, outOfRange: 0, missing: 0, unnamedResidualFaces: 0, residualNamed: this.residualNamed };
    const plan = this.plan;
    if (!plan) return s;
    const drawn = new Map<number, number>();
    root.traverseVisible((o) => {
      if (!isMesh(o)) return;
      const st = o.userData[STATE] as PaintState | undefined;
      const info = meshFeature(o);
      if (!st?.painted || !info) return;
      s.faces += st.heatFaces;
      s.meshes += 1;
      const n = Math.floor(st.painted.getAttribute('position').count / 3);
      drawn.set(info.feature, n);
    });
    s.features = drawn.size;
    for (const [feature, faces] of plan.byFeature) {
      if (feature < 0 && !this.residualNamed) {
        s.unnamedResidualFaces += faces.faces.length;
        continue;
      }
      const n = drawn.get(feature);
      if (n === undefined) {
        s.missing += faces.faces.length;
        continue;
      }
      for (const f of faces.faces) if (f < 0 || f >= n) s.outOfRange += 1;
    }
    return s;
  }

  /** Release what a tile's model held (its painted copies) before the renderer disposes it. */
  forget(scene: Object3D): void {
    scene.traverse((o) => {
      if (!isMesh(o)) return;
      const s = o.userData[STATE] as PaintState | undefined;
      if (!s) return;
      s.painted?.dispose();
      o.geometry = s.geometry;
      o.material = s.material;
      delete o.userData[STATE];
    });
  }

  dispose(): void {
    this.heat.dispose();
    this.dim.dispose();
  }
}
