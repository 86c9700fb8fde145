/**
 * What a streaming client holds (no three.js): one item per feature, at one level of detail, as
 * delivered by the cell and delta GLBs of `/tiles/{map_id}/cells/...` (every mesh node carries
 * `extras: {feature, lod}`).
 *
 * - A cell GLB is a whole set: it replaces what is held.
 * - A delta GLB `a → b` carries the (feature, lod) items of `b`'s set that `a`'s lacks. Merging
 *   it: an item for a feature not held is added; one for a held feature at another level replaces
 *   it (a feature is drawn once, at the level that arrived last). Then, given `b`'s set (its
 *   features from `GET /cells/{b}/lod`), features `b` does not list are dropped from view, so what
 *   is held is `b`'s feature set again and memory stays bounded by one cell's set.
 *
 * Dropped items are retired, not thrown away at once: should a later cell list a feature that no
 * delta brought again, the retired item is restored. Beyond `retiredLimit` the oldest retired
 * items are discarded (the caller frees them).
 *
 * Payloads (T) are opaque here: the renderer's meshes, or anything a test likes.
 */
import type { FeatureLod } from './types.js';

export interface StreamItem<T> extends FeatureLod {
  payload: T;
}

/** What one merge changed. */
export interface MergeChange<T> {
  /** items that appeared in view (new features, new levels, restored ones) */
  shown: StreamItem<T>[];
  /** items that left the view (replaced by another level, or dropped/retired) */
  hidden: StreamItem<T>[];
  /** payloads no longer held nor retired: free them */
  discarded: T[];
  added: number;
  replaced: number;
  dropped: number;
  restored: number;
  /** features the target set lists that are still not held after the merge */
  missing: number[];
  /** items of the GLB for a feature the GLB carried twice (the last one wins) */
  duplicates: number;
}

function emptyChange<T>(): MergeChange<T> {
  return { shown: [], hidden: [], discarded: [], added: 0, replaced: 0, dropped: 0, restored: 0, missing: [], duplicates: 0 };
}

export class HeldSet<T> {
  private readonly items = new Map<number, StreamItem<T>>();
  /** retired items by feature, oldest first (Map keeps insertion order) */
  private readonly retired = new Map<number, StreamItem<T>>();
  readonly retiredLimit: number;

  constructor(retiredLimit = 4096) {
    if (!(retiredLimit >= 0)) throw new RangeError(`retiredLimit must be ≥ 0, got ${retiredLimit}`);
    this.retiredLimit = retiredLimit;
  }

  get size(): number {
    return this.items.size;
  }

  get retiredSize(): number {
    return this.retired.size;
  }

  get(feature: number): StreamItem<T> | undefined {
    return this.items.get(feature);
  }

  /** The held (feature, lod) pairs, by ascending feature id. */
  levels(): FeatureLod[] {
    return [...this.items.values()].map((i) => ({ feature: i.feature, lod: i.lod })).sort((a, b) => a.feature - b.feature);
  }

  /** The held features, ascending. */
  features(): number[] {
    return [...this.items.keys()].sort((a, b) => a - b);
  }

  /**
   * Everything kept, drawn or retired: per feature the item that arrived last. A client that keeps
   * what it received (unbounded `retiredLimit`) and only ever receives what it does not cover yet
   * holds there the finest level it received of each feature.
   */
  kept(): FeatureLod[] {
    const out = new Map<number, FeatureLod>();
    for (const i of this.retired.values()) out.set(i.feature, { feature: i.feature, lod: i.lod });
    for (const i of this.items.values()) out.set(i.feature, { feature: i.feature, lod: i.lod });
    return [...out.values()].sort((a, b) => a.feature - b.feature);
  }

  /** The held items (insertion order). */
  values(): StreamItem<T>[] {
    return [...this.items.values()];
  }

  /**
   * Hold exactly the items of a whole cell GLB. Items of the same feature and level already held
   * are kept (their new payload is discarded); everything else held is retired.
   */
  loadCell(incoming: readonly StreamItem<T>[]): MergeChange<T> {
    const change = emptyChange<T>();
    const byFeature = this.dedupe(incoming, change);
    const relevelled = new Set<number>();
    for (const [feature, old] of [...this.items]) {
      const next = byFeature.get(feature);
      if (next && next.lod === old.lod) continue;
      this.items.delete(feature);
      change.hidden.push(old);
      if (!next) {
        change.dropped += 1;
        this.retire(old, change);
      } else {
        change.discarded.push(old.payload);
        change.replaced += 1;
        relevelled.add(feature);
      }
    }
    for (const [feature, item] of byFeature) {
      const held = this.items.get(feature);
      if (held) {
        if (held.payload !== item.payload) change.discarded.push(item.payload);
        continue;
      }
      this.takeFromRetired(feature, change);
      this.items.set(feature, item);
      change.shown.push(item);
      if (!relevelled.has(feature)) change.added += 1;
    }
    return change;
  }

