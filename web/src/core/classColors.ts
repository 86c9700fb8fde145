/** Colours of event classes on the map and in the table: fixed for the classes the classifiers know, stable hashes for others. */

/** The classes of UrbanSound8K, the default model and ESC-50's common urban ones. */
export const CLASS_COLORS: Readonly<Record<string, string>> = {
  gun_shot: '#ff4d4f',
  siren: '#ff9f1c',
  car_horn: '#ffd92f',
  dog_bark: '#c77dff',
  children_playing: '#ff8fab',
  drilling: '#b08968',
  jackhammer: '#d4a373',
  engine_idling: '#4cc9f0',
  air_conditioner: '#5e81f4',
  street_music: '#80ed99',
  crowd: '#f15bb5',
  applause: '#fee440',
  birds: '#9ef01a',
  rain: '#48cae4',
  thunder: '#8d99ae',
  train: '#00bbf9',
};

/** Grey for events without a class (and the "other" legend entry). */
export const UNLABELLED_COLOR = '#b8c0c8';

/** 32-bit FNV-1a hash of a string. */
export function fnv1a(text: string): number {
  let h = 0x811c9dc5;
  for (let i = 0; i < text.length; i += 1) {
    h ^= text.charCodeAt(i);
    h = Math.imul(h, 0x01000193) >>> 0;
  }
  return h >>> 0;
}

/** HSL (h in degrees, s and l in [0, 1]) → "#rrggbb". */
export function hslHex(h: number, s: number, l: number): string {
  const a = s * Math.min(l, 1 - l);
  const f = (n: number) => {
    const k = (n + h / 30) % 12;
    const c = l - a * Math.max(-1, Math.min(k - 3, 9 - k, 1));
    return Math.round(c * 255)
      .toString(16)
      .padStart(2, '0');
  };
  return `#${f(0)}${f(8)}${f(4)}`;
}

/** The colour of a class label: fixed for known classes, otherwise a bright hue picked by the label's hash. */
export function classColor(label: string | null | undefined): string {
  if (!label) return UNLABELLED_COLOR;
  const known = CLASS_COLORS[label];
  if (known) return known;
  return hslHex(fnv1a(label) % 360, 0.75, 0.62);
}

/** "#rrggbb" → [r, g, b] in [0, 1]. */
export function hexToRgb(hex: string): [number, number, number] {
  const m = /^#?([0-9a-f]{6})$/i.exec(hex.trim());
  if (!m) return [1, 1, 1];
  const n = parseInt(m[1], 16);
  return [((n >> 16) & 255) / 255, ((n >> 8) & 255) / 255, (n & 255) / 255];
}

/** Sensor pins by kind, and the grey of a stale or silent sensor. */
export const SENSOR_KIND_COLORS: Readonly<Record<'acoustic' | 'radiation' | 'acoustic+radiation', string>> = {
  acoustic: '#4fb3d9',
  radiation: '#ffd166',
  'acoustic+radiation': '#ef8fff',
};
export const STALE_SENSOR_COLOR = '#8e97a1';
