import { formatCount, formatMetres } from '../core/format.js';
import {
  DEFAULT_SPEED_MPS,
  STREAM_DELTAS,
  STREAM_LODS,
  TIME_SCALES,
  isAltitudeMode,
  isStreamDeltas,
  isStreamLod,
  planTotals,
  unflyableReason,
  type AltitudeMode,
  type PathPreset,
} from '../core/mission.js';
import { formatSiBytes } from '../core/streamChart.js';
import type { StreamDeltas, StreamLod, StreamPlan } from '../core/types.js';
import { choice, el, replaceChildren } from './dom.js';
import { StreamChart } from './StreamChart.js';

export interface MissionPanelHandlers {
  onDraw: (on: boolean) => void;
  onAltitude: (mode: AltitudeMode, heightM: number) => void;
  onPreset: (preset: PathPreset) => void;
  onUndo: () => void;
  onClear: () => void;
  /**
   * lookaheadS: seconds of the path ahead each cached download also covers (0: none); refillS: with a
   * lookahead, download only when the buffer covers less than this many seconds (null: every cell)
   */
  onPlan: (speedMps: number, lod: StreamLod, deltas: StreamDeltas, lookaheadS: number, refillS: number | null) => void;
  onFly: (timeScale: number) => void;
  onStop: () => void;
  onFollow: (on: boolean) => void;
  onStreamedOnly: (on: boolean) => void;
  onTimeScale: (scale: number) => void;
}

export interface MissionPanelInitial {
  altitude: AltitudeMode;
  heightM: number;
  preset: PathPreset;
  timeScale: number;
  follow: boolean;
  streamedOnly: boolean;
}

/** What the panel shows; null hides the panel (no map with cells). */
export interface MissionView {
  drawing: boolean;
  clicks: number;
  pathPoints: number;
  pathLengthM: number;
  planning: boolean;
  /** the plan of the path drawn now (null: none, or the path changed since) */
  plan: StreamPlan | null;
  error: string | null;
  flight: FlightView | null;
}

export interface FlightView {
  state: 'flying' | 'done' | 'stopped';
  tS: number;
  durationS: number;
  cell: number | null;
  glbRequests: number;
  glbsPlanned: number;
  bytesReceived: number;
  /** the plan's (gzip) bytes of the downloads completed */
  bytesPlanned: number;
  encodings: string[];
  heldFeatures: number;
  streamedMeshes: number;
  error: string | null;
}

function row(key: string, label: string, text: string, value: string | number): HTMLElement {
  return el('div', { class: 'info-row', 'data-key': key, 'data-value': value }, el('dt', { text: label }), el('dd', { text }));
}

/**
 * The Mission panel: draw a path by clicking the map (altitude over the clicked surfaces, preset
 * shapes, undo, clear), price it with the stream-plan route (speed, LOD strategy) — totals and a
 * chart — and fly it: a drone moves along the path at the chosen speed times the time scale and
 * downloads the cell and delta GLBs as it enters each cell, with live counters.
 */
export class MissionPanel {
  readonly root: HTMLElement;
  readonly chart = new StreamChart();
  private readonly status: HTMLElement;
  private readonly draw: HTMLInputElement;
  private readonly pointsInfo: HTMLElement;
  private readonly undo: HTMLButtonElement;
  private readonly clear: HTMLButtonElement;
  private readonly planButton: HTMLButtonElement;
  private readonly error: HTMLElement;
  private readonly totals: HTMLElement;
  private readonly flyBox: HTMLElement;
  private readonly fly: HTMLButtonElement;
  private readonly stop: HTMLButtonElement;
  private readonly live: HTMLElement;
  private readonly speed: HTMLInputElement;
  private readonly lod: HTMLSelectElement;
  private readonly deltas: HTMLSelectElement;
  private readonly lookahead: HTMLInputElement;
  private readonly refill: HTMLInputElement;
  private readonly flyNote: HTMLElement;
  private readonly scale: HTMLSelectElement;
  private shownPlan: StreamPlan | null = null;

