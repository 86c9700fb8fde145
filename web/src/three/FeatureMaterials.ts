import { Color, DoubleSide, FrontSide, MeshStandardMaterial, type Material, type Mesh } from 'three';
import { featureColor, isResidualFeature } from '../core/featureColors.js';
import { isLodLevel, lodOfUri } from '../core/lod.js';
import type { LodLevel } from '../core/types.js';

export type MeshColorMode = 'feature' | 'natural';

const NATURAL = 'navtilesNaturalMaterial';
const FEATURE = 'navtilesFeature';
const LOD = 'navtilesLod';
/** Highlight of the selected feature (sRGB): a glowing white, unlike any palette colour. */
const HIGHLIGHT_COLOR = 0xffffff;
const HIGHLIGHT_EMISSIVE = 0xb0b0b0;

/**
 * The feature id and LOD of a mesh of a map tile (from its glTF node extras), or null. A piece of a
 * plane in cell content (extras `plane` and `piece`) answers its plane, so it is coloured and
 * selected as the plane.
 */
export function meshFeature(mesh: Mesh): { feature: number; lod: LodLevel | null } | null {
  const cached = mesh.userData[FEATURE];
  if (typeof cached === 'number') return { feature: cached, lod: (mesh.userData[LOD] as LodLevel | null) ?? null };
  // GLTFLoader copies a node's extras into the userData of the object made for it; look upwards
  // in case a loader wraps the mesh.
  for (let o: Mesh['parent'] | Mesh = mesh; o; o = o.parent) {
    const plane = o.userData?.plane;
    const f = typeof plane === 'number' && Number.isFinite(plane) ? plane : o.userData?.feature;
    if (typeof f === 'number' && Number.isFinite(f)) {
      const tileUri = (mesh.userData.tile as { content?: { uri?: string } } | undefined)?.content?.uri;
      const lod = isLodLevel(o.userData.lod) ? o.userData.lod : lodOfUri(tileUri);
      mesh.userData[FEATURE] = f;
      mesh.userData[LOD] = lod;
      return { feature: f, lod };
    }
  }
  return null;
}

/**
 * The materials of the map's meshes: their own (natural, shaded glTF PBR), one colour per feature
 * id (shared by every tile and LOD, so a feature keeps its colour), grey for non-planar pieces,
 * and a highlight for the selected feature. All are lit, so faces still shade by orientation.
 */
export class FeatureMaterials {
  private readonly cache = new Map<string, MeshStandardMaterial>();
  private modeValue: MeshColorMode;
  private selectedValue: number | null = null;

  constructor(mode: MeshColorMode) {
    this.modeValue = mode;
  }

  get mode(): MeshColorMode {
    return this.modeValue;
  }

  get selected(): number | null {
    return this.selectedValue;
  }

  setMode(mode: MeshColorMode): void {
    this.modeValue = mode;
  }

  setSelected(feature: number | null): void {
    this.selectedValue = feature;
  }

  /** Give a mesh the material the mode and the selection ask for; false when it is not a feature mesh. */
  apply(mesh: Mesh): boolean {
    const info = meshFeature(mesh);
    if (!info || Array.isArray(mesh.material)) return false;
    if (!mesh.userData[NATURAL]) mesh.userData[NATURAL] = mesh.material;
    const natural = mesh.userData[NATURAL] as Material;
    let target: Material = natural;
    if (this.selectedValue !== null && info.feature === this.selectedValue) target = this.material('highlight', natural);
    else if (this.modeValue === 'feature') target = this.material(info.feature, natural);
    if (mesh.material !== target) mesh.material = target;
    return true;
  }

  /** The sRGB colour a feature mesh is drawn with now (0xRRGGBB), or null for other objects. */
  colorOf(mesh: Mesh): number | null {
    const m = mesh.material as MeshStandardMaterial;
    return !Array.isArray(m) && m && (m as { color?: Color }).color ? m.color.getHex() : null;
  }

  dispose(): void {
    for (const m of this.cache.values()) m.dispose();
    this.cache.clear();
  }

  private material(kind: number | 'highlight', natural: Material): MeshStandardMaterial {
    const flat = (natural as MeshStandardMaterial).flatShading === true;
    const side = natural.side === DoubleSide ? DoubleSide : FrontSide;
    const colourKey = kind === 'highlight' ? 'highlight' : isResidualFeature(kind) ? 'residual' : featureColor(kind).toString(16);
    const key = `${colourKey}|${side}|${flat ? 1 : 0}`;
    let m = this.cache.get(key);
    if (!m) {
      const highlight = kind === 'highlight';
      m = new MeshStandardMaterial({
        color: new Color(highlight ? HIGHLIGHT_COLOR : featureColor(kind)),
        emissive: new Color(highlight ? HIGHLIGHT_EMISSIVE : 0x000000),
        metalness: 0,
        roughness: 1,
        side,
        flatShading: flat,
      });
      m.name = highlight ? 'navtiles-highlight' : `navtiles-feature-${colourKey}`;
      this.cache.set(key, m);
    }
    return m;
  }
}
