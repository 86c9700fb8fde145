import {
  CanvasTexture,
  Color,
  ConeGeometry,
  CylinderGeometry,
  DataTexture,
  DoubleSide,
  Group,
  InstancedMesh,
  LinearFilter,
  Matrix4,
  Mesh,
  MeshBasicMaterial,
  PlaneGeometry,
  Raycaster,
  RGBAFormat,
  SphereGeometry,
  Sprite,
  SpriteMaterial,
  SRGBColorSpace,
  UnsignedByteType,
  Vector2,
  type Camera,
} from 'three';
import { SENSOR_KIND_COLORS, STALE_SENSOR_COLOR } from '../core/classColors.js';
import { heightAt, type HeightField } from '../core/ground.js';
import type { EventPin, HeatLayerData, SensorPin } from '../core/opsView.js';
import type { Vec3 } from '../core/types.js';

export type SensorMarkerInput = SensorPin;
export type EventMarkerInput = EventPin;
/** A heat texture laid over the map, HEAT_HEIGHT_M above the ground. */
export type HeatInput = Pick<HeatLayerData, 'rgba' | 'width' | 'height' | 'x0' | 'y0' | 'cell'>;

/** Events at one place stack upwards, at most this many. */
export const MAX_STACK = 24;
const MAX_EVENT_MARKERS = 2000;
/** Height of the heat layer above the ground: ambient dose rates are given at 1 m. */
export const HEAT_HEIGHT_M = 1;

/**
 * Ops overlay in the map-local frame: sensor pins (coloured by kind, grey when stale, with their
 * id), event spheres coloured by class (events at the same place stack upwards, newest lowest)
 * and the radiation heat texture over the ground.
 */
export class OpsLayer {
  readonly group = new Group();
  private size: number;
  private readonly fallbackGround: number;
  private groundField: HeightField | null = null;
  private heatIn: HeatInput | null = null;
  private readonly minSize: number;
  private readonly maxSize: number;
  private sensorsIn: readonly SensorMarkerInput[] = [];
  private eventsIn: readonly EventMarkerInput[] = [];
  private readonly sensors = new Group();
  private readonly sphere = new SphereGeometry(1, 16, 10);
  private readonly pole = new CylinderGeometry(1, 1, 1, 8);
  private readonly head = new ConeGeometry(1, 1, 12);
  private readonly eventMaterial = new MeshBasicMaterial({ color: 0xffffff });
  private events: InstancedMesh | null = null;
  private eventIds: string[] = [];
  private heat: Mesh<PlaneGeometry, MeshBasicMaterial> | null = null;
  private heatCovered = 0;
  private sensorCount = 0;
  private sensorsKey = '';
  private eventsKey = '';
  private readonly raycaster = new Raycaster();

  /**
   * @param diagonal the map's bounds diagonal, metres (bounds the marker size).
   * @param groundZ the ground height until `setGround` gives a terrain (the map's lowest z).
   */
  constructor(diagonal: number, groundZ: number) {
    this.minSize = Math.max(0.05, diagonal * 0.001);
    this.maxSize = Math.max(this.minSize, diagonal * 0.05);
    this.size = Math.min(this.maxSize, Math.max(this.minSize, diagonal * 0.01));
    this.fallbackGround = groundZ;
    this.group.name = 'ops-layer';
    this.group.add(this.sensors);
  }

  /** Sensor pins drawn now. */
  get sensorMarkers(): number {
    return this.sensorCount;
  }

  /** Event spheres drawn now. */
  get eventMarkers(): number {
    return this.events?.count ?? 0;
  }

  /** The ground height at (x, y): the terrain once known, else the map's lowest z. */
  groundAt(x: number, y: number): number {
    return this.groundField ? heightAt(this.groundField, x, y) : this.fallbackGround;
  }

  /** True once the terrain of the loaded tiles is known. */
  get hasTerrain(): boolean {
    return this.groundField !== null;
  }

  /** Heat texels with any opacity. */
  get heatTexels(): number {
    return this.heatCovered;
  }

  /** The marker size in metres now (pins, spheres and labels scale with it). */
  get markerSize(): number {
    return this.size;
  }

  /**
   * Keep markers about the same size on screen: the caller passes the size in metres that gives
   * the wanted pixels at the camera's distance. Rebuilds only when it changed by over 15 %.
   */
  setMarkerSize(metres: number): boolean {
    const s = Math.min(this.maxSize, Math.max(this.minSize, metres));
    if (!Number.isFinite(s) || Math.abs(s - this.size) <= 0.15 * this.size) return false;
    this.size = s;
    this.rebuild();
    return true;
  }

