import {
  BufferGeometry,
  ConeGeometry,
  Float32BufferAttribute,
  Group,
  Line,
  LineBasicMaterial,
  LineSegments,
  Mesh,
  MeshBasicMaterial,
  Points,
  PointsMaterial,
  Quaternion,
  Vector3,
  type Material,
  type Object3D,
} from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { MeshoptDecoder } from 'three/examples/jsm/libs/meshopt_decoder.module.js';
import { boxEdgePositions } from '../core/cells.js';
import type { StreamItem } from '../core/heldSet.js';
import { isLodLevel } from '../core/lod.js';
import type { CellPublic, Vec3 } from '../core/types.js';
import { FeatureMaterials } from './FeatureMaterials.js';

/** Colours (sRGB): the path, its clicked points, the cells it crosses, the current cell, the drone. */
export const MISSION_PATH_COLOR = 0xff4fd8;
export const MISSION_CELL_COLOR = 0xffd23f;
export const MISSION_CURRENT_CELL_COLOR = 0xffffff;
export const MISSION_DRONE_COLOR = 0xff4fd8;

function isMesh(o: Object3D): o is Mesh {
  return (o as Mesh).isMesh === true;
}

/**
 * The mission over the map, in the map-local frame: the drawn path (a polyline through its points,
 * drawn over everything), the cells the planned path crosses (wireframes), the cell the drone is in,
 * the drone marker, and the streamed content the fly-through holds (the meshes of the cell and
 * delta GLBs, coloured by feature).
 */
export class MissionLayer {
  readonly group = new Group();
  /** the streamed meshes (held items), drawn instead of or beside the tileset */
  readonly streamed = new Group();
  private readonly lineMaterial = new LineBasicMaterial({ color: MISSION_PATH_COLOR, depthTest: false, transparent: true });
  private readonly pointMaterial = new PointsMaterial({ color: MISSION_PATH_COLOR, size: 9, sizeAttenuation: false, depthTest: false, transparent: true });
  private readonly cellMaterial = new LineBasicMaterial({ color: MISSION_CELL_COLOR, transparent: true, opacity: 0.75, depthWrite: false });
  private readonly currentMaterial = new LineBasicMaterial({ color: MISSION_CURRENT_CELL_COLOR, depthTest: false, transparent: true });
  private readonly droneMaterial = new MeshBasicMaterial({ color: MISSION_DRONE_COLOR, depthTest: false, transparent: true });
  private readonly line: Line;
  private readonly points: Points;
  private readonly cells: LineSegments;
  private readonly current: LineSegments;
  private readonly drone: Mesh;
  private readonly materials = new FeatureMaterials('feature');
  private readonly loader = new GLTFLoader().setMeshoptDecoder(MeshoptDecoder);
  private pathPoints = 0;
  private cellCount = 0;

  constructor() {
    this.group.name = 'navtiles-mission';
    this.streamed.name = 'navtiles-mission-streamed';
    this.line = new Line(new BufferGeometry(), this.lineMaterial);
    this.line.renderOrder = 12;
    this.line.visible = false; // a strip of fewer than 2 vertices draws nothing (and three.js counts it as -1 line)
    this.points = new Points(new BufferGeometry(), this.pointMaterial);
    this.points.renderOrder = 12;
    this.cells = new LineSegments(new BufferGeometry(), this.cellMaterial);
    this.cells.name = 'navtiles-mission-cells';
    this.current = new LineSegments(new BufferGeometry(), this.currentMaterial);
    this.current.renderOrder = 13;
    this.current.visible = false;
    this.drone = new Mesh(new ConeGeometry(0.8, 2.4, 12), this.droneMaterial);
    this.drone.renderOrder = 14;
    this.drone.visible = false;
    for (const o of [this.line, this.points, this.cells, this.current]) o.frustumCulled = false;
    this.group.add(this.streamed, this.cells, this.line, this.points, this.current, this.drone);
  }

  /** Vertices of the path drawn now. */
  get pathVertices(): number {
    return this.pathPoints;
  }

  /** Cells highlighted as crossed by the plan. */
  get cellsDrawn(): number {
    return this.cells.visible ? this.cellCount : 0;
  }

  /** Meshes of streamed content drawn now. */
  get streamedMeshes(): number {
    return this.streamed.visible ? this.streamed.children.length : 0;
  }

