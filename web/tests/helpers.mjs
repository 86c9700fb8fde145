// What the viewer's unit tests (web/tests/*.test.mjs) share.

/** Deterministic pseudo-random numbers in [0, 1) (a 32-bit LCG) for seeded property checks. */
export function rng(seed) {
  let s = seed >>> 0;
  return () => {
    s = (Math.imul(s, 1664525) + 1013904223) >>> 0;
    return s / 2 ** 32;
  };
}
