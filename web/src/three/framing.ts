/**
 * Camera placement that shows a whole axis-aligned box, in a z-up frame.
 * Plain math on number arrays, so it is testable without a WebGL context.
 */

export type V3 = [number, number, number];

export interface Framing {
  position: V3;
  target: V3;
  near: number;
  far: number;
}

function sub(a: V3, b: V3): V3 {
  return [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
}
function dot(a: V3, b: V3): number {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}
function cross(a: V3, b: V3): V3 {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}
function normalize(a: V3): V3 {
  const n = Math.hypot(a[0], a[1], a[2]);
  return n > 0 ? [a[0] / n, a[1] / n, a[2] / n] : [0, 0, 1];
}

/**
 * Where to put a perspective camera so that every corner of the box is inside the view.
 *
 * @param min box minimum corner (3,), z up.
 * @param max box maximum corner (3,).
 * @param vfovDeg vertical field of view in degrees.
 * @param aspect width / height of the viewport.
 * @param azimuthDeg compass direction the camera looks from, degrees counter-clockwise from +x
 *   (225 = from the south-west).
 * @param elevationDeg angle of the view line above the horizontal plane.
 * @param margin fraction of the view left free around the box (0.1 = 10 %).
 */
export function frameBox(
  min: V3,
  max: V3,
  vfovDeg: number,
  aspect: number,
  azimuthDeg = 235,
  elevationDeg = 35,
  margin = 0.08,
): Framing {
  const lo: V3 = [Math.min(min[0], max[0]), Math.min(min[1], max[1]), Math.min(min[2], max[2])];
  const hi: V3 = [Math.max(min[0], max[0]), Math.max(min[1], max[1]), Math.max(min[2], max[2])];
  const center: V3 = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
  const radius = Math.max(Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2, 1e-3);

  const az = (azimuthDeg * Math.PI) / 180;
  const el = (elevationDeg * Math.PI) / 180;
  // d points from the target towards the camera.
  const d = normalize([Math.cos(az) * Math.cos(el), Math.sin(az) * Math.cos(el), Math.sin(el)]);
  const right = normalize(cross([-d[0], -d[1], -d[2]], [0, 0, 1]));
  const up = normalize(cross(right, [-d[0], -d[1], -d[2]]));

  const tanV = Math.tan(((vfovDeg * Math.PI) / 180) / 2) * (1 - margin);
  const tanH = tanV * Math.max(aspect, 1e-3);

  let distance = 0;
  for (let i = 0; i < 8; i += 1) {
    const corner: V3 = [i & 1 ? hi[0] : lo[0], i & 2 ? hi[1] : lo[1], i & 4 ? hi[2] : lo[2]];
    const q = sub(corner, center);
    const along = dot(q, d);
    // The corner's depth in front of the camera is distance - along; it must cover its offsets.
    distance = Math.max(
      distance,
      along + Math.abs(dot(q, right)) / tanH,
      along + Math.abs(dot(q, up)) / tanV,
    );
  }
  distance = Math.max(distance, radius * 0.5);

  const position: V3 = [center[0] + d[0] * distance, center[1] + d[1] * distance, center[2] + d[2] * distance];
  const near = Math.max((distance - radius) * 0.5, distance / 1000, 0.01);
  const far = (distance + radius) * 4;
  return { position, target: center, near, far };
}
