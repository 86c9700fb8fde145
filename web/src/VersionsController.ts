import type { ApiClient } from './core/ApiClient.js';
import { wgs84ToEcef } from './core/sensorStatus.js';
import type { ChangeFeatureCollection, ChangeReport, MapPublic } from './core/types.js';
import {
  footprintRings,
  legendRows,
  previousVersion,
  residualText,
  ringsFor,
  transformSummary,
  versionNumbers,
  type ChangeView,
  type FootprintRing,
} from './core/versions.js';
import type { ChangesLayer, MapTiles, Viewer } from './three/index.js';
import { el, replaceChildren } from './ui/dom.js';

export interface VersionsHooks {
  requestRender: () => void;
  messageOf: (err: unknown) => string;
  /** draw the map's meshes in neutral grey (true) or in the mesh selector's colours (false) */
  onNeutralMap: (on: boolean) => void;
}

/** What the versions panel shows now, for `window.navtiles.versions()`. */
export interface VersionsSnapshot {
  mapId: string | null;
  /** the map's versions, oldest first */
  versions: number[];
  current: number | null;
  /** the version chosen on the slider and the one it is compared with */
  chosen: number | null;
  from: number | null;
  view: ChangeView;
  loading: boolean;
  error: string | null;
  /** the legend as shown: change → count */
  legend: Record<string, number>;
  cellsChanged: number | null;
  residualM: number | null;
  report: ChangeReport | null;
  footprints: number;
  drawn: { byChange: Record<string, number>; total: number; features: number[] } | null;
  /** the map's meshes are drawn in neutral grey */
  neutralMap: boolean;
}

/**
 * The versions of the map shown (docs/updates.md): a slider between them; the version chosen is
 * compared with the one before it (`GET /api/maps/{id}/changes` and `/changes.geojson`), and its
 * changed features' footprints are drawn over the map in their change's colour, in the before or the
 * after view, with a legend counting every change, the registration's residual and the cells changed.
 * The tiles always show the current version (the only one the tile routes serve).
 */
export class VersionsController {
  readonly side: HTMLElement;
  private readonly api: ApiClient;
  private readonly hooks: VersionsHooks;
  private readonly slider = el('input', { type: 'range', id: 'versions-slider', min: 1, max: 1, step: 1, value: 1 });
  private readonly sliderLabel = el('span', { id: 'versions-chosen' });
  private readonly ticks = el('datalist', { id: 'versions-ticks' });
  private readonly beforeButton = el('button', { type: 'button', id: 'versions-before', text: 'Before' });
  private readonly afterButton = el('button', { type: 'button', id: 'versions-after', text: 'After' });
  private readonly status = el('p', { class: 'muted', id: 'versions-status' });
  private readonly errorLine = el('p', { class: 'error', id: 'versions-error', hidden: true });
  private readonly legend = el('table', { id: 'versions-legend', class: 'compact' });
  private readonly facts = el('table', { id: 'versions-facts', class: 'compact' });
  private readonly note = el('p', { class: 'muted', id: 'versions-note' });
  private readonly neutral = el('input', { type: 'checkbox', id: 'versions-neutral', checked: true });
  private neutralOn = false;

  private map: MapPublic | null = null;
  private versions: number[] = [];
  private chosen: number | null = null;
  private view: ChangeView = 'after';
  private report: ChangeReport | null = null;
  private rings: FootprintRing[] = [];
  private loading = false;
  private error: string | null = null;
  private seq = 0;
  private layer: ChangesLayer | null = null;
  private tiles: MapTiles | null = null;

  constructor(api: ApiClient, hooks: VersionsHooks) {
    this.api = api;
    this.hooks = hooks;
    this.slider.setAttribute('list', 'versions-ticks');
    this.slider.addEventListener('input', () => this.choose(Number(this.slider.value)));
    this.beforeButton.addEventListener('click', () => this.setView('before'));
    this.afterButton.addEventListener('click', () => this.setView('after'));
    this.neutral.addEventListener('change', () => this.syncNeutral());
    this.side = el(
      'section',
      { id: 'versions-panel', class: 'panel', hidden: true },
      el('h2', { text: 'Versions' }),
      el('div', { class: 'control-line' }, el('label', { for: 'versions-slider', text: 'version ' }), this.slider, this.sliderLabel, this.ticks),
      el('div', { class: 'control-line' }, this.beforeButton, this.afterButton),
      el('label', { class: 'check' }, this.neutral, ' map in neutral grey while comparing'),
      this.status,
      this.errorLine,
      this.legend,
      this.facts,
      this.note,
    );
  }