  constructor(handlers: MissionPanelHandlers, initial: MissionPanelInitial) {
    this.status = el('p', { id: 'mission-status', class: 'muted small' });
    this.draw = el('input', { id: 'mission-draw', type: 'checkbox' });
    this.draw.addEventListener('change', () => handlers.onDraw(this.draw.checked));
    const altitude = el(
      'select',
      { id: 'mission-altitude', title: 'How high the path flies over the clicked points' },
      el('option', { value: 'ground', text: 'ground: height above each clicked surface' }),
      el('option', { value: 'aerial', text: 'aerial: one altitude, height above the highest point' }),
    );
    altitude.value = initial.altitude;
    const height = el('input', { id: 'mission-height', type: 'number', min: 0, max: 200, step: 0.5, value: initial.heightM, size: 5, title: 'height above the surface, m' });
    const altitudeChanged = (): void => {
      const h = Number(height.value);
      if (isAltitudeMode(altitude.value) && Number.isFinite(h)) handlers.onAltitude(altitude.value, h);
    };
    altitude.addEventListener('change', altitudeChanged);
    height.addEventListener('change', altitudeChanged);
    const preset = choice<PathPreset>(
      { id: 'mission-preset', title: 'The path made from the clicked points' },
      [['clicked', 'path: as clicked'], ['loop', 'path: loop back to the first point'], ['out-and-back', 'path: out and back']],
      initial.preset,
      (v) => handlers.onPreset(v),
    );
    this.undo = el('button', { id: 'mission-undo', type: 'button', text: 'Undo point' });
    this.undo.addEventListener('click', () => handlers.onUndo());
    this.clear = el('button', { id: 'mission-clear', type: 'button', text: 'Clear' });
    this.clear.addEventListener('click', () => handlers.onClear());
    this.pointsInfo = el('p', { id: 'mission-points', class: 'small' });
    this.speed = el('input', { id: 'mission-speed', type: 'number', min: 0.5, max: 500, step: 0.5, value: DEFAULT_SPEED_MPS, size: 5, title: 'ground speed, m/s' });
    this.lod = el('select', { id: 'mission-lod', title: 'Level-of-detail strategy of the streamed content' });
    for (const l of STREAM_LODS) this.lod.append(el('option', { value: l, text: l === 'auto' ? 'LOD: auto (per cell)' : `LOD: ${l} (forced)` }));
    this.lod.value = 'auto';
    this.deltas = el('select', { id: 'mission-deltas', title: 'What is downloaded on entering a cell' });
    const deltaText: Record<StreamDeltas, string> = {
      exact: 'deltas: exact (what the cell left lacks)',
      upgrade: 'deltas: upgrade (a finer level held is kept)',
      cached: 'deltas: cached (keep all, fetch what is missing)',
      planned: 'deltas: planned (cached, each item once at its finest on the path)',
    };
    for (const d of STREAM_DELTAS) this.deltas.append(el('option', { value: d, text: deltaText[d] }));
    this.deltas.value = 'exact';
    this.lookahead = el('input', { id: 'mission-lookahead', type: 'number', min: 0, max: 3600, step: 0.5, value: 0, size: 4, disabled: true, title: 'with cached or planned deltas: each download also covers the cells entered within this many seconds' });
    this.refill = el('input', { id: 'mission-refill', type: 'number', min: 0, max: 3600, step: 0.5, value: '', size: 4, disabled: true, placeholder: 'each cell', title: 'with a lookahead: download only when what is held covers less than this many seconds ahead, then fill it to the lookahead (empty: a download on every cell entered)' });
    this.deltas.addEventListener('change', () => {
      this.lookahead.disabled = this.deltas.value !== 'cached' && this.deltas.value !== 'planned';
      this.refill.disabled = this.lookahead.disabled;
    });
    this.flyNote = el('p', { id: 'mission-fly-note', class: 'muted small', hidden: true });
    this.planButton = el('button', { id: 'mission-plan', type: 'button', text: 'Plan stream' });
    this.planButton.addEventListener('click', () => {
      const v = Number(this.speed.value);
      if (!(v > 0)) {
        this.setError('The speed must be a positive number of m/s.');
        return;
      }
      const ahead = this.deltas.value === 'cached' || this.deltas.value === 'planned' ? Number(this.lookahead.value) : 0;
      if (!(ahead >= 0 && ahead <= 3600)) {
        this.setError('The lookahead must be 0 to 3600 s.');
        return;
      }
      const refill = ahead > 0 && this.refill.value.trim() !== '' ? Number(this.refill.value) : null;
      if (refill !== null && !(refill >= 0 && refill <= ahead)) {
        this.setError('The refill mark must be 0 s to the lookahead.');
        return;
      }
      if (isStreamLod(this.lod.value) && isStreamDeltas(this.deltas.value)) handlers.onPlan(v, this.lod.value, this.deltas.value, ahead, refill);
    });
    this.error = el('p', { id: 'mission-error', class: 'error small', hidden: true });
    this.totals = el('dl', { id: 'mission-totals', class: 'info', hidden: true });
    this.scale = el('select', { id: 'mission-timescale', title: 'How much faster than real time the fly-through runs' });
    for (const s of TIME_SCALES) this.scale.append(el('option', { value: s, text: `${s}× real time` }));
    this.scale.value = String(initial.timeScale);
    this.scale.addEventListener('change', () => handlers.onTimeScale(Number(this.scale.value)));
    const follow = el('input', { id: 'mission-follow', type: 'checkbox', checked: initial.follow });
    follow.addEventListener('change', () => handlers.onFollow(follow.checked));
    const only = el('input', { id: 'mission-streamed-only', type: 'checkbox', checked: initial.streamedOnly });
    only.addEventListener('change', () => handlers.onStreamedOnly(only.checked));
    this.fly = el('button', { id: 'mission-fly', type: 'button', text: 'Fly' });
    this.fly.addEventListener('click', () => handlers.onFly(Number(this.scale.value)));
    this.stop = el('button', { id: 'mission-stop', type: 'button', text: 'End fly-through' });
    this.stop.addEventListener('click', () => handlers.onStop());
    this.live = el('dl', { id: 'mission-live', class: 'info', hidden: true });
    this.flyBox = el(
      'div',
      { class: 'view-controls', hidden: true },
      el('div', { class: 'control-line' }, this.scale, this.fly, this.stop),
      this.flyNote,
      el('label', { class: 'check' }, follow, ' camera follows the drone'),
      el('label', { class: 'check' }, only, ' show only the streamed content'),
      this.live,
    );
    this.root = el(
      'section',
      { id: 'mission-panel', class: 'panel', hidden: true },
      el('h2', { text: 'Mission' }),
      this.status,
      el(
        'div',
        { class: 'view-controls' },
        el('label', { class: 'check' }, this.draw, ' draw a path: click the map to add points'),
        el('div', { class: 'control-line' }, altitude),
        el('div', { class: 'control-line' }, el('label', { text: 'height ' }), height, ' m'),
        preset,
        el('div', { class: 'control-line' }, this.undo, this.clear),
        this.pointsInfo,
        el('div', { class: 'control-line' }, el('label', { text: 'speed ' }), this.speed, ' m/s'),
        this.lod,
        this.deltas,
        el('div', { class: 'control-line' }, el('label', { text: 'lookahead ' }), this.lookahead, ' s'),
        el('div', { class: 'control-line' }, el('label', { text: 'refill below ' }), this.refill, ' s'),
        this.planButton,
      ),
      this.error,
      this.totals,
      this.chart.root,
      this.flyBox,
    );
  }

