import { BufferGeometry, Float32BufferAttribute, Group, LineBasicMaterial, LineLoop } from 'three';
import type { Vec3 } from '../core/types.js';

const OUTLINE_COLOR = 0xff3df2;

/**
 * The outline of the selected plane (its boundary and holes as closed polylines) in the map-local
 * frame, drawn over everything so it shows through walls in front of it.
 */
export class FeatureOutline {
  readonly group = new Group();
  private readonly material = new LineBasicMaterial({ color: OUTLINE_COLOR, depthTest: false, transparent: true, opacity: 0.95 });
  private vertexCount = 0;

  constructor() {
    this.group.name = 'navtiles-feature-outline';
    this.group.renderOrder = 10;
  }

  /** Vertices of the rings drawn now. */
  get vertices(): number {
    return this.vertexCount;
  }

  show(rings: readonly (readonly Vec3[])[]): void {
    this.clear();
    for (const ring of rings) {
      if (ring.length < 2) continue;
      const g = new BufferGeometry();
      g.setAttribute('position', new Float32BufferAttribute(ring.flat(), 3));
      const line = new LineLoop(g, this.material);
      line.renderOrder = 10;
      line.frustumCulled = false;
      this.group.add(line);
      this.vertexCount += ring.length;
    }
  }

  clear(): void {
    for (const c of [...this.group.children]) {
      (c as LineLoop).geometry.dispose();
      c.removeFromParent();
    }
    this.vertexCount = 0;
  }

  dispose(): void {
    this.clear();
    this.material.dispose();
    this.group.removeFromParent();
  }
}
