/** Human-readable numbers for the panels. */

/** 1234567 → "1,234,567". */
export function formatCount(n: number | null | undefined): string {
  if (n === null || n === undefined || !Number.isFinite(n)) return '–';
  return Math.round(n).toLocaleString('en-US');
}

/** 1536 → "1.5 KiB"; null → "–". */
export function formatBytes(n: number | null | undefined): string {
  if (n === null || n === undefined || !Number.isFinite(n)) return '–';
  const units = ['B', 'KiB', 'MiB', 'GiB', 'TiB'];
  let v = n;
  let i = 0;
  while (Math.abs(v) >= 1024 && i < units.length - 1) {
    v /= 1024;
    i += 1;
  }
  return i === 0 ? `${Math.round(v)} B` : `${v.toFixed(v < 10 ? 2 : 1)} ${units[i]}`;
}

/** A length in metres with a precision that suits its size: 0.1234 → "0.123 m", 1234.5 → "1,235 m". */
export function formatMetres(v: number): string {
  if (!Number.isFinite(v)) return '–';
  const a = Math.abs(v);
  if (a >= 1000) return `${Math.round(v).toLocaleString('en-US')} m`;
  if (a >= 10) return `${v.toFixed(1)} m`;
  return `${v.toFixed(3)} m`;
}

/** [x, y, z] → "x, y, z" with two decimals. */
export function formatVec3(v: readonly number[]): string {
  return v.map((c) => (Number.isFinite(c) ? c.toFixed(2) : '–')).join(', ');
}

/** Progress 0..1 → "42 %". */
export function formatPercent(p: number): string {
  const clamped = Math.min(1, Math.max(0, Number.isFinite(p) ? p : 0));
  return `${Math.round(clamped * 100)} %`;
}

/** Extent of bounds along each axis, metres. */
export function boundsSize(bounds: { min: readonly number[]; max: readonly number[] }): [number, number, number] {
  return [0, 1, 2].map((i) => bounds.max[i] - bounds.min[i]) as [number, number, number];
}