  /** Show or hide the whole panel, with a status line. */
  setAvailable(available: boolean, status: string): void {
    this.root.hidden = !available && status === '';
    this.root.dataset.available = String(available);
    this.status.textContent = status;
  }

  setError(message: string | null): void {
    this.error.hidden = message === null;
    this.error.textContent = message ?? '';
  }

  render(v: MissionView): void {
    this.draw.checked = v.drawing;
    this.root.dataset.drawing = String(v.drawing);
    this.pointsInfo.textContent =
      v.clicks === 0
        ? 'No points yet.'
        : `${v.clicks} point${v.clicks === 1 ? '' : 's'} clicked · path of ${v.pathPoints} vertices, ${formatMetres(v.pathLengthM)}`;
    this.pointsInfo.dataset.clicks = String(v.clicks);
    this.undo.disabled = v.clicks === 0 || v.flight?.state === 'flying';
    this.clear.disabled = v.clicks === 0 || v.flight?.state === 'flying';
    this.planButton.disabled = v.pathPoints < 2 || v.planning || v.flight?.state === 'flying';
    this.planButton.textContent = v.planning ? 'Planning…' : 'Plan stream';
    this.setError(v.error);
    this.root.dataset.planned = String(v.plan !== null);
    if (v.plan !== this.shownPlan) {
      this.shownPlan = v.plan;
      this.renderTotals(v.plan);
      this.chart.setPlan(v.plan);
    }
    this.flyBox.hidden = v.plan === null;
    const reason = v.plan ? unflyableReason(v.plan) : null;
    this.flyNote.hidden = reason === null;
    this.flyNote.textContent = reason ? `Cannot fly: ${reason}.` : '';
    this.fly.disabled = v.plan === null || reason !== null || v.flight?.state === 'flying';
    this.stop.disabled = v.flight === null;
    this.stop.textContent = v.flight?.state === 'flying' ? 'Stop' : 'End fly-through';
    this.renderLive(v.flight);
  }

