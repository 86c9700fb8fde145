import { ApiError, errorFromBody } from './ApiError.js';
import type { FetchLike } from './ApiClient.js';
import type { Scheduler } from './polling.js';
import { SseParser, type SseItem } from './sse.js';
import type { EventPublic } from './types.js';

/** What the live stream is doing. `failed` is final (the key was refused); `stopped` was asked for. */
export type StreamState = 'idle' | 'connecting' | 'open' | 'retrying' | 'stopped' | 'failed';

export interface StreamStatus {
  state: StreamState;
  /** Consecutive connection attempts that ended without the stream opening (0 while open). */
  failures: number;
  /** Delay before the next attempt while `retrying`, milliseconds. */
  retryInMs: number | null;
  /** Seq of the newest event received, or the seq the stream opened after: sent as Last-Event-ID. */
  lastSeq: number | null;
  /** Why the last connection ended or failed. */
  error: string | null;
  /** Events delivered since start. */
  received: number;
  /** Connections that opened since start. */
  connects: number;
}

export interface EventStreamOptions {
  /** Absolute URL of `GET /api/events/stream`. */
  url: string;
  /** Headers for each connection (the Authorization header; read again at every attempt). */
  headers: () => Record<string, string>;
  onEvent: (event: EventPublic) => void;
  /** The server's `: stream open after seq N` comment: every later event will be delivered. */
  onOpen?: (afterSeq: number) => void;
  onStatus?: (status: StreamStatus) => void;
  /** The stream was refused for good (401, 403, another 4xx): it stops and does not retry. */
  onFatal?: (error: ApiError) => void;
  fetchFn?: FetchLike;
  scheduler?: Scheduler;
  /** Uniform random numbers in [0, 1) for the backoff jitter. */
  random?: () => number;
  /** Reconnection delay before the server sends its own `retry:` (milliseconds). */
  retryMs?: number;
  /** Longest wait between attempts (milliseconds). */
  maxRetryMs?: number;
}

export const DEFAULT_RETRY_MS = 2000;
export const MAX_RETRY_MS = 30000;
const OPEN_COMMENT = /^stream open after seq (\d+)\s*$/;

/**
 * Delay before reconnection attempt `attempt` (1 for the first after a loss): the base doubled per
 * failed attempt, capped at `maxMs`, with "equal jitter" so that clients dropped together (a server
 * restart) do not come back together.
 *
 * @param rand uniform in [0, 1).
 * @returns milliseconds in [d/2, d] where d = min(maxMs, baseMs * 2^(attempt-1)).
 */
export function backoffDelay(attempt: number, baseMs: number, maxMs: number, rand: number): number {
  const n = Math.max(1, Math.floor(attempt));
  const d = Math.min(maxMs, baseMs * 2 ** Math.min(n - 1, 30));
  return Math.round(d * (0.5 + 0.5 * Math.min(Math.max(rand, 0), 1)));
}

const defaultScheduler: Scheduler = {
  setTimeout: (fn, ms) => globalThis.setTimeout(fn, ms),
  clearTimeout: (h) => globalThis.clearTimeout(h as ReturnType<typeof setTimeout>),
};

/**
 * The live events of `GET /api/events/stream`, read with fetch and a ReadableStream so the
 * request can carry the Authorization header. After a lost connection (network error, 5xx, or
 * the server ending the stream) it reconnects with backoff and `Last-Event-ID`, so the server
 * first replays what was stored meanwhile: no event is lost or delivered twice. A refused key
 * (401/403) or a rejected request (4xx) ends it (`failed`).
 */
export class EventStream {
  private readonly opts: EventStreamOptions;
  private readonly fetchFn: FetchLike;
  private readonly scheduler: Scheduler;
  private readonly random: () => number;
  private retryMs: number;
  private readonly maxRetryMs: number;
  private abort: AbortController | null = null;
  private timer: unknown = null;
  private generation = 0;
  private st: StreamStatus = { state: 'idle', failures: 0, retryInMs: null, lastSeq: null, error: null, received: 0, connects: 0 };

  constructor(opts: EventStreamOptions) {
    this.opts = opts;
    this.fetchFn = opts.fetchFn ?? ((i, o) => fetch(i, o));
    this.scheduler = opts.scheduler ?? defaultScheduler;
    this.random = opts.random ?? Math.random;
    this.retryMs = opts.retryMs ?? DEFAULT_RETRY_MS;
    this.maxRetryMs = opts.maxRetryMs ?? MAX_RETRY_MS;
  }

  get status(): StreamStatus {
    return { ...this.st };
  }