  /** The terrain the poles stand on and the heat layer is draped over (from the loaded points). */
  setGround(field: HeightField | null): void {
    if (field === this.groundField) return;
    this.groundField = field;
    this.sensorsKey = '';
    this.setSensors(this.sensorsIn);
    this.setHeat(this.heatIn, this.heatCovered);
  }

  private rebuild(): void {
    this.sensorsKey = '';
    this.eventsKey = '';
    this.setSensors(this.sensorsIn);
    this.setEvents(this.eventsIn);
  }

  setSensors(markers: readonly SensorMarkerInput[]): void {
    this.sensorsIn = markers;
    const key = markers.map((m) => `${m.id}:${m.kind}:${m.health}:${m.position.join(',')}`).join('|');
    if (key === this.sensorsKey && this.sensorCount === markers.length) return;
    this.sensorsKey = key;
    this.disposeSensors();
    const s = this.size;
    for (const m of markers) {
      const [x, y, z] = m.position;
      const color = new Color(m.health === 'ok' ? SENSOR_KIND_COLORS[m.kind] : STALE_SENSOR_COLOR);
      const pin = new Group();
      pin.name = `sensor:${m.id}`;
      pin.userData.sensorId = m.id;
      const base = Math.min(this.groundAt(x, y), z);
      const poleLen = Math.max(z - base, 0.01);
      const poleMesh = new Mesh(this.pole, new MeshBasicMaterial({ color }));
      poleMesh.scale.set(s * 0.08, poleLen, s * 0.08);
      poleMesh.rotation.x = Math.PI / 2;
      poleMesh.position.set(x, y, base + poleLen / 2);
      // A cone pointing down at the sensor's position.
      const headMesh = new Mesh(this.head, new MeshBasicMaterial({ color }));
      headMesh.scale.set(s * 0.55, s * 1.2, s * 0.55);
      headMesh.rotation.x = -Math.PI / 2;
      headMesh.position.set(x, y, z + s * 0.6);
      const label = this.labelSprite(m.id, m.health === 'ok' ? '#e6e9ed' : '#ff8a8a');
      // Beside the pin head, so the stack of events above it stays clear.
      label.center.set(-0.12, 0.5);
      label.position.set(x, y, z + s * 0.7);
      pin.add(poleMesh, headMesh, label);
      this.sensors.add(pin);
    }
    this.sensorCount = markers.length;
  }

  setEvents(markers: readonly EventMarkerInput[]): void {
    this.eventsIn = markers;
    const key = markers.map((m) => `${m.id}:${m.color}`).join('|');
    if (key === this.eventsKey && (this.events !== null || markers.length === 0)) return;
    this.eventsKey = key;
    if (this.events) {
      this.events.removeFromParent();
      this.events.dispose();
      this.events = null;
    }
    const stacks = new Map<string, number>();
    const placed: { id: string; p: Vec3; color: string }[] = [];
    for (const m of markers) {
      if (placed.length >= MAX_EVENT_MARKERS) break;
      const key = m.position.map((c) => Math.round(c * 4)).join(',');
      const k = stacks.get(key) ?? 0;
      if (k >= MAX_STACK) continue;
      stacks.set(key, k + 1);
      const [x, y, z] = m.position;
      placed.push({ id: m.id, p: [x, y, z + this.size * (1.75 + 0.9 * k)], color: m.color });
    }
    this.eventIds = placed.map((p) => p.id);
    if (placed.length === 0) return;
    const mesh = new InstancedMesh(this.sphere, this.eventMaterial, placed.length);
    mesh.name = 'event-markers';
    const mtx = new Matrix4();
    const r = this.size * 0.4;
    const c = new Color();
    placed.forEach((p, i) => {
      mtx.makeScale(r, r, r).setPosition(p.p[0], p.p[1], p.p[2]);
      mesh.setMatrixAt(i, mtx);
      mesh.setColorAt(i, c.set(p.color));
    });
    mesh.instanceMatrix.needsUpdate = true;
    if (mesh.instanceColor) mesh.instanceColor.needsUpdate = true;
    mesh.computeBoundingSphere();
    this.events = mesh;
    this.group.add(mesh);
  }

