import { BufferGeometry, Color, Float32BufferAttribute, Group, LineBasicMaterial, LineSegments, Raycaster, Vector2, type PerspectiveCamera } from 'three';
import {
  BOX_EDGES,
  CELL_GRAPH_COLOR,
  CELL_KIND_COLORS,
  CELL_SELECTED_COLOR,
  boxEdgePositions,
  countByKind,
  pairSegmentPositions,
  pickCell,
} from '../core/cells.js';
import type { CellKind, CellPublic, Vec3 } from '../core/types.js';

/**
 * The navigation cells over the map, in the map-local frame: every box of the current filter as
 * one merged wireframe (12 segments per box, coloured by kind), the neighbour graph as one set of
 * segments between cell centres, and the selected cell's box in white over everything. Three draw
 * calls whatever the number of cells.
 */
export class CellsLayer {
  readonly group = new Group();
  private readonly boxMaterial = new LineBasicMaterial({ vertexColors: true, transparent: true, opacity: 0.6, depthWrite: false });
  private readonly graphMaterial = new LineBasicMaterial({ color: CELL_GRAPH_COLOR, transparent: true, opacity: 0.85, depthWrite: false });
  private readonly selectedMaterial = new LineBasicMaterial({ color: CELL_SELECTED_COLOR, depthTest: false, transparent: true });
  private readonly boxes: LineSegments;
  private readonly graph: LineSegments;
  private readonly selected: LineSegments;
  private boxCells: CellPublic[] = [];
  private boxKinds: Record<CellKind, number> = { ground: 0, aerial: 0 };
  private pairCount = 0;
  private selectedId: number | null = null;

  constructor() {
    this.group.name = 'navtiles-cells';
    this.boxes = new LineSegments(new BufferGeometry(), this.boxMaterial);
    this.boxes.name = 'navtiles-cell-boxes';
    this.graph = new LineSegments(new BufferGeometry(), this.graphMaterial);
    this.graph.name = 'navtiles-cell-graph';
    this.selected = new LineSegments(new BufferGeometry(), this.selectedMaterial);
    this.selected.name = 'navtiles-cell-selected';
    this.selected.renderOrder = 11;
    this.selected.visible = false;
    this.boxes.visible = false;
    this.graph.visible = false;
    this.group.add(this.boxes, this.graph, this.selected);
  }

  /** Boxes drawn now (0 while hidden). */
  get boxesDrawn(): number {
    return this.boxes.visible ? this.boxCells.length : 0;
  }

  /** Boxes drawn now per kind. */
  get boxesByKind(): Record<CellKind, number> {
    return this.boxes.visible ? { ...this.boxKinds } : { ground: 0, aerial: 0 };
  }

  /** Neighbour-graph segments drawn now (0 while hidden). */
  get segmentsDrawn(): number {
    return this.graph.visible ? this.pairCount : 0;
  }

  get selectedCell(): number | null {
    return this.selectedId;
  }

  /** The boxes to draw (the cells of the filter). */
  setBoxes(cells: readonly CellPublic[]): void {
    this.boxCells = [...cells];
    this.boxKinds = countByKind(cells);
    const g = new BufferGeometry();
    g.setAttribute('position', new Float32BufferAttribute(boxEdgePositions(cells), 3));
    const colors = new Float32Array(cells.length * BOX_EDGES * 2 * 3);
    const kindColor = { ground: new Color(CELL_KIND_COLORS.ground), aerial: new Color(CELL_KIND_COLORS.aerial) };
    cells.forEach((c, i) => {
      const col = kindColor[c.kind];
      for (let v = 0; v < BOX_EDGES * 2; v += 1) col.toArray(colors, (i * BOX_EDGES * 2 + v) * 3);
    });
    g.setAttribute('color', new Float32BufferAttribute(colors, 3));
    this.boxes.geometry.dispose();
    this.boxes.geometry = g;
  }

  /** The neighbour graph: segments between the centres of each pair. */
  setGraph(byId: ReadonlyMap<number, CellPublic>, pairs: readonly (readonly [number, number])[]): void {
    const g = new BufferGeometry();
    g.setAttribute('position', new Float32BufferAttribute(pairSegmentPositions(byId, pairs), 3));
    this.graph.geometry.dispose();
    this.graph.geometry = g;
    this.pairCount = pairs.length;
  }

  setBoxesVisible(visible: boolean): void {
    this.boxes.visible = visible;
  }

  setGraphVisible(visible: boolean): void {
    this.graph.visible = visible;
  }

  /** Outline one cell in white over everything, or none. */
  setSelected(cell: CellPublic | null): void {
    this.selectedId = cell?.id ?? null;
    this.selected.visible = cell !== null;
    if (!cell) return;
    const g = new BufferGeometry();
    g.setAttribute('position', new Float32BufferAttribute(boxEdgePositions([cell]), 3));
    this.selected.geometry.dispose();
    this.selected.geometry = g;
  }

  /** The drawn cell a click at normalised device coordinates (x, y) aims at (see core pickCell), or null. */
  pick(x: number, y: number, camera: PerspectiveCamera): number | null {
    if (!this.boxes.visible || this.boxCells.length === 0) return null;
    camera.updateMatrixWorld();
    const ray = new Raycaster();
    ray.setFromCamera(new Vector2(x, y), camera);
    const o = ray.ray.origin.toArray() as Vec3;
    const d = ray.ray.direction.toArray() as Vec3;
    return pickCell(o, d, this.boxCells);
  }

  dispose(): void {
    for (const l of [this.boxes, this.graph, this.selected]) l.geometry.dispose();
    this.boxMaterial.dispose();
    this.graphMaterial.dispose();
    this.selectedMaterial.dispose();
    this.group.removeFromParent();
  }
}
