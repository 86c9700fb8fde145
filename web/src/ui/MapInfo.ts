import { boundsSize, formatBytes, formatCount, formatMetres, formatVec3 } from '../core/format.js';
import type { MapPublic } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

export type ColorChoice = 'source' | 'height';

export interface ViewControlsHandlers {
  onPointSize: (px: number) => void;
  onColorMode: (mode: ColorChoice) => void;
  onResetView: () => void;
}

export interface ViewStats {
  tilesLoaded: number;
  pointsDrawn: number;
  loadErrors: string[];
}

function row(label: string, value: string, key: string): HTMLElement {
  return el('div', { class: 'info-row', 'data-key': key }, el('dt', { text: label }), el('dd', { text: value }));
}

/** The selected map's facts (size, origin, units, tiles) and the view controls. */
export class MapInfo {
  readonly root: HTMLElement;
  private readonly facts: HTMLElement;
  private readonly stats: HTMLElement;
  private readonly errors: HTMLElement;
  private readonly controls: HTMLElement;
  private readonly title: HTMLElement;

  constructor(handlers: ViewControlsHandlers, initialPointSize: number, initialColor: ColorChoice) {
    this.title = el('h2', { text: 'Map' });
    this.facts = el('dl', { id: 'map-info-facts', class: 'info' });
    this.stats = el('dl', { id: 'view-stats', class: 'info' });
    this.errors = el('p', { id: 'view-errors', class: 'error', hidden: true });

    const size = el('input', { id: 'point-size', type: 'range', min: 1, max: 8, step: 0.5, value: initialPointSize });
    const sizeValue = el('span', { class: 'muted', text: `${initialPointSize} px` });
    size.addEventListener('input', () => {
      sizeValue.textContent = `${size.value} px`;
      handlers.onPointSize(Number(size.value));
    });
    const color = el(
      'select',
      { id: 'color-mode' },
      el('option', { value: 'source', text: 'colour: from file, else by height' }),
      el('option', { value: 'height', text: 'colour: by height' }),
    );
    color.value = initialColor;
    color.addEventListener('change', () => handlers.onColorMode(color.value as ColorChoice));
    const reset = el('button', { id: 'reset-view', type: 'button', text: 'Reset view' });
    reset.addEventListener('click', handlers.onResetView);
    this.controls = el(
      'div',
      { class: 'view-controls' },
      el('label', { for: 'point-size', text: 'Point size ' }, sizeValue),
      size,
      color,
      reset,
    );

    this.root = el('section', { id: 'map-info', class: 'panel', hidden: true }, this.title, this.facts, this.controls, this.stats, this.errors);
  }

  render(map: MapPublic | null): void {
    this.root.hidden = map === null;
    if (!map) return;
    this.root.dataset.mapId = map.id;
    this.title.textContent = map.name;
    const [sx, sy, sz] = boundsSize(map.bounds);
    const unitNote = map.unit_scale === 1 ? map.units : `${map.units} (× ${map.unit_scale.toPrecision(7)} m)`;
    const faces = [map.faces.fine, map.faces.medium, map.faces.coarse];
    replaceChildren(
      this.facts,
      row('Points', formatCount(map.points), 'points'),
      map.dropped_points > 0 ? row('Dropped', formatCount(map.dropped_points), 'dropped_points') : null,
      row('Size', `${formatMetres(sx)} × ${formatMetres(sy)} × ${formatMetres(sz)}`, 'size'),
      row('Origin', formatVec3(map.origin), 'origin'),
      row('Units', unitNote, 'units'),
      row('Source', `${map.source_format.toUpperCase()}, ${formatBytes(map.source_bytes)}`, 'source'),
      row('Tileset', formatBytes(map.tileset_bytes), 'tileset_bytes'),
      map.planes !== null ? row('Planes', formatCount(map.planes), 'planes') : null,
      map.cells !== null ? row('Cells', formatCount(map.cells), 'cells') : null,
      faces.some((f) => f !== null)
        ? row('Faces f/m/c', faces.map((f) => formatCount(f)).join(' / '), 'faces')
        : null,
    );
  }

  renderStats(s: ViewStats): void {
    replaceChildren(
      this.stats,
      row('Tiles loaded', formatCount(s.tilesLoaded), 'tiles_loaded'),
      row('Points drawn', formatCount(s.pointsDrawn), 'points_drawn'),
    );
    this.errors.hidden = s.loadErrors.length === 0;
    this.errors.textContent = s.loadErrors.slice(-3).join('\n');
  }
}
