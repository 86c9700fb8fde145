import { BufferGeometry, Color, Float32BufferAttribute, Group, Line, LineBasicMaterial, LineSegments, Points, PointsMaterial } from 'three';
import { BOX_EDGES, boxEdgePositions } from '../core/cells.js';
import { OBJECTIVE_COLORS, ROUTE_OBJECTIVES } from '../core/routes.js';
import type { CellPublic, RouteObjective, Vec3 } from '../core/types.js';

/** Colours (sRGB) of the start and goal markers and of the visibility query's point. */
export const ROUTE_START_COLOR = 0x4cff7a;
export const ROUTE_GOAL_COLOR = 0xff5a5a;
export const VISIBILITY_POINT_COLOR = 0xffffff;

interface RouteDrawing {
  line: Line;
  cells: LineSegments;
  vertices: number;
  cellCount: number;
}

function positions(points: readonly Vec3[]): Float32Array {
  return new Float32Array(points.flatMap((p) => [p[0], p[1], p[2]]));
}

function geometry(flat: Float32Array): BufferGeometry {
  const g = new BufferGeometry();
  g.setAttribute('position', new Float32BufferAttribute(flat, 3));
  return g;
}

/**
 * The routes over the map, in the map-local frame: per objective its polyline (drawn over
 * everything) and the outlines of the cells it crosses, in the objective's colour; the start and
 * goal markers; and the visibility query: its point and the cells that see it, each outlined in the
 * colour of the L(φ,d) it sees the point at.
 */
export class RoutesLayer {
  readonly group = new Group();
  private readonly drawings = new Map<RouteObjective, RouteDrawing>();
  private readonly startMaterial = new PointsMaterial({ color: ROUTE_START_COLOR, size: 12, sizeAttenuation: false, depthTest: false, transparent: true });
  private readonly goalMaterial = new PointsMaterial({ color: ROUTE_GOAL_COLOR, size: 12, sizeAttenuation: false, depthTest: false, transparent: true });
  private readonly seenMaterial = new PointsMaterial({ color: VISIBILITY_POINT_COLOR, size: 12, sizeAttenuation: false, depthTest: false, transparent: true });
  private readonly visMaterial = new LineBasicMaterial({ vertexColors: true, transparent: true, opacity: 0.9, depthWrite: false });
  private readonly start: Points;
  private readonly goal: Points;
  private readonly seen: Points;
  private readonly visCells: LineSegments;
  private visColors = new Map<number, number>();

  constructor() {
    this.group.name = 'navtiles-routes';
    for (const objective of ROUTE_OBJECTIVES) {
      const color = OBJECTIVE_COLORS[objective];
      const line = new Line(new BufferGeometry(), new LineBasicMaterial({ color, depthTest: false, transparent: true }));
      line.name = `navtiles-route-${objective}`;
      line.renderOrder = 12;
      line.visible = false;
      const cells = new LineSegments(new BufferGeometry(), new LineBasicMaterial({ color, transparent: true, opacity: 0.7, depthWrite: false }));
      cells.name = `navtiles-route-cells-${objective}`;
      cells.visible = false;
      for (const o of [line, cells]) o.frustumCulled = false;
      this.drawings.set(objective, { line, cells, vertices: 0, cellCount: 0 });
      this.group.add(cells, line);
    }
    this.start = new Points(new BufferGeometry(), this.startMaterial);
    this.goal = new Points(new BufferGeometry(), this.goalMaterial);
    this.seen = new Points(new BufferGeometry(), this.seenMaterial);
    this.visCells = new LineSegments(new BufferGeometry(), this.visMaterial);
    this.visCells.name = 'navtiles-visibility-cells';
    for (const o of [this.start, this.goal, this.seen]) {
      o.renderOrder = 13;
      o.visible = false;
    }
    this.visCells.visible = false;
    for (const o of [this.start, this.goal, this.seen, this.visCells]) o.frustumCulled = false;
    this.group.add(this.visCells, this.start, this.goal, this.seen);
  }

