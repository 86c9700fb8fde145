/**
 * Levels of detail of a map tileset's meshes and the forced-LOD rule.
 *
 * The map tileset (tiles/mesh_tileset.py) stores every mesh tile under `mesh/<level>/`: coarse
 * tiles refine (REPLACE) to medium tiles, which refine to fine leaves, and each level holds every
 * feature once. Forcing a level rewrites the screen-space error of the mesh tiles: coarser levels
 * get an infinite error (no target accepts it, so they always refine and are never drawn), the
 * forced level 0 (every target accepts it, so it never refines), finer levels keep theirs (they
 * are never reached). Then every mesh drawn is of the forced level, whatever the camera distance.
 */

import { LOD_LEVELS, type LodLevel, type StreamLod } from './types.js';

/** Coarse to fine, the order of the tileset's refinement: the wire's LOD_LEVELS (finest first) reversed. */
export const LOD_LEVELS_COARSE_FIRST: readonly LodLevel[] = Object.freeze([...LOD_LEVELS].reverse());

const LEVEL_URI = new RegExp(`(?:^|/)mesh/(${LOD_LEVELS.join('|')})/[^/]+$`);

export function isLodLevel(v: unknown): v is LodLevel {
  return typeof v === 'string' && (LOD_LEVELS as readonly string[]).includes(v);
}

/** The level of a tile from its content URI (`mesh/medium/3.glb` → "medium"), or null for other tiles. */
export function lodOfUri(uri: string | null | undefined): LodLevel | null {
  if (!uri) return null;
  const path = uri.replace(/[?#].*$/, '');
  const m = LEVEL_URI.exec(path);
  return m ? (m[1] as LodLevel) : null;
}

/** The screen-space error a mesh tile of `level` gets under `mode` (auto, or a forced level), given the
 * error the camera gives it. */
export function forcedViewError(level: LodLevel, mode: StreamLod, error: number): number {
  if (mode === 'auto') return error;
  const tile = LOD_LEVELS_COARSE_FIRST.indexOf(level);
  const forced = LOD_LEVELS_COARSE_FIRST.indexOf(mode);
  if (tile < forced) return Infinity;
  if (tile === forced) return 0;
  return error;
}

/** Faces per level, zero-filled. */
export type LodFaces = Record<LodLevel, number>;

export function emptyLodFaces(): LodFaces {
  return { coarse: 0, medium: 0, fine: 0 };
}
