import { formatBytes, formatCount } from '../core/format.js';
import { formatReduction, storageRows } from '../core/storage.js';
import type { StorageReport } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

function cell(col: string, text: string, raw: number | null, title?: string): HTMLElement {
  return el('td', { 'data-col': col, 'data-value': raw ?? undefined, title, text });
}

/** The map's storage report: the cloud's points and bytes against each LOD's vertices, faces and bytes. */
export class StoragePanel {
  readonly root: HTMLElement;
  private readonly table: HTMLTableSectionElement;
  private readonly note: HTMLElement;
  private readonly status: HTMLElement;

  constructor() {
    this.table = el('tbody');
    const head = el(
      'thead',
      {},
      el(
        'tr',
        {},
        el('th', { text: '' }),
        el('th', { text: 'points / vertices' }),
        el('th', { text: 'faces' }),
        el('th', { text: 'size' }),
        el('th', { text: 'gzip' }),
        el('th', { text: 'ratio', title: 'cloud bytes ÷ these bytes' }),
      ),
    );
    this.note = el('p', { id: 'storage-note', class: 'muted small' });
    this.status = el('p', { id: 'storage-status', class: 'muted small', hidden: true });
    this.root = el(
      'section',
      { id: 'storage-panel', class: 'panel', hidden: true },
      el('h2', { text: 'Storage' }),
      el('table', { id: 'storage-table', class: 'storage-table' }, head, this.table),
      this.note,
      this.status,
    );
  }

  /** Show a map's report; `status` explains an absent one (still loading, not measured, failed). */
  render(mapId: string | null, report: StorageReport | null, status: string | null): void {
    this.root.hidden = mapId === null;
    if (mapId === null) return;
    this.root.dataset.mapId = mapId;
    this.status.hidden = status === null;
    this.status.textContent = status ?? '';
    if (!report) {
      replaceChildren(this.table);
      this.note.textContent = '';
      this.root.dataset.ready = 'false';
      return;
    }
    replaceChildren(
      this.table,
      ...storageRows(report).map((r) =>
        el(
          'tr',
          { 'data-row': r.key },
          el('th', { text: r.label, title: r.features === null ? undefined : `${formatCount(r.features)} planar features` }),
          cell('elements', formatCount(r.elements), r.elements, r.elementsLabel),
          cell(
            'faces',
            formatCount(r.faces),
            r.faces,
            r.nonPlanarFaces === null ? undefined : `${formatCount(r.nonPlanarFaces)} of them non-planar`,
          ),
          cell('bytes', formatBytes(r.bytes), r.bytes, `${formatCount(r.bytes)} bytes`),
          cell('gzip_bytes', formatBytes(r.gzipBytes), r.gzipBytes, r.gzipBytes === null ? undefined : `${formatCount(r.gzipBytes)} bytes`),
          cell('reduction', formatReduction(r.reduction), r.reduction),
        ),
      ),
    );
    const l = report.lods;
    const res = report.residual;
    const parts = [
      `Largest Hausdorff distance to the fine surface: medium ${l.medium.max_hausdorff_m.toFixed(2)} m, coarse ${l.coarse.max_hausdorff_m.toFixed(2)} m.`,
      `Faces include the non-planar pieces (fine ${formatCount(l.fine.residual_faces)}, medium ${formatCount(l.medium.residual_faces)}, coarse ${formatCount(l.coarse.residual_faces)}).`,
    ];
    if (res) {
      parts.push(
        `${formatCount(res.pieces)} pieces hold ${formatCount(res.meshed_points)} of the ${formatCount(res.points)} points on no plane (${formatCount(res.dropped_points)} dropped).`,
      );
    }
    this.note.textContent = parts.join(' ');
    this.root.dataset.ready = 'true';
  }
}
