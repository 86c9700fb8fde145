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

function pad2(n: number): string {
  return String(n).padStart(2, '0');
}

/**
 * An RFC 3339 time in the viewer's local time zone: "14:03:07" today, "2024-05-01 14:03:07" on
 * another day (`now` decides what "today" is).
 */
export function formatTime(iso: string | null | undefined, now: Date = new Date()): string {
  if (!iso) return '–';
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return '–';
  const clock = `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
  const sameDay = d.getFullYear() === now.getFullYear() && d.getMonth() === now.getMonth() && d.getDate() === now.getDate();
  return sameDay ? clock : `${d.getFullYear()}-${pad2(d.getMonth() + 1)}-${pad2(d.getDate())} ${clock}`;
}

/** How long ago, coarsely: "12 s ago", "5 min ago", "3 h ago", "2 d ago", "in 4 min" for the future. */
export function formatAge(iso: string | null | undefined, nowMs: number): string {
  if (!iso) return 'never';
  const t = Date.parse(iso);
  if (!Number.isFinite(t)) return '–';
  const s = (nowMs - t) / 1000;
  const a = Math.abs(s);
  const text = a < 60 ? `${Math.round(a)} s` : a < 3600 ? `${Math.round(a / 60)} min` : a < 86400 ? `${Math.round(a / 3600)} h` : `${Math.round(a / 86400)} d`;
  return s >= -1 ? `${text} ago` : `in ${text}`;
}

/** A number with a few significant digits: 0.13473 → "0.135", 41 → "41", null → "–". */
export function formatSig(v: number | null | undefined, digits = 3): string {
  if (v === null || v === undefined || !Number.isFinite(v)) return '–';
  if (Number.isInteger(v) && Math.abs(v) < 1e6) return String(v);
  const a = Math.abs(v);
  if (a >= 100) return v.toFixed(0);
  return Number(v.toPrecision(digits)).toString();
}

/** What a job does, as the map list names it: "build" (build_map), "navigation" (build_nav), "audio". */
export function jobKindLabel(kind: string | null | undefined): string {
  if (kind === 'build_map') return 'build';
  if (kind === 'build_nav') return 'navigation';
  if (kind === 'analyze_audio') return 'audio';
  return kind ?? 'job';
}

/** A job's line in the map list: "navigation · running · pvs". */
export function jobLine(job: { kind?: string | null; state: string; stage?: string | null }): string {
  return `${jobKindLabel(job.kind)} · ${job.state}${job.stage ? ` · ${job.stage}` : ''}`;
}
