import { BufferGeometry, DoubleSide, Float32BufferAttribute, Group, LineBasicMaterial, LineLoop, Mesh, MeshBasicMaterial, Shape, ShapeGeometry, Vector2 } from 'three';
import { CHANGE_STYLES, type FootprintRing } from '../core/versions.js';
import type { Change } from '../core/types.js';

/**
 * The footprints of changed features over the map, in the map-local frame: per footprint an outline
 * and a translucent fill in its change's colour, at one height, drawn over everything.
 */
export class ChangesLayer {
  readonly group = new Group();
  private readonly lineMaterials = new Map<Change, LineBasicMaterial>();
  private readonly fillMaterials = new Map<Change, MeshBasicMaterial>();
  private readonly drawn = new Map<Change, number>();
  private ids: number[] = [];

  constructor() {
    this.group.name = 'navtiles-changes';
  }

  /** Draw `rings` at height `z` (replacing what was drawn). */
  setFootprints(rings: readonly FootprintRing[], z: number): void {
    this.clear();
    for (const r of rings) {
      const line = new BufferGeometry();
      line.setAttribute('position', new Float32BufferAttribute(r.ring.flatMap(([x, y]) => [x, y, z]), 3));
      const loop = new LineLoop(line, this.lineMaterial(r.change));
      loop.renderOrder = 31;
      loop.frustumCulled = false;
      loop.userData = { feature: r.id, change: r.change };
      const fill = new Mesh(new ShapeGeometry(new Shape(r.ring.map(([x, y]) => new Vector2(x, y)))), this.fillMaterial(r.change));
      fill.position.z = z;
      fill.renderOrder = 30;
      fill.frustumCulled = false;
      this.group.add(fill, loop);
      this.drawn.set(r.change, (this.drawn.get(r.change) ?? 0) + 1);
      this.ids.push(r.id);
    }
  }

  /** Footprints drawn now per change, and their feature ids. */
  stats(): { byChange: Record<string, number>; total: number; features: number[] } {
    const byChange: Record<string, number> = {};
    let total = 0;
    for (const [c, n] of this.drawn) {
      byChange[c] = n;
      total += n;
    }
    return { byChange, total, features: [...this.ids] };
  }

  private lineMaterial(change: Change): LineBasicMaterial {
    let m = this.lineMaterials.get(change);
    if (!m) {
      m = new LineBasicMaterial({ color: CHANGE_STYLES[change].color, depthTest: false, transparent: true });
      this.lineMaterials.set(change, m);
    }
    return m;
  }

  private fillMaterial(change: Change): MeshBasicMaterial {
    let m = this.fillMaterials.get(change);
    if (!m) {
      m = new MeshBasicMaterial({ color: CHANGE_STYLES[change].color, depthTest: false, depthWrite: false, transparent: true, opacity: 0.35, side: DoubleSide });
      this.fillMaterials.set(change, m);
    }
    return m;
  }

  private clear(): void {
    for (const c of [...this.group.children]) {
      (c as Mesh | LineLoop).geometry.dispose();
      c.removeFromParent();
    }
    this.drawn.clear();
    this.ids = [];
  }

  dispose(): void {
    this.clear();
    for (const m of this.lineMaterials.values()) m.dispose();
    for (const m of this.fillMaterials.values()) m.dispose();
    this.group.removeFromParent();
  }
}
