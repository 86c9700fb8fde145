import { boundsSize, formatBytes, formatCount, formatMetres, formatPercent, formatVec3 } from '../core/format.js';
import { formatLonLat, georeferenceOf, globeHref } from '../core/globe.js';
import { LOD_LEVELS_COARSE_FIRST, type LodFaces } from '../core/lod.js';
import { STREAM_LODS, type MapPublic, type StreamLod } from '../core/types.js';
import { choice, el, replaceChildren } from './dom.js';

export type ColorChoice = 'source' | 'height';
export type MeshColorChoice = 'feature' | 'natural';

export interface ViewControlsHandlers {
  onPointSize: (px: number) => void;
  onColorMode: (mode: ColorChoice) => void;
  onShowPoints: (visible: boolean) => void;
  onMeshColorMode: (mode: MeshColorChoice) => void;
  onLodMode: (mode: StreamLod) => void;
  onResetView: () => void;
}

export interface ViewInitial {
  pointSize: number;
  colorMode: ColorChoice;
  pointsVisible: boolean;
  meshColorMode: MeshColorChoice;
  lodMode: StreamLod;
}

export interface ViewStats {
  tilesLoaded: number;
  pointsDrawn: number;
  /** faces of the meshes drawn now, in total and per LOD */
  facesDrawn: number;
  facesByLod: LodFaces;
  loadErrors: string[];
}

function row(label: string, value: string, key: string, raw?: number): HTMLElement {
  return el(
    'div',
    { class: 'info-row', 'data-key': key, 'data-value': raw },
    el('dt', { text: label }),
    el('dd', { text: value }),
  );
}

/** The cells row while the navigation job builds them, else nothing. */
function navRow(map: MapPublic): HTMLElement | null {
  const job = map.job;
  if (!job || job.kind !== 'build_nav' || (job.state !== 'queued' && job.state !== 'running')) return null;
  return row('Cells', `building · ${job.stage || job.state} ${formatPercent(job.progress)}`, 'cells');
}

/** The CRS, the WGS 84 origin and the globe page's link of a georeferenced map, else nothing. */
function geoRows(map: MapPublic): HTMLElement[] {
  const geo = georeferenceOf(map);
  if (!geo) return [];
  const [lon, lat, h] = geo.origin_wgs84;
  const rows = [row('CRS', geo.crs, 'crs'), row('WGS 84', `${formatLonLat(lon, lat)}, ${h.toFixed(2)} m`, 'origin_wgs84')];
  const href = globeHref(map);
  if (href) {
    rows.push(el('div', { class: 'info-row', 'data-key': 'globe' }, el('dt', { text: 'Globe' }),
      el('dd', {}, el('a', { id: 'globe-link', href, target: '_blank', rel: 'noopener', text: 'open in CesiumJS' }))));
  }
  return rows;
}

/** The selected map's facts (size, origin, units, tiles) and the view controls. */
export class MapInfo {
  readonly root: HTMLElement;
  private readonly facts: HTMLElement;
  private readonly stats: HTMLElement;
  private readonly errors: HTMLElement;
  private readonly controls: HTMLElement;
  private readonly title: HTMLElement;
  private readonly lodSelect: HTMLSelectElement;

  constructor(handlers: ViewControlsHandlers, initial: ViewInitial) {
    const initialPointSize = initial.pointSize;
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
    const color = choice<ColorChoice>(
      { id: 'color-mode' },
      [['source', 'colour: from file, else by height'], ['height', 'colour: by height']],
      initial.colorMode,
      (v) => handlers.onColorMode(v),
    );
    const points = el('input', { id: 'show-points', type: 'checkbox', checked: initial.pointsVisible });
    points.addEventListener('change', () => handlers.onShowPoints(points.checked));
    const meshColor = choice<MeshColorChoice>(
      { id: 'mesh-color', title: 'How the planar meshes are coloured' },
      [['feature', 'planes: coloured by feature'], ['natural', 'planes: shaded (own material)']],
      initial.meshColorMode,
      (v) => handlers.onMeshColorMode(v),
    );
    const lod = choice<StreamLod>(
      { id: 'lod-mode', title: 'Level of detail of the meshes' },
      STREAM_LODS.map((l) => [l, l === 'auto' ? 'LOD: auto (by distance)' : `LOD: ${l} everywhere`] as const),
      initial.lodMode,
      (v) => handlers.onLodMode(v),
    );
    this.lodSelect = lod;
    const reset = el('button', { id: 'reset-view', type: 'button', text: 'Reset view' });
    reset.addEventListener('click', handlers.onResetView);
    this.controls = el(
      'div',
      { class: 'view-controls' },
      el('label', { for: 'point-size', text: 'Point size ' }, sizeValue),
      size,
      el('div', { class: 'control-line' }, el('label', { class: 'check' }, points, ' points'), color),
      meshColor,
      lod,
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
      ...geoRows(map),
      row('Source', `${map.source_format.toUpperCase()}, ${formatBytes(map.source_bytes)}`, 'source'),
      row('Tileset', formatBytes(map.tileset_bytes), 'tileset_bytes'),
      map.planes !== null ? row('Planes', formatCount(map.planes), 'planes') : null,
      map.cells !== null ? row('Cells', formatCount(map.cells), 'cells', map.cells) : navRow(map),
      faces.some((f) => f !== null)
        ? row('Faces f/m/c', faces.map((f) => formatCount(f)).join(' / '), 'faces')
        : null,
    );
  }

  /** Lock the LOD switch while something else forces a level (a selected cell forces fine), or unlock it (null). */
  setLodOverride(level: string | null): void {
    this.lodSelect.disabled = level !== null;
    this.lodSelect.title = level === null ? 'Level of detail of the meshes' : `The meshes are drawn at ${level} while a cell is selected`;
    if (level === null) delete this.lodSelect.dataset.override;
    else this.lodSelect.dataset.override = level;
  }

  renderStats(s: ViewStats): void {
    replaceChildren(
      this.stats,
      row('Tiles loaded', formatCount(s.tilesLoaded), 'tiles_loaded'),
      row('Points drawn', formatCount(s.pointsDrawn), 'points_drawn', s.pointsDrawn),
      row('Faces drawn', formatCount(s.facesDrawn), 'faces_drawn', s.facesDrawn),
      row(
        'per LOD',
        LOD_LEVELS_COARSE_FIRST.filter((l) => s.facesByLod[l] > 0)
          .reverse()
          .map((l) => `${l} ${formatCount(s.facesByLod[l])}`)
          .join(' · ') || '–',
        'faces_by_lod',
      ),
    );
    this.errors.hidden = s.loadErrors.length === 0;
    this.errors.textContent = s.loadErrors.slice(-3).join('\n');
  }
}
