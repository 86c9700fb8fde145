import type { JobPublic, MapPublic } from './types.js';

/** Poll period while some job is queued or running, and otherwise (milliseconds). */
export const ACTIVE_POLL_MS = 1000;
export const IDLE_POLL_MS = 5000;

export function jobIsActive(job: JobPublic | null): boolean {
  return job !== null && (job.state === 'queued' || job.state === 'running');
}

/** True when any map is still being built (its job queued/running, or the map processing). */
export function anyActive(maps: readonly MapPublic[]): boolean {
  return maps.some((m) => jobIsActive(m.job) || m.state === 'processing');
}

/** Delay before the next `GET /api/maps`: fast while work is in flight, slow when all is settled. */
export function nextPollDelay(maps: readonly MapPublic[]): number {
  return anyActive(maps) ? ACTIVE_POLL_MS : IDLE_POLL_MS;
}

export interface Scheduler {
  setTimeout(fn: () => void, ms: number): unknown;
  clearTimeout(handle: unknown): void;
}

const defaultScheduler: Scheduler = {
  setTimeout: (fn, ms) => globalThis.setTimeout(fn, ms),
  clearTimeout: (h) => globalThis.clearTimeout(h as ReturnType<typeof setTimeout>),
};

/**
 * Repeatedly calls `load` with the period `nextPollDelay` picks from its last answer.
 * A failed load is reported and retried at the idle period. `poke()` loads now (after an upload).
 */
export class Poller {
  private handle: unknown = null;
  private running = false;
  private inFlight: Promise<void> | null = null;
  private lastMaps: MapPublic[] = [];

  constructor(
    private readonly load: () => Promise<MapPublic[]>,
    private readonly onMaps: (maps: MapPublic[]) => void,
    private readonly onError: (err: unknown) => void,
    private readonly scheduler: Scheduler = defaultScheduler,
  ) {}

  start(): void {
    if (this.running) return;
    this.running = true;
    void this.tick();
  }

  stop(): void {
    this.running = false;
    if (this.handle !== null) this.scheduler.clearTimeout(this.handle);
    this.handle = null;
  }

  get isRunning(): boolean {
    return this.running;
  }

  /** Load now instead of waiting for the timer; resolves when that load is done. */
  poke(): Promise<void> {
    if (!this.running) return Promise.resolve();
    if (this.handle !== null) this.scheduler.clearTimeout(this.handle);
    this.handle = null;
    return this.tick();
  }

  private tick(): Promise<void> {
    if (this.inFlight) return this.inFlight;
    this.inFlight = (async () => {
      let delay = IDLE_POLL_MS;
      try {
        const maps = await this.load();
        this.lastMaps = maps;
        if (this.running) this.onMaps(maps);
        delay = nextPollDelay(maps);
      } catch (err) {
        if (this.running) this.onError(err);
        delay = anyActive(this.lastMaps) ? ACTIVE_POLL_MS : IDLE_POLL_MS;
      } finally {
        this.inFlight = null;
      }
      if (this.running) this.handle = this.scheduler.setTimeout(() => void this.tick(), delay);
    })();
    return this.inFlight;
  }
}
