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

export type LodLevel = 'coarse' | 'medium' | 'fine';
export type LodMode = 'auto' | LodLevel;

/** Coarse to fine, the order of the tileset's refinement. */
export const LOD_LEVELS: readonly LodLevel[] = Object.freeze(['coarse', 'medium', 'fine'] as LodLevel[]);
export const LOD_MODES: readonly LodMode[] = Object.freeze(['auto', 'fine', 'medium', 'coarse'] as LodMode[]);

const LEVEL_URI = /(?:^|\/)mesh\/(coarse|medium|fine)\/[^/]+$/;

export function isLodLevel(v: unknown): v is LodLevel {
  return v === 'coarse' || v === 'medium' || v === 'fine';
}

export function isLodMode(v: unknown): v is LodMode {
  return v === 'auto' || isLodLevel(v);
}

/** The level of a tile from its content URI (`mesh/medium/3.glb` → "medium"), or null for other tiles. */
export function lodOfUri(uri: string | null | undefined): LodLevel | null {
  if (!uri) return null;
  const path = uri.replace(/[?#].*$/, '');
  const m = LEVEL_URI.exec(path);
  return m ? (m[1] as LodLevel) : null;
}

/** The screen-space error a mesh tile of `level` gets under `mode`, given the error the camera gives it. */
export function forcedViewError(level: LodLevel, mode: LodMode, error: number): number {
  if (mode === 'auto') return error;
  const tile = LOD_LEVELS.indexOf(level);
  const forced = LOD_LEVELS.indexOf(mode);
  if (tile < forced) return Infinity;
  if (tile === forced) return 0;
  return error;
}

/** Faces per level, zero-filled. */
export type LodFaces = Record<LodLevel, number>;

export function emptyLodFaces(): LodFaces {
  return { coarse: 0, medium: 0, fine: 0 };
}