  setHeat(h: HeatInput | null, covered: number): void {
    this.heatIn = h;
    if (this.heat) {
      this.heat.removeFromParent();
      this.heat.material.map?.dispose();
      this.heat.material.dispose();
      this.heat.geometry.dispose();
      this.heat = null;
    }
    this.heatCovered = h ? covered : 0;
    if (!h || covered === 0) return;
    const tex = new DataTexture(h.rgba, h.width, h.height, RGBAFormat, UnsignedByteType);
    tex.colorSpace = SRGBColorSpace;
    tex.magFilter = LinearFilter;
    tex.minFilter = LinearFilter;
    tex.needsUpdate = true;
    const w = h.width * h.cell;
    const hh = h.height * h.cell;
    const mat = new MeshBasicMaterial({ map: tex, transparent: true, depthWrite: false, side: DoubleSide });
    // Draped over the terrain, HEAT_HEIGHT_M up: radiation maps give the dose rate at 1 m.
    const f = this.groundField;
    const geo = new PlaneGeometry(w, hh, f ? f.width : 1, f ? f.height : 1);
    const cx = h.x0 + w / 2;
    const cy = h.y0 + hh / 2;
    const pos = geo.getAttribute('position');
    for (let i = 0; i < pos.count; i += 1) pos.setZ(i, this.groundAt(cx + pos.getX(i), cy + pos.getY(i)) + HEAT_HEIGHT_M);
    pos.needsUpdate = true;
    geo.computeBoundingSphere();
    const mesh = new Mesh(geo, mat);
    mesh.name = 'heat-layer';
    mesh.position.set(cx, cy, 0);
    mesh.renderOrder = 1;
    this.heat = mesh;
    this.group.add(mesh);
  }

  /** Where an event's marker is drawn (map-local), or null when it has none. */
  eventMarkerPosition(id: string): Vec3 | null {
    const i = this.eventIds.indexOf(id);
    if (i < 0 || !this.events) return null;
    const m = new Matrix4();
    this.events.getMatrixAt(i, m);
    return [m.elements[12], m.elements[13], m.elements[14]];
  }

  /** The event whose marker is under normalised device coordinates (x, y in [-1, 1]), or null. */
  pickEvent(ndcX: number, ndcY: number, camera: Camera): string | null {
    if (!this.events) return null;
    this.raycaster.setFromCamera(new Vector2(ndcX, ndcY), camera);
    const hit = this.raycaster.intersectObject(this.events, false)[0];
    return hit && hit.instanceId !== undefined ? (this.eventIds[hit.instanceId] ?? null) : null;
  }

  dispose(): void {
    this.eventsKey = 'disposed';
    this.setEvents([]);
    this.setHeat(null, 0);
    this.disposeSensors();
    this.group.removeFromParent();
    this.sphere.dispose();
    this.pole.dispose();
    this.head.dispose();
    this.eventMaterial.dispose();
  }

  private disposeSensors(): void {
    for (const pin of [...this.sensors.children]) {
      pin.traverse((o) => {
        const m = (o as Mesh).material as MeshBasicMaterial | SpriteMaterial | undefined;
        if (m) {
          m.map?.dispose();
          m.dispose();
        }
      });
      pin.removeFromParent();
    }
    this.sensorCount = 0;
  }

  /** A camera-facing text label, world-sized to the markers. */
  private labelSprite(text: string, color: string): Sprite {
    const px = 28;
    const canvas = document.createElement('canvas');
    const ctx = canvas.getContext('2d');
    const font = `600 ${px}px system-ui, sans-serif`;
    let w = 8 * text.length * (px / 14);
    if (ctx) {
      ctx.font = font;
      w = Math.ceil(ctx.measureText(text).width) + 16;
    }
    canvas.width = w;
    canvas.height = px + 12;
    if (ctx) {
      ctx.font = font;
      ctx.fillStyle = 'rgba(20, 24, 28, 0.75)';
      ctx.fillRect(0, 0, canvas.width, canvas.height);
      ctx.fillStyle = color;
      ctx.textBaseline = 'middle';
      ctx.fillText(text, 8, canvas.height / 2 + 1);
    }
    const tex = new CanvasTexture(canvas);
    tex.colorSpace = SRGBColorSpace;
    const sprite = new Sprite(new SpriteMaterial({ map: tex, depthTest: false, transparent: true }));
    const hWorld = this.size * 1.1;
    sprite.scale.set((hWorld * canvas.width) / canvas.height, hWorld, 1);
    sprite.renderOrder = 2;
    return sprite;
  }
}