  /**
   * Merge a delta GLB's items, then (with `target`, the entered cell's features) drop the features
   * the cell does not list and restore retired ones it lists but nothing brought.
   */
  mergeDelta(incoming: readonly StreamItem<T>[], target: Iterable<number> | null): MergeChange<T> {
    const change = emptyChange<T>();
    for (const [feature, item] of this.dedupe(incoming, change)) {
      const held = this.items.get(feature);
      if (held && held.lod === item.lod) {
        // the same level again (a server that resends): keep what is drawn
        if (held.payload !== item.payload) change.discarded.push(item.payload);
        continue;
      }
      this.takeFromRetired(feature, change);
      if (held) {
        change.hidden.push(held);
        change.discarded.push(held.payload);
        change.replaced += 1;
      } else change.added += 1;
      this.items.set(feature, item);
      change.shown.push(item);
    }
    if (target !== null) {
      const want = new Set(target);
      for (const [feature, item] of [...this.items]) {
        if (want.has(feature)) continue;
        this.items.delete(feature);
        change.hidden.push(item);
        change.dropped += 1;
        this.retire(item, change);
      }
      for (const feature of [...want].sort((a, b) => a - b)) {
        if (this.items.has(feature)) continue;
        const back = this.retired.get(feature);
        if (back) {
          this.retired.delete(feature);
          this.items.set(feature, back);
          change.shown.push(back);
          change.restored += 1;
        } else change.missing.push(feature);
      }
    }
    return change;
  }

  /** Let go of everything: the payloads to free. */
  clear(): T[] {
    const out = [...this.items.values(), ...this.retired.values()].map((i) => i.payload);
    this.items.clear();
    this.retired.clear();
    return out;
  }

  private dedupe(incoming: readonly StreamItem<T>[], change: MergeChange<T>): Map<number, StreamItem<T>> {
    const byFeature = new Map<number, StreamItem<T>>();
    for (const item of incoming) {
      const prev = byFeature.get(item.feature);
      if (prev) {
        change.duplicates += 1;
        change.discarded.push(prev.payload);
      }
      byFeature.set(item.feature, item);
    }
    return byFeature;
  }

  private retire(item: StreamItem<T>, change: MergeChange<T>): void {
    const prev = this.retired.get(item.feature);
    if (prev) {
      this.retired.delete(item.feature);
      if (prev.payload !== item.payload) change.discarded.push(prev.payload);
    }
    this.retired.set(item.feature, item);
    while (this.retired.size > this.retiredLimit) {
      const oldest = this.retired.keys().next().value as number;
      change.discarded.push((this.retired.get(oldest) as StreamItem<T>).payload);
      this.retired.delete(oldest);
    }
  }

  /** A feature arrives anew: a retired copy of it is no longer needed. */
  private takeFromRetired(feature: number, change: MergeChange<T>): void {
    const old = this.retired.get(feature);
    if (old) {
      this.retired.delete(feature);
      change.discarded.push(old.payload);
    }
  }
}

/**
 * The (feature, lod) items named by a GLB's node extras, read from its JSON chunk (glTF 2.0 binary:
 * 12-byte header, then a JSON chunk). Nodes without numeric `extras.feature` are skipped.
 * @throws Error when the bytes are not a GLB.
 */
export function glbFeatureLevels(glb: ArrayBuffer | Uint8Array): FeatureLod[] {
  const bytes = glb instanceof Uint8Array ? glb : new Uint8Array(glb);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  if (bytes.byteLength < 20 || view.getUint32(0, true) !== 0x46546c67) throw new Error('not a GLB (no glTF magic)');
  const jsonLength = view.getUint32(12, true);
  if (view.getUint32(16, true) !== 0x4e4f534a || 20 + jsonLength > bytes.byteLength) throw new Error('the GLB has no JSON chunk first');
  const json = JSON.parse(new TextDecoder().decode(bytes.subarray(20, 20 + jsonLength))) as { nodes?: Array<{ extras?: { feature?: unknown; lod?: unknown } }> };
  const out: FeatureLod[] = [];
  for (const n of json.nodes ?? []) {
    const f = n.extras?.feature;
    const lod = n.extras?.lod;
    if (typeof f === 'number' && Number.isFinite(f) && (lod === 'fine' || lod === 'medium' || lod === 'coarse')) out.push({ feature: f, lod });
  }
  return out;
}
