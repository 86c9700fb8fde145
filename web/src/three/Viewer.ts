import { Color, DirectionalLight, HemisphereLight, PerspectiveCamera, Scene, Vector3, WebGLRenderer } from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import type { Bounds } from '../core/types.js';
import { frameBox } from './framing.js';

export const BACKGROUND = 0x1b1f24;

export interface RenderInfo {
  calls: number;
  triangles: number;
  points: number;
  lines: number;
  frame: number;
}

/**
 * The WebGL canvas: a z-up perspective camera with orbit controls over a scene that renders on
 * demand (after camera moves, loaded tiles or a resize), so an idle viewer costs no GPU time.
 */
export class Viewer {
  readonly renderer: WebGLRenderer;
  readonly scene = new Scene();
  readonly camera: PerspectiveCamera;
  readonly controls: OrbitControls;
  readonly container: HTMLElement;

  private dirty = true;
  /** A before-render hook asked to run again next frame (tiles still loading). */
  private updating = false;
  private frameHandle = 0;
  private readonly resizeObserver: ResizeObserver;
  private readonly beforeRender = new Set<() => boolean>();
  private sceneRadius = 100;
  /** The bounds the camera is framed on, until the user moves it: a resize frames them again. */
  private framed: Bounds | null = null;
  private disposed = false;

  /** @throws Error when the browser cannot create a WebGL context. */
  constructor(container: HTMLElement) {
    this.container = container;
    this.renderer = new WebGLRenderer({ antialias: false, preserveDrawingBuffer: true, powerPreference: 'high-performance' });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(new Color(BACKGROUND), 1);
    this.renderer.domElement.id = 'viewer-canvas';
    container.appendChild(this.renderer.domElement);

    this.scene.background = new Color(BACKGROUND);
    // Mesh tiles (the planar features) carry lit PBR materials; points and overlays ignore lights.
    const sky = new HemisphereLight(0xdde6f0, 0x3a3428, 1.1);
    sky.position.set(0, 0, 1);
    const sun = new DirectionalLight(0xffffff, 1.2);
    sun.position.set(-0.5, -0.8, 1.2);
    this.scene.add(sky, sun);
    this.camera = new PerspectiveCamera(50, 1, 0.1, 10000);
    // z up, as the map-local frame; set before the controls read it.
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(-100, -100, 100);

    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = true;
    this.controls.dampingFactor = 0.15;
    this.controls.screenSpacePanning = false;
    this.controls.addEventListener('change', () => this.onCameraChange());
    this.controls.addEventListener('start', () => {
      this.framed = null;
    });

    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(container);
    this.resize();
    this.loop();
  }

  /**
   * Run `fn` before each frame is drawn (the tiles renderer updates its tile set there).
   * While any hook returns true the hooks run every animation frame, even with nothing to draw.
   */
  onBeforeRender(fn: () => boolean): () => void {
    this.beforeRender.add(fn);
    return () => this.beforeRender.delete(fn);
  }

  /** Draw a new frame at the next animation frame. */
  requestRender(): void {
    this.dirty = true;
  }

  /** Put the camera where the whole box is in view, looking from the south-west and above. */
  frameBounds(bounds: Bounds): void {
    const { clientWidth: w, clientHeight: h } = this.container;
    const f = frameBox(bounds.min, bounds.max, this.camera.fov, w > 0 && h > 0 ? w / h : 1);
    const size = new Vector3(...bounds.max).sub(new Vector3(...bounds.min));
    this.sceneRadius = Math.max(size.length() / 2, 1);
    // Drop the motion damping still owes from the last drag, so the framing is exact.
    this.controls.enableDamping = false;
    this.controls.update();
    this.controls.enableDamping = true;
    this.camera.position.set(...f.position);
    this.controls.target.set(...f.target);
    this.controls.maxDistance = this.sceneRadius * 20;
    this.controls.minDistance = Math.max(this.sceneRadius * 1e-3, 0.05);
    this.controls.update();
    this.updateClipping();
    this.framed = bounds;
    this.requestRender();
  }

  /** Normalised device coordinates of a point of the scene, or null when it is behind the camera. */
  project(p: readonly [number, number, number]): [number, number] | null {
    this.camera.updateMatrixWorld();
    const v = new Vector3(p[0], p[1], p[2]).project(this.camera);
    return v.z > 1 || v.z < -1 ? null : [v.x, v.y];
  }

  renderInfo(): RenderInfo {
    const r = this.renderer.info.render;
    return { calls: r.calls, triangles: r.triangles, points: r.points, lines: r.lines, frame: r.frame };
  }

  resize(): void {
    const w = Math.max(1, this.container.clientWidth);
    const h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h, true);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    if (this.framed) this.frameBounds(this.framed);
    this.requestRender();
  }

  dispose(): void {
    this.disposed = true;
    cancelAnimationFrame(this.frameHandle);
    this.resizeObserver.disconnect();
    this.controls.dispose();
    this.renderer.dispose();
    this.renderer.domElement.remove();
  }

  private onCameraChange(): void {
    this.updateClipping();
    this.requestRender();
  }

  /** Keep the depth range proportional to the orbit distance so zooming in never clips points. */
  private updateClipping(): void {
    const dist = this.camera.position.distanceTo(this.controls.target);
    this.camera.near = Math.max(dist / 1000, 0.01);
    this.camera.far = dist + this.sceneRadius * 4;
    this.camera.updateProjectionMatrix();
  }

  private loop = (): void => {
    if (this.disposed) return;
    this.frameHandle = requestAnimationFrame(this.loop);
    // With damping the controls keep moving a few frames after the pointer stops.
    if (this.controls.update()) this.dirty = true;
    if (!this.dirty && !this.updating) return;
    this.camera.updateMatrixWorld();
    let again = false;
    for (const fn of this.beforeRender) if (fn()) again = true;
    this.updating = again;
    // The hooks mark the frame dirty when what is shown changed (a tile appeared or went).
    if (!this.dirty) return;
    this.dirty = false;
    this.renderer.render(this.scene, this.camera);
  };
}
