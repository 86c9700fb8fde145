// Decoding of 8-bit, non-interlaced PNG images (what Chromium's screenshots are) into RGBA pixels,
// and the pixel statistics the end-to-end test asserts on.
import { inflateSync } from 'node:zlib';

const SIGNATURE = Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]);
const CHANNELS = { 0: 1, 2: 3, 4: 2, 6: 4 }; // grey, rgb, grey+alpha, rgba

function paeth(a, b, c) {
  const p = a + b - c;
  const pa = Math.abs(p - a);
  const pb = Math.abs(p - b);
  const pc = Math.abs(p - c);
  if (pa <= pb && pa <= pc) return a;
  return pb <= pc ? b : c;
}

/**
 * @param {Buffer} buf PNG file bytes.
 * @returns {{width: number, height: number, rgba: Uint8Array}} rgba has shape (height*width*4,).
 */
export function decodePng(buf) {
  if (!buf.subarray(0, 8).equals(SIGNATURE)) throw new Error('not a PNG file');
  let offset = 8;
  let width = 0;
  let height = 0;
  let bitDepth = 0;
  let colorType = 0;
  let interlace = 0;
  const idat = [];
  while (offset < buf.length) {
    const length = buf.readUInt32BE(offset);
    const type = buf.toString('latin1', offset + 4, offset + 8);
    const data = buf.subarray(offset + 8, offset + 8 + length);
    offset += 12 + length;
    if (type === 'IHDR') {
      width = data.readUInt32BE(0);
      height = data.readUInt32BE(4);
      bitDepth = data[8];
      colorType = data[9];
      interlace = data[12];
    } else if (type === 'IDAT') {
      idat.push(data);
    } else if (type === 'IEND') {
      break;
    }
  }
  const channels = CHANNELS[colorType];
  if (bitDepth !== 8 || channels === undefined || interlace !== 0) {
    throw new Error(`unsupported PNG: bit depth ${bitDepth}, colour type ${colorType}, interlace ${interlace}`);
  }
  const raw = inflateSync(Buffer.concat(idat));
  const stride = width * channels;
  if (raw.length < height * (stride + 1)) throw new Error('truncated PNG data');
  const cur = new Uint8Array(stride);
  const prev = new Uint8Array(stride);
  const rgba = new Uint8Array(width * height * 4);
  for (let y = 0; y < height; y += 1) {
    const filter = raw[y * (stride + 1)];
    const line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let i = 0; i < stride; i += 1) {
      const a = i >= channels ? cur[i - channels] : 0;
      const b = prev[i];
      const c = i >= channels ? prev[i - channels] : 0;
      let v = line[i];
      if (filter === 1) v += a;
      else if (filter === 2) v += b;
      else if (filter === 3) v += (a + b) >> 1;
      else if (filter === 4) v += paeth(a, b, c);
      else if (filter !== 0) throw new Error(`bad PNG filter ${filter} on row ${y}`);
      cur[i] = v & 0xff;
    }
    for (let x = 0; x < width; x += 1) {
      const o = (y * width + x) * 4;
      const s = x * channels;
      if (channels >= 3) {
        rgba[o] = cur[s];
        rgba[o + 1] = cur[s + 1];
        rgba[o + 2] = cur[s + 2];
        rgba[o + 3] = channels === 4 ? cur[s + 3] : 255;
      } else {
        rgba[o] = rgba[o + 1] = rgba[o + 2] = cur[s];
        rgba[o + 3] = channels === 2 ? cur[s + 1] : 255;
      }
    }
    prev.set(cur);
  }
  return { width, height, rgba };
}

/**
 * Statistics of an image against its background (its most frequent colour).
 * A pixel is foreground when any channel differs from the background by more than `tolerance`.
 * A frame of `margin` pixels is left out (element screenshots can catch a neighbour's edge).
 *
 * @returns background [r,g,b], foreground fraction, number of distinct colours, and the
 *   foreground's bounding box as fractions of the image size.
 */
export function pixelStats(full, tolerance = 6, margin = 2) {
  const img = crop(full, margin);
  const { width, height, rgba } = img;
  const counts = new Map();
  for (let i = 0; i < rgba.length; i += 4) {
    const key = (rgba[i] << 16) | (rgba[i + 1] << 8) | rgba[i + 2];
    counts.set(key, (counts.get(key) ?? 0) + 1);
  }
  let bgKey = 0;
  let bgCount = -1;
  for (const [k, c] of counts) {
    if (c > bgCount) {
      bgKey = k;
      bgCount = c;
    }
  }
  const bg = [(bgKey >> 16) & 255, (bgKey >> 8) & 255, bgKey & 255];
  let fg = 0;
  let minX = width;
  let minY = height;
  let maxX = -1;
  let maxY = -1;
  for (let y = 0; y < height; y += 1) {
    for (let x = 0; x < width; x += 1) {
      const i = (y * width + x) * 4;
      if (
        Math.abs(rgba[i] - bg[0]) > tolerance ||
        Math.abs(rgba[i + 1] - bg[1]) > tolerance ||
        Math.abs(rgba[i + 2] - bg[2]) > tolerance
      ) {
        fg += 1;
        if (x < minX) minX = x;
        if (x > maxX) maxX = x;
        if (y < minY) minY = y;
        if (y > maxY) maxY = y;
      }
    }
  }
  const total = width * height;
  return {
    width,
    height,
    background: bg,
    foregroundFraction: total > 0 ? fg / total : 0,
    distinctColors: counts.size,
    bbox:
      fg > 0
        ? { x0: minX / width, y0: minY / height, x1: (maxX + 1) / width, y1: (maxY + 1) / height }
        : null,
  };
}

/** The image without a frame of `m` pixels. */
export function crop(img, m) {
  const width = Math.max(0, img.width - 2 * m);
  const height = Math.max(0, img.height - 2 * m);
  const rgba = new Uint8Array(width * height * 4);
  for (let y = 0; y < height; y += 1) {
    const src = ((y + m) * img.width + m) * 4;
    rgba.set(img.rgba.subarray(src, src + width * 4), y * width * 4);
  }
  return { width, height, rgba };
}

/** Fraction of pixels whose colour differs (by more than `tolerance` in a channel) between two same-size images. */
export function changedFraction(a, b, tolerance = 6) {
  if (a.width !== b.width || a.height !== b.height) return 1;
  let n = 0;
  for (let i = 0; i < a.rgba.length; i += 4) {
    if (
      Math.abs(a.rgba[i] - b.rgba[i]) > tolerance ||
      Math.abs(a.rgba[i + 1] - b.rgba[i + 1]) > tolerance ||
      Math.abs(a.rgba[i + 2] - b.rgba[i + 2]) > tolerance
    ) {
      n += 1;
    }
  }
  return n / (a.width * a.height);
}
