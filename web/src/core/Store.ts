/** A minimal observable state container: `set` merges a patch and notifies every subscriber. */
export class Store<T extends object> {
  private state: T;
  private readonly listeners = new Set<(state: T, prev: T) => void>();

  constructor(initial: T) {
    this.state = initial;
  }

  get(): T {
    return this.state;
  }

  set(patch: Partial<T>): void {
    const prev = this.state;
    this.state = { ...prev, ...patch };
    for (const fn of this.listeners) fn(this.state, prev);
  }

  /** Register a listener; returns the function that removes it. */
  subscribe(fn: (state: T, prev: T) => void): () => void {
    this.listeners.add(fn);
    return () => this.listeners.delete(fn);
  }
}
