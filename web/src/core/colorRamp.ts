/**
 * The height colour ramp used for points without COLOR_0: dark blue at the lowest point through
 * teal, green and yellow to near-white at the highest (perceptually ordered, readable on dark grey).
 */

/** Stops of the ramp as [t, r, g, b] with t in [0, 1] increasing and channels in [0, 1]. */
export const HEIGHT_RAMP_STOPS: ReadonlyArray<readonly [number, number, number, number]> = [
  [0.0, 0.16, 0.2, 0.58],
  [0.25, 0.13, 0.52, 0.7],
  [0.5, 0.25, 0.74, 0.45],
  [0.75, 0.95, 0.85, 0.25],
  [1.0, 1.0, 0.97, 0.85],
];

/** Colour of normalised height t (clamped to [0, 1]) as linear-interpolated [r, g, b] in [0, 1]. */
export function heightRamp(t: number): [number, number, number] {
  const x = Number.isFinite(t) ? Math.min(1, Math.max(0, t)) : 0;
  const stops = HEIGHT_RAMP_STOPS;
  for (let i = 1; i < stops.length; i += 1) {
    const [t1, r1, g1, b1] = stops[i];
    if (x <= t1) {
      const [t0, r0, g0, b0] = stops[i - 1];
      const f = t1 > t0 ? (x - t0) / (t1 - t0) : 0;
      return [r0 + (r1 - r0) * f, g0 + (g1 - g0) * f, b0 + (b1 - b0) * f];
    }
  }
  const last = stops[stops.length - 1];
  return [last[1], last[2], last[3]];
}

/**
 * Colours for the heights of n points, packed as rgb triples.
 *
 * @param z heights, shape (n,).
 * @param zMin height mapped to the ramp's start.
 * @param zMax height mapped to the ramp's end (equal to zMin: every point gets the middle colour).
 * @returns Float32Array of shape (n*3,).
 */
export function heightColors(z: ArrayLike<number>, zMin: number, zMax: number): Float32Array {
  const out = new Float32Array(z.length * 3);
  const span = zMax - zMin;
  for (let i = 0; i < z.length; i += 1) {
    const t = span > 0 ? (z[i] - zMin) / span : 0.5;
    const [r, g, b] = heightRamp(t);
    out[i * 3] = r;
    out[i * 3 + 1] = g;
    out[i * 3 + 2] = b;
  }
  return out;
}

/** sRGB-encoded channel in [0, 1] → linear, as three.js expects for vertex colours. */
export function srgbToLinear(c: number): number {
  return c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4);
}
