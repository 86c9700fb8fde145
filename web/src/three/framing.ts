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
 * Where to put a perspective camera so that every corner of the box is inside the view, as
 * large as the view allows: the camera looks along a fixed direction and is moved sideways and
 * back until the box's projection touches the margin on two opposite sides (top and bottom, or
 * left and right) and is centred on the other axis.
 *
 * For a corner q (relative to the box centre c) let a = q·up, b = q·d, with d pointing from the
 * scene to the camera. With the camera at c + s·up + D·d the corner is at depth D − b and fits
 * vertically iff |a − s| ≤ t (D − b), t = tan(vfov/2)·(1 − margin). All corners fit iff
 * 2 t D ≥ max(a + t b) − min(a − t b), which gives the smallest D; s is the middle of the
 * remaining interval. The horizontal axis is the same with `right` and tan(hfov/2).
 *
 * @param min box minimum corner (3,), z up.
 * @param max box maximum corner (3,).
 * @param vfovDeg vertical field of view in degrees.
 * @param aspect width / height of the viewport.
 * @param azimuthDeg compass direction the camera looks from, degrees counter-clockwise from +x
 *   (235 = from the south-west).
 * @param elevationDeg angle of the view line above the horizontal plane.
 * @param margin fraction of the half-view left free around the box (0.08 = 8 %).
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
  const forward: V3 = [-d[0], -d[1], -d[2]];
  const right = normalize(cross(forward, [0, 0, 1]));
  const up = normalize(cross(right, forward));

  const tanV = Math.tan(((vfovDeg * Math.PI) / 180) / 2) * (1 - margin);
  const tanH = tanV * Math.max(aspect, 1e-3);

  const corners: V3[] = [];
  for (let i = 0; i < 8; i += 1) {
    corners.push(sub([i & 1 ? hi[0] : lo[0], i & 2 ? hi[1] : lo[1], i & 4 ? hi[2] : lo[2]], center));
  }
  const along = corners.map((q) => dot(q, d));

  /** Smallest distance that fits the corners along `axis` with half-angle tangent t. */
  const needed = (axis: V3, t: number): number => {
    let hiSum = -Infinity;
    let loDiff = Infinity;
    corners.forEach((q, i) => {
      const a = dot(q, axis);
      hiSum = Math.max(hiSum, a + t * along[i]);
      loDiff = Math.min(loDiff, a - t * along[i]);
    });
    return (hiSum - loDiff) / (2 * t);
  };
  /** Sideways offset along `axis` that centres the corners' feasible interval at distance D. */
  const offset = (axis: V3, t: number, D: number): number => {
    let lower = -Infinity;
    let upper = Infinity;
    corners.forEach((q, i) => {
      const a = dot(q, axis);
      const slack = t * (D - along[i]);
      lower = Math.max(lower, a - slack);
      upper = Math.min(upper, a + slack);
    });
    return (lower + upper) / 2;
  };

  const distance = Math.max(needed(up, tanV), needed(right, tanH), radius * 1e-3);
  const su = offset(up, tanV, distance);
  const sr = offset(right, tanH, distance);
  const target: V3 = [
    center[0] + su * up[0] + sr * right[0],
    center[1] + su * up[1] + sr * right[1],
    center[2] + su * up[2] + sr * right[2],
  ];
  const position: V3 = [target[0] + d[0] * distance, target[1] + d[1] * distance, target[2] + d[2] * distance];
  const nearest = distance - Math.max(...along);
  const near = Math.max(nearest * 0.5, distance / 1000, 0.01);
  const far = (distance - Math.min(...along)) * 2;
  return { position, target, near, far };
}