  /** The map shown (null: none). */
  setMap(map: MapPublic | null): void {
    const versions = map ? versionNumbers(map) : [];
    const same = map?.id === this.map?.id && versions.join(',') === this.versions.join(',');
    this.map = map;
    if (same) return this.render();
    this.seq += 1;
    this.versions = versions;
    this.chosen = versions.length > 1 ? (map?.version ?? versions[versions.length - 1]) : null;
    this.report = null;
    this.rings = [];
    this.error = null;
    this.loading = false;
    this.draw();
    this.render();
    if (this.chosen !== null) void this.load();
  }

  attach(three: typeof import('./three/index.js'), viewer: Viewer, tiles: MapTiles): void {
    this.tiles = tiles;
    if (!this.layer) {
      this.layer = new three.ChangesLayer();
      viewer.scene.add(this.layer.group);
    }
    this.draw();
    this.render();
  }

  detach(): void {
    this.layer?.dispose();
    this.layer = null;
    this.tiles = null;
    this.hooks.requestRender();
  }

  snapshot(): VersionsSnapshot {
    const r = this.report;
    return {
      mapId: this.map?.id ?? null,
      versions: [...this.versions],
      current: this.map?.version ?? null,
      chosen: this.chosen,
      from: this.chosen === null ? null : previousVersion(this.versions, this.chosen),
      view: this.view,
      loading: this.loading,
      error: this.error,
      legend: r ? Object.fromEntries(legendRows(r).map((row) => [row.change, row.count])) : {},
      cellsChanged: r ? (r.cells?.changed ?? r.cells_changed.length) : null,
      residualM: r?.registration?.residual_m ?? null,
      report: r,
      footprints: this.rings.length,
      drawn: this.layer?.stats() ?? null,
      neutralMap: this.neutralOn,
    };
  }

  private choose(v: number): void {
    const snapped = this.versions.reduce((best, x) => (Math.abs(x - v) < Math.abs(best - v) ? x : best), this.versions[0]);
    if (snapped === this.chosen) return this.render();
    this.chosen = snapped;
    void this.load();
  }

  private setView(view: ChangeView): void {
    this.view = view;
    this.draw();
    this.render();
  }

  private async load(): Promise<void> {
    const map = this.map;
    const to = this.chosen;
    const from = to === null ? null : previousVersion(this.versions, to);
    const seq = ++this.seq;
    this.report = null;
    this.rings = [];
    this.error = null;
    this.loading = from !== null;
    this.draw();
    this.render();
    if (!map || to === null || from === null) return;
    let report: ChangeReport | null = null;
    let fc: ChangeFeatureCollection | null = null;
    try {
      [report, fc] = await Promise.all([this.api.getChanges(map.id, from, to), this.api.getChangesGeojson(map.id, from, to)]);
    } catch (err) {
      if (seq !== this.seq) return;
      this.error = this.hooks.messageOf(err);
    }
    if (seq !== this.seq) return;
    this.loading = false;
    this.report = report;
    this.rings = fc ? footprintRings(fc, this.lonLatToLocal()) : [];
    this.draw();
    this.render();
  }

  /** WGS 84 → map-local XY through the tileset's root transform (at the origin's height), or null. */
  private lonLatToLocal(): ((lon: number, lat: number) => [number, number] | null) | null {
    const h = this.map?.origin_wgs84?.[2] ?? 0;
    return (lon, lat) => {
      const p = this.tiles?.ecefToLocal(wgs84ToEcef(lat, lon, h)) ?? null;
      return p ? [p[0], p[1]] : null;
    };
  }

  private draw(): void {
    if (!this.layer) return;
    // just above the map's lowest point, drawn over everything
    const z = (this.map?.bounds.min[2] ?? 0) + 0.3;
    this.layer.setFootprints(ringsFor(this.rings, this.view), z);
    this.hooks.requestRender();
  }