  /** Draw `objective`'s route: its polyline and the outlines of its cells (null: remove it). */
  setRoute(objective: RouteObjective, route: { polyline: readonly Vec3[]; cells: readonly CellPublic[] } | null): void {
    const d = this.drawings.get(objective);
    if (!d) return;
    d.line.geometry.dispose();
    d.cells.geometry.dispose();
    d.line.geometry = geometry(positions(route?.polyline ?? []));
    d.cells.geometry = geometry(boxEdgePositions(route?.cells ?? []));
    d.vertices = route?.polyline.length ?? 0;
    d.cellCount = route?.cells.length ?? 0;
    d.line.visible = d.vertices >= 2;
    d.cells.visible = d.cellCount > 0;
  }

  /** Per objective drawn: the polyline's vertices (as drawn: read back from its geometry) and its cells outlined. */
  routesDrawn(): Partial<Record<RouteObjective, { vertices: number; polyline: Vec3[]; cells: number; color: number }>> {
    const out: Partial<Record<RouteObjective, { vertices: number; polyline: Vec3[]; cells: number; color: number }>> = {};
    for (const [objective, d] of this.drawings) {
      if (!d.line.visible) continue;
      const attr = d.line.geometry.getAttribute('position');
      const polyline: Vec3[] = [];
      for (let i = 0; i < attr.count; i += 1) polyline.push([attr.getX(i), attr.getY(i), attr.getZ(i)]);
      const color = (d.line.material as LineBasicMaterial).color.getHex();
      out[objective] = { vertices: attr.count, polyline, cells: d.cells.visible ? d.cellCount : 0, color };
    }
    return out;
  }

  setEndpoints(start: Vec3 | null, goal: Vec3 | null): void {
    for (const [points, p] of [[this.start, start], [this.goal, goal]] as const) {
      points.visible = p !== null;
      points.geometry.dispose();
      points.geometry = geometry(positions(p ? [p] : []));
    }
  }

  /** Outline the cells that see `point`, each in its colour (null: clear the query). */
  setVisibility(point: Vec3 | null, cells: readonly CellPublic[], colors: ReadonlyMap<number, number>): void {
    this.seen.visible = point !== null;
    this.seen.geometry.dispose();
    this.seen.geometry = geometry(positions(point ? [point] : []));
    const flat = boxEdgePositions(cells);
    const rgb = new Float32Array(flat.length);
    const perBox = BOX_EDGES * 2 * 3;
    const c = new Color();
    cells.forEach((cell, i) => {
      c.setHex(colors.get(cell.id) ?? VISIBILITY_POINT_COLOR);
      for (let k = i * perBox; k < (i + 1) * perBox; k += 3) {
        rgb[k] = c.r;
        rgb[k + 1] = c.g;
        rgb[k + 2] = c.b;
      }
    });
    const g = geometry(flat);
    g.setAttribute('color', new Float32BufferAttribute(rgb, 3));
    this.visCells.geometry.dispose();
    this.visCells.geometry = g;
    this.visCells.visible = cells.length > 0;
    this.visColors = new Map(cells.map((cell) => [cell.id, colors.get(cell.id) ?? VISIBILITY_POINT_COLOR]));
  }

  /** The cells painted by the visibility query now, with their colours (sRGB 0xRRGGBB). */
  visibilityDrawn(): Array<{ cell: number; color: number }> {
    return this.visCells.visible ? [...this.visColors].map(([cell, color]) => ({ cell, color })) : [];
  }

  dispose(): void {
    for (const d of this.drawings.values()) {
      for (const o of [d.line, d.cells]) {
        o.geometry.dispose();
        (o.material as LineBasicMaterial).dispose();
      }
    }
    for (const o of [this.start, this.goal, this.seen, this.visCells]) o.geometry.dispose();
    for (const m of [this.startMaterial, this.goalMaterial, this.seenMaterial, this.visMaterial]) m.dispose();
    this.group.removeFromParent();
  }
}