  /** The path through `path` (a single point shows as a dot). */
  setPath(path: readonly Vec3[]): void {
    const flat = new Float32Array(path.flatMap((p) => [p[0], p[1], p[2]]));
    const g = new BufferGeometry();
    g.setAttribute('position', new Float32BufferAttribute(flat, 3));
    this.line.geometry.dispose();
    this.line.geometry = g;
    const pg = new BufferGeometry();
    pg.setAttribute('position', new Float32BufferAttribute(flat.slice(), 3));
    this.points.geometry.dispose();
    this.points.geometry = pg;
    this.pathPoints = path.length;
    this.line.visible = path.length >= 2;
  }

  /** Outline the cells the planned path crosses (each once), or none. */
  setCells(cells: readonly CellPublic[]): void {
    const g = new BufferGeometry();
    g.setAttribute('position', new Float32BufferAttribute(boxEdgePositions(cells), 3));
    this.cells.geometry.dispose();
    this.cells.geometry = g;
    this.cellCount = cells.length;
  }

  setCellsVisible(visible: boolean): void {
    this.cells.visible = visible;
  }

  /** Outline the cell the drone is in (null: none). */
  setCurrentCell(cell: CellPublic | null): void {
    this.current.visible = cell !== null;
    if (!cell) return;
    const g = new BufferGeometry();
    g.setAttribute('position', new Float32BufferAttribute(boxEdgePositions([cell]), 3));
    this.current.geometry.dispose();
    this.current.geometry = g;
  }

  /** Put the drone at `p` heading along `direction` (null: hide it). `size` is its length, m. */
  setDrone(p: Vec3 | null, direction: Vec3 = [1, 0, 0], size = 2.4): void {
    this.drone.visible = p !== null;
    if (!p) return;
    this.drone.position.set(p[0], p[1], p[2]);
    const d = new Vector3(direction[0], direction[1], direction[2]);
    if (d.lengthSq() > 0) this.drone.quaternion.copy(new Quaternion().setFromUnitVectors(new Vector3(0, 1, 0), d.normalize()));
    this.drone.scale.setScalar(size / 2.4);
  }

  /**
   * The meshes of a cell or delta GLB as stream items: every node with numeric `extras.feature`
   * and a level, placed in the map-local frame (the GLBs share the root node's centre translation).
   */
  async parseGlb(data: ArrayBuffer): Promise<StreamItem<Mesh>[]> {
    const gltf = await this.loader.parseAsync(data, '');
    gltf.scene.updateMatrixWorld(true);
    const out: StreamItem<Mesh>[] = [];
    const meshes: Mesh[] = [];
    gltf.scene.traverse((o) => {
      if (isMesh(o)) meshes.push(o);
    });
    for (const mesh of meshes) {
      let feature: unknown;
      let lod: unknown;
      let plane: unknown;
      for (let o: Object3D | null = mesh; o; o = o.parent) {
        if (typeof o.userData?.feature === 'number') {
          feature = o.userData.feature;
          lod = o.userData.lod;
          plane = o.userData.plane;
          break;
        }
      }
      if (typeof feature !== 'number' || !isLodLevel(lod)) continue;
      mesh.removeFromParent();
      mesh.matrixWorld.decompose(mesh.position, mesh.quaternion, mesh.scale);
      mesh.userData.feature = feature;
      mesh.userData.lod = lod;
      if (typeof plane === 'number') mesh.userData.plane = plane; // a piece: coloured as its plane
      mesh.updateMatrix();
      this.materials.apply(mesh);
      out.push({ feature, lod, payload: mesh });
    }
    return out;
  }

  /** Draw the items that appeared and stop drawing those that went. */
  showItems(shown: readonly StreamItem<Mesh>[], hidden: readonly StreamItem<Mesh>[]): void {
    for (const i of hidden) i.payload.removeFromParent();
    for (const i of shown) this.streamed.add(i.payload);
  }

  /** Free meshes no longer held. */
  discard(meshes: readonly Mesh[]): void {
    for (const m of meshes) {
      m.removeFromParent();
      m.geometry.dispose();
      const natural = m.userData.navtilesNaturalMaterial as Material | undefined;
      natural?.dispose();
    }
  }

  setStreamedVisible(visible: boolean): void {
    this.streamed.visible = visible;
  }

  dispose(): void {
    this.discard(this.streamed.children.filter(isMesh));
    for (const o of [this.line, this.points, this.cells, this.current]) o.geometry.dispose();
    this.drone.geometry.dispose();
    for (const m of [this.lineMaterial, this.pointMaterial, this.cellMaterial, this.currentMaterial, this.droneMaterial]) m.dispose();
    this.materials.dispose();
    this.group.removeFromParent();
  }
}