  private renderTotals(plan: StreamPlan | null): void {
    this.totals.hidden = plan === null;
    if (!plan) {
      replaceChildren(this.totals);
      return;
    }
    const t = planTotals(plan);
    replaceChildren(
      this.totals,
      row('cells', 'Cells crossed', `${formatCount(t.cells)} (${formatCount(t.transitions)} transitions)`, t.cells),
      row('transitions', 'Transitions', formatCount(t.transitions), t.transitions),
      row('initial_bytes', 'Initial download', `${formatSiBytes(t.initialBytes)} (${formatCount(t.initialBytes)} B)`, t.initialBytes),
      row('total_bytes', 'Total', `${formatSiBytes(t.totalBytes)} (${formatCount(t.totalBytes)} B)`, t.totalBytes),
      row('duration_s', 'Duration', `${t.durationS.toFixed(2)} s at ${plan.speed_mps} m/s`, t.durationS),
      row('mean_kBps', 'Mean bandwidth', `${t.meanKBps.toFixed(2)} kB/s`, t.meanKBps),
      row('length_m', 'Path length', formatMetres(t.lengthM), t.lengthM),
      row('outside_m', 'Outside every cell', formatMetres(t.outsideM), t.outsideM),
      row('lod', 'LOD strategy', plan.lod, plan.lod),
      row('deltas', 'Deltas', plan.deltas ?? 'exact', plan.deltas ?? 'exact'),
      row('lookahead_s', 'Lookahead', `${plan.lookahead_s ?? 0} s`, plan.lookahead_s ?? 0),
      row('refill_s', 'Refill below', plan.refill_s == null ? 'every cell' : `${plan.refill_s} s`, plan.refill_s ?? ''),
    );
  }

  private renderLive(f: FlightView | null): void {
    this.live.hidden = f === null;
    this.root.dataset.flight = f?.state ?? 'none';
    if (!f) {
      replaceChildren(this.live);
      return;
    }
    const coding = f.encodings.length ? f.encodings.join(', ') : '–';
    replaceChildren(
      this.live,
      row('state', 'Fly-through', f.error ? `${f.state}: ${f.error}` : f.state, f.state),
      row('t_s', 'Flight time', `${f.tS.toFixed(2)} / ${f.durationS.toFixed(2)} s`, f.tS),
      row('cell', 'Current cell', f.cell === null ? '–' : String(f.cell), f.cell ?? ''),
      row('glb_requests', 'GLBs downloaded', `${formatCount(f.glbRequests)} of ${formatCount(f.glbsPlanned)}`, f.glbRequests),
      row('bytes_received', 'Bytes received', `${formatSiBytes(f.bytesReceived)} (${formatCount(f.bytesReceived)} B, ${coding})`, f.bytesReceived),
      row('bytes_planned', 'Planned (gzip)', `${formatSiBytes(f.bytesPlanned)} (${formatCount(f.bytesPlanned)} B)`, f.bytesPlanned),
      row('held_features', 'Features held', formatCount(f.heldFeatures), f.heldFeatures),
      row('streamed_meshes', 'Meshes drawn', formatCount(f.streamedMeshes), f.streamedMeshes),
    );
  }
}
