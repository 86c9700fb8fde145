import { formatCellBox } from '../core/cells.js';
import { formatCount } from '../core/format.js';
import { LOD_LEVELS, type CellPublic, type LodLevel } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

/** The selected cell and what is known of it so far. */
export interface CellSelectionView {
  cell: CellPublic;
  /** how it was chosen: a box click, a typed id, a located surface point */
  via: 'box' | 'id' | 'locate';
  /** the located point, for `via: "locate"` */
  point: [number, number, number] | null;
  /** features per level from the LOD route, and how many of them are planes; null while loading */
  lod: { levels: Record<LodLevel, number>; planes: Record<LodLevel, number>; features: number } | null;
  /** PVS triangles painted on the fine meshes in view, and those the tiles cannot place */
  painted: { faces: number; unnamedResidualFaces: number; missing: number } | null;
  loading: boolean;
  error: string | null;
}


/** The selected cell's card over the 3D view's upper left corner. */
export class CellPanel {
  readonly root: HTMLElement;
  private readonly title: HTMLElement;
  private readonly body: HTMLElement;
  private readonly status: HTMLElement;

  constructor(onClose: () => void) {
    this.title = el('h3', { id: 'cell-title' });
    const close = el('button', { id: 'cell-close', type: 'button', class: 'close', title: 'Clear the selected cell', text: '×' });
    close.addEventListener('click', onClose);
    this.body = el('dl', { id: 'cell-facts', class: 'info' });
    this.status = el('p', { id: 'cell-status', class: 'muted small', hidden: true });
    this.root = el(
      'section',
      { id: 'cell-panel', class: 'feature-panel cell-panel maps-only', hidden: true },
      el('div', { class: 'feature-head' }, this.title, close),
      this.body,
      this.status,
    );
  }

  render(sel: CellSelectionView | null): void {
    this.root.hidden = sel === null;
    if (!sel) {
      delete this.root.dataset.cellId;
      delete this.root.dataset.ready;
      return;
    }
    const c = sel.cell;
    this.root.dataset.cellId = String(c.id);
    this.root.dataset.ready = String(!sel.loading && sel.error === null && sel.lod !== null);
    this.title.textContent = `Cell ${c.id} · ${c.kind}`;
    const rows: HTMLElement[] = [
      this.row('id', 'Cell', String(c.id), c.id),
      this.row('kind', 'Kind', c.kind),
      this.row('box', 'Box', formatCellBox(c)),
      this.row('neighbors', 'Neighbours', formatCount(c.neighbors.length), c.neighbors.length),
      this.row('pvs_faces', 'PVS faces', formatCount(c.pvs_faces), c.pvs_faces),
    ];
    if (sel.point) rows.push(this.row('located', 'Located at', sel.point.map((v) => v.toFixed(2)).join(', ')));
    if (sel.lod) {
      const l = sel.lod;
      rows.push(this.row('lod_features', 'Features seen', formatCount(l.features), l.features));
      for (const level of LOD_LEVELS) {
        const pieces = l.levels[level] - l.planes[level];
        rows.push(
          this.row(
            `lod_${level}`,
            `at ${level}`,
            `${formatCount(l.levels[level])} (${formatCount(l.planes[level])} planes, ${formatCount(pieces)} pieces)`,
            l.levels[level],
          ),
        );
      }
    }
    if (sel.painted) rows.push(this.row('painted', 'Faces coloured', formatCount(sel.painted.faces), sel.painted.faces));
    replaceChildren(this.body, ...rows);
    let note: string | null = null;
    if (sel.error) note = sel.error;
    else if (sel.loading) note = 'Loading the cell’s PVS and LOD…';
    else if (sel.painted && sel.painted.unnamedResidualFaces > 0) {
      note = `${formatCount(sel.painted.unnamedResidualFaces)} PVS faces lie on non-planar pieces, which the tiles do not tell apart: they stay dimmed.`;
    } else if (sel.painted && sel.painted.missing > 0) {
      note = `${formatCount(sel.painted.missing)} PVS faces are on meshes not in view.`;
    }
    this.status.hidden = note === null;
    this.status.textContent = note ?? '';
    this.status.classList.toggle('error', sel.error !== null);
  }

  private row(key: string, label: string, value: string, raw?: number): HTMLElement {
    return el('div', { class: 'info-row', 'data-key': key, 'data-value': raw }, el('dt', { text: label }), el('dd', { text: value }));
  }
}