  /**
   * Before the stream first opens: resume after this seq (the events up to it are already known,
   * e.g. from a page of `GET /api/events`) instead of starting at the server's present.
   */
  resumeAfter(seq: number): void {
    if (this.st.lastSeq === null) this.update({ lastSeq: seq });
  }

  /** Connect (again): also after `stop()`, resuming after the last event received. */
  start(): void {
    if (this.st.state === 'connecting' || this.st.state === 'open') return;
    this.clearTimer();
    this.update({ failures: 0, error: null });
    void this.connect();
  }

  /** Close the connection and stop reconnecting. */
  stop(): void {
    this.generation += 1;
    this.clearTimer();
    this.abort?.abort();
    this.abort = null;
    this.update({ state: 'stopped', retryInMs: null });
  }

  private clearTimer(): void {
    if (this.timer !== null) this.scheduler.clearTimeout(this.timer);
    this.timer = null;
  }

  private update(patch: Partial<StreamStatus>): void {
    this.st = { ...this.st, ...patch };
    this.opts.onStatus?.({ ...this.st });
  }

  private async connect(): Promise<void> {
    const gen = ++this.generation;
    const ctrl = new AbortController();
    this.abort = ctrl;
    this.update({ state: 'connecting', retryInMs: null });
    const headers: Record<string, string> = { Accept: 'text/event-stream', ...this.opts.headers() };
    if (this.st.lastSeq !== null) headers['Last-Event-ID'] = String(this.st.lastSeq);
    let opened = false;
    try {
      const res = await this.fetchFn(this.opts.url, { headers, signal: ctrl.signal, cache: 'no-store' });
      if (gen !== this.generation) return;
      if (!res.ok) {
        const text = await res.text().catch(() => '');
        let body: unknown = text;
        try {
          body = JSON.parse(text);
        } catch {
          // not JSON: the text goes into the message
        }
        const err = errorFromBody(res.status, res.statusText, body);
        if (res.status >= 400 && res.status < 500 && res.status !== 408 && res.status !== 429) {
          this.fail(err);
          return;
        }
        throw err;
      }
      if (!res.body) {
        this.fail(new ApiError(0, { code: 'stream_unsupported', message: 'This browser cannot read a streamed response; use a current browser.', details: null }));
        return;
      }
      opened = true;
      this.update({ state: 'open', failures: 0, error: null, connects: this.st.connects + 1 });
      const parser = new SseParser(this.st.lastSeq === null ? null : String(this.st.lastSeq));
      const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
      try {
        for (;;) {
          const { value, done } = await reader.read();
          if (gen !== this.generation) return;
          if (done) break;
          for (const item of parser.push(value)) this.handle(item);
        }
      } finally {
        reader.releaseLock();
      }
      if (gen !== this.generation) return;
      this.scheduleRetry('the server closed the stream', true);
    } catch (err) {
      if (gen !== this.generation || ctrl.signal.aborted) return;
      const msg = err instanceof ApiError ? err.describe() : err instanceof Error ? err.message : String(err);
      this.scheduleRetry(msg, opened);
    }
  }

  private handle(item: SseItem): void {
    if (item.kind === 'retry') {
      this.retryMs = item.ms;
      return;
    }
    if (item.kind === 'comment') {
      const m = OPEN_COMMENT.exec(item.text);
      if (m) {
        const seq = Number(m[1]);
        // A stream that resumed replays from lastSeq; a fresh one starts after `seq`.
        if (this.st.lastSeq === null) this.update({ lastSeq: seq });
        this.opts.onOpen?.(seq);
      }
      return;
    }
    if (item.event !== 'event') return;
    let event: EventPublic;
    try {
      event = JSON.parse(item.data) as EventPublic;
    } catch {
      return;
    }
    const seq = typeof event.seq === 'number' ? event.seq : Number(item.id);
    // Never go backwards (a replay overlapping what we had): the server sends seqs in order.
    if (this.st.lastSeq !== null && Number.isFinite(seq) && seq <= this.st.lastSeq) return;
    this.update({ lastSeq: Number.isFinite(seq) ? seq : this.st.lastSeq, received: this.st.received + 1 });
    this.opts.onEvent(event);
  }

  private scheduleRetry(reason: string, wasOpen: boolean): void {
    const failures = wasOpen ? 1 : this.st.failures + 1;
    const delay = backoffDelay(failures, this.retryMs, this.maxRetryMs, this.random());
    this.abort = null;
    this.update({ state: 'retrying', failures, retryInMs: delay, error: reason });
    this.timer = this.scheduler.setTimeout(() => {
      this.timer = null;
      void this.connect();
    }, delay);
  }

  private fail(err: ApiError): void {
    this.abort = null;
    this.update({ state: 'failed', retryInMs: null, error: err.describe() });
    this.opts.onFatal?.(err);
  }
}