  /** Grey map meshes while a comparison is drawn and the box is ticked. */
  private syncNeutral(): void {
    const on = this.neutral.checked && this.report !== null && this.map !== null && this.versions.length > 1;
    if (on === this.neutralOn) return;
    this.neutralOn = on;
    this.hooks.onNeutralMap(on);
  }

  private render(): void {
    const map = this.map;
    this.syncNeutral();
    this.side.hidden = map === null || this.versions.length < 2;
    if (this.side.hidden || !map) return;
    const first = this.versions[0];
    const last = this.versions[this.versions.length - 1];
    this.slider.min = String(first);
    this.slider.max = String(last);
    this.slider.value = String(this.chosen ?? last);
    replaceChildren(this.ticks, ...this.versions.map((v) => el('option', { value: v, label: `v${v}` })));
    const to = this.chosen;
    const from = to === null ? null : previousVersion(this.versions, to);
    this.sliderLabel.textContent = to === null ? '' : ` v${to} of ${this.versions.map((v) => `v${v}`).join(', ')}${to === map.version ? ' (current)' : ''}`;
    this.beforeButton.disabled = from === null;
    this.afterButton.disabled = from === null;
    this.beforeButton.classList.toggle('active', this.view === 'before');
    this.afterButton.classList.toggle('active', this.view === 'after');
    this.status.textContent =
      from === null
        ? `v${to} is the map's first version: nothing to compare it with.`
        : this.loading
          ? `Loading the changes v${from} → v${to}…`
          : this.report
            ? `${this.view === 'before' ? 'Before' : 'After'}: v${from} → v${to}, ${this.layer?.stats().total ?? 0} of ${this.rings.length} changed footprints drawn`
            : '';
    this.errorLine.hidden = this.error === null;
    this.errorLine.textContent = this.error ?? '';
    const r = this.report;
    if (!r) {
      replaceChildren(this.legend);
      replaceChildren(this.facts);
      this.note.textContent = '';
      return;
    }
    const drawn = this.layer?.stats().byChange ?? {};
    replaceChildren(
      this.legend,
      el('tr', {}, ...['change', 'features', 'drawn'].map((h) => el('th', { text: h }))),
      ...legendRows(r).map((row) =>
        el(
          'tr',
          { 'data-change': row.change },
          el('td', {}, el('span', { style: `color: #${row.color.toString(16).padStart(6, '0')}`, text: '■ ' }), row.label),
          el('td', { class: 'count', text: String(row.count) }),
          el('td', { class: 'drawn', text: row.change === 'kept' ? '–' : String(drawn[row.change] ?? 0) }),
        ),
      ),
    );
    const t = transformSummary(r.transform);
    const cells = r.cells;
    replaceChildren(
      this.facts,
      el('tr', {}, el('th', { text: 'registration residual' }), el('td', { id: 'versions-residual', text: residualText(r) })),
      el('tr', {}, el('th', { text: 'registration' }), el('td', { text: `${t.translationM.toFixed(2)} m, ${t.rotationDeg.toFixed(2)}°${r.registration?.planes_matched != null ? ` · ${r.registration.planes_matched} planes matched` : ''}` })),
      el('tr', {}, el('th', { text: 'cells changed' }), el('td', { id: 'versions-cells', text: cells ? `${cells.changed} of ${cells.total}` : String(r.cells_changed.length) })),
      r.free_space
        ? el('tr', {}, el('th', { text: 'free space' }), el('td', { text: `+${r.free_space.gained_m3.toFixed(0)} m³ / −${r.free_space.lost_m3.toFixed(0)} m³` }))
        : null,
    );
    this.note.textContent =
      `The tiles show the current version (v${map.version}) only. ` +
      (this.view === 'before'
        ? `Before: the outlines of the features removed (as in v${from}) and of those moved or reshaped (as in v${to}: the API gives only the removed ones' earlier outline) are drawn over it.`
        : `After: the outlines of the features moved, reshaped and new in v${to} are drawn over it.`) +
      ' Kept features are not drawn; footprints lie at the map\'s lowest height, over everything.';
  }
}
