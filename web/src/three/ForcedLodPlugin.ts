import type { TilesRenderer } from '3d-tiles-renderer';
import { forcedViewError, lodOfUri } from '../core/lod.js';
import type { LodLevel, StreamLod } from '../core/types.js';

/** What the plugin reads of a tile. */
interface TileLike {
  content?: { uri?: string };
}

interface ViewErrorTarget {
  inView: boolean;
  error: number;
  distanceFromCamera: number;
}

type ViewError = (tile: TileLike, target: ViewErrorTarget) => void;

/**
 * A 3DTilesRendererJS plugin that makes the whole map show one LOD of its meshes. It knows a
 * mesh tile's level from its content URI (`mesh/<level>/…`) and rewrites the screen-space error
 * the renderer computes for it by the forced-LOD rule of core/lod.ts, so the renderer's own
 * traversal refines through the coarser levels and stops at the forced one wherever the camera
 * is (also inside a tile's box). "auto" leaves the errors alone: refinement by distance.
 * Point tiles are never touched.
 */
export class ForcedLodPlugin {
  readonly name = 'NAVTILES_FORCED_LOD';
  private tiles: TilesRenderer | null = null;
  private base: ViewError | null = null;
  private readonly levels = new WeakMap<TileLike, LodLevel | null>();
  private modeValue: StreamLod = 'auto';

  init(tiles: TilesRenderer): void {
    this.tiles = tiles;
    const host = tiles as unknown as { calculateTileViewError: ViewError };
    const base = host.calculateTileViewError.bind(tiles) as ViewError;
    this.base = base;
    host.calculateTileViewError = (tile, target) => {
      base(tile, target);
      if (this.modeValue === 'auto') return;
      const level = this.levelOf(tile);
      if (level) target.error = forcedViewError(level, this.modeValue, target.error);
    };
  }

  get mode(): StreamLod {
    return this.modeValue;
  }

  setMode(mode: StreamLod): void {
    if (mode === this.modeValue) return;
    this.modeValue = mode;
    // Re-run the traversal with the new errors.
    this.tiles?.dispatchEvent({ type: 'needs-update' });
  }

  dispose(): void {
    const tiles = this.tiles as unknown as { calculateTileViewError: ViewError } | null;
    if (tiles && this.base) delete (tiles as Partial<typeof tiles>).calculateTileViewError;
    this.tiles = null;
    this.base = null;
  }

  private levelOf(tile: TileLike): LodLevel | null {
    let level = this.levels.get(tile);
    if (level === undefined) {
      level = lodOfUri(tile.content?.uri);
      this.levels.set(tile, level);
    }
    return level;
  }
}
