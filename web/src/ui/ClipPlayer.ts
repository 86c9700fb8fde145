import { ApiError } from '../core/ApiError.js';
import { formatTime } from '../core/format.js';
import { clipUrlOf, hasClip, type OpsEvent } from '../core/opsEvents.js';
import { el } from './dom.js';

export type ClipState = 'idle' | 'loading' | 'playing' | 'paused' | 'error';

export interface ClipInfo {
  state: ClipState;
  eventId: string | null;
  /** The blob: URL the <audio> element plays. */
  src: string | null;
  /** The clip URL it was fetched from. */
  url: string | null;
  bytes: number;
  /** Clips that started playing. */
  played: number;
  error: string | null;
}

/** Finds where a clip is served: `GET /api/clips/{clip_id}` answers its `audio_url`. */
export type ClipResolver = (clipId: string, signal: AbortSignal) => Promise<string>;

/**
 * Plays the audio clip of an event. The URL is the event's own `clip_url` if it has one, else
 * the `audio_url` of its `clip_id`. The clip is fetched with the API key (an <audio src> could
 * not send the Authorization header), kept as a blob: URL while it is the current clip, and
 * played from the event's onset to its offset when the event gives them.
 */
export class ClipPlayer {
  readonly root: HTMLElement;
  readonly audio: HTMLAudioElement;
  private readonly title: HTMLElement;
  private readonly error: HTMLElement;
  private info: ClipInfo = { state: 'idle', eventId: null, src: null, url: null, bytes: 0, played: 0, error: null };
  private abort: AbortController | null = null;
  private segmentEnd: number | null = null;
  private segmentTimer: number | null = null;
  private seekingToOnset = false;

  private readonly urls = new Map<string, string>();

  constructor(
    private readonly fetchBlob: (url: string, signal: AbortSignal) => Promise<Blob>,
    private readonly resolveClip: ClipResolver,
  ) {
    this.audio = el('audio', { id: 'clip-audio', controls: true, preload: 'auto' });
    this.title = el('span', { id: 'clip-title', class: 'muted' });
    this.error = el('span', { id: 'clip-error', class: 'error small', hidden: true });
    const close = el('button', { type: 'button', id: 'clip-close', title: 'Close the player', text: '×' });
    close.addEventListener('click', () => this.close());
    this.root = el('div', { id: 'clip-player', class: 'clip-player', hidden: true }, this.title, this.audio, this.error, close);
    this.audio.addEventListener('playing', () => {
      this.info = { ...this.info, state: 'playing', played: this.info.played + 1 };
      this.root.dataset.state = 'playing';
      this.armSegmentEnd();
    });
    this.audio.addEventListener('pause', () => {
      this.disarmSegmentEnd();
      if (this.info.state === 'playing') this.set({ state: 'paused' });
    });
    // timeupdate comes only every 15–250 ms: a timer stops the segment on time, timeupdate backs it up.
    this.audio.addEventListener('timeupdate', () => this.checkSegmentEnd());
    this.audio.addEventListener('seeking', () => {
      // The user moved the playhead: play on from there instead of stopping at the event's end.
      if (!this.seekingToOnset) this.segmentEnd = null;
      this.disarmSegmentEnd();
    });
    this.audio.addEventListener('error', () => {
      if (this.info.src) this.fail(`The clip could not be decoded (${this.audio.error?.message || 'unsupported format'}).`);
    });
  }

  get status(): ClipInfo {
    return { ...this.info };
  }

  /** Fetch and play the clip of `event` (nothing happens for an event without a clip). */
  async play(event: OpsEvent): Promise<void> {
    if (!hasClip(event)) return;
    this.abort?.abort();
    const ctrl = new AbortController();
    this.abort = ctrl;
    this.root.hidden = false;
    this.error.hidden = true;
    this.title.textContent = `${event.label ?? 'audio'} · ${event.sensor_id} · ${formatTime(event.time)}`;
    this.release();
    this.set({ state: 'loading', eventId: event.id, url: null, error: null, bytes: 0 });
    let blob: Blob;
    try {
      const url = await this.urlOf(event, ctrl.signal);
      if (ctrl.signal.aborted) return;
      this.set({ url });
      blob = await this.fetchBlob(url, ctrl.signal);
    } catch (err) {
      if (ctrl.signal.aborted) return;
      this.fail(`Could not load the clip: ${err instanceof ApiError ? err.describe() : err instanceof Error ? err.message : String(err)}`);
      return;
    }
    if (ctrl.signal.aborted) return;
    const src = URL.createObjectURL(blob);
    this.set({ src, bytes: blob.size });
    this.audio.src = src;
    const onset = event.onset_s !== null && event.onset_s > 0 ? event.onset_s : 0;
    this.segmentEnd = event.offset_s !== null && event.offset_s > onset ? event.offset_s : null;
    try {
      if (onset > 0) await this.seek(onset);
      await this.audio.play();
    } catch (err) {
      if (ctrl.signal.aborted) return;
      // The browser refused to start playback (no user gesture): the controls still play it.
      this.set({ state: 'paused', error: err instanceof Error ? err.message : String(err) });
    }
  }

  private async urlOf(event: OpsEvent, signal: AbortSignal): Promise<string> {
    const own = clipUrlOf(event);
    if (own) return own;
    const id = event.clip_id as string;
    let url = this.urls.get(id);
    if (!url) {
      url = await this.resolveClip(id, signal);
      this.urls.set(id, url);
    }
    return url;
  }

  close(): void {
    this.abort?.abort();
    this.audio.pause();
    this.release();
    this.root.hidden = true;
    this.set({ state: 'idle', eventId: null, url: null, bytes: 0, error: null });
  }

  private checkSegmentEnd(): void {
    if (this.segmentEnd !== null && this.audio.currentTime >= this.segmentEnd - 0.01) {
      this.segmentEnd = null;
      this.audio.pause();
    }
  }

  private armSegmentEnd(): void {
    this.disarmSegmentEnd();
    if (this.segmentEnd === null) return;
    const rate = this.audio.playbackRate > 0 ? this.audio.playbackRate : 1;
    const ms = Math.max(0, ((this.segmentEnd - this.audio.currentTime) / rate) * 1000);
    this.segmentTimer = window.setTimeout(() => {
      this.segmentTimer = null;
      this.checkSegmentEnd();
      if (this.segmentEnd !== null && !this.audio.paused) this.armSegmentEnd();
    }, ms);
  }

  private disarmSegmentEnd(): void {
    if (this.segmentTimer !== null) window.clearTimeout(this.segmentTimer);
    this.segmentTimer = null;
  }

  private seek(t: number): Promise<void> {
    return new Promise((resolve) => {
      const go = () => {
        this.seekingToOnset = true;
        this.audio.currentTime = Math.min(t, Number.isFinite(this.audio.duration) ? this.audio.duration : t);
        this.audio.addEventListener('seeked', () => (this.seekingToOnset = false), { once: true });
        resolve();
      };
      if (this.audio.readyState >= 1) go();
      else this.audio.addEventListener('loadedmetadata', go, { once: true });
    });
  }

  private release(): void {
    if (this.info.src) {
      this.audio.removeAttribute('src');
      this.audio.load();
      URL.revokeObjectURL(this.info.src);
    }
    this.info = { ...this.info, src: null };
  }

  private fail(message: string): void {
    this.error.hidden = false;
    this.error.textContent = message;
    this.set({ state: 'error', error: message });
  }

  private set(patch: Partial<ClipInfo>): void {
    this.info = { ...this.info, ...patch };
    this.root.dataset.state = this.info.state;
  }
}
