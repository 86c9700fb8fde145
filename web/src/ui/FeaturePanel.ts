import { planeDescriptor } from '../core/planes.js';
import type { LodLevel, PlanePublic } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

/** What was clicked: a plane (with its descriptor once the planes are fetched) or a non-planar piece. */
export type FeatureSelection =
  | { kind: 'plane'; feature: number; lod: LodLevel | null; plane: PlanePublic | null; loading: boolean; error: string | null }
  | { kind: 'residual'; lod: LodLevel | null };

/** The clicked feature's descriptor, over the 3D view's upper left corner. */
export class FeaturePanel {
  readonly root: HTMLElement;
  private readonly title: HTMLElement;
  private readonly body: HTMLElement;
  private readonly status: HTMLElement;

  constructor(onClose: () => void) {
    this.title = el('h3', { id: 'feature-title' });
    const close = el('button', { id: 'feature-close', type: 'button', class: 'close', title: 'Clear the selection', text: '×' });
    close.addEventListener('click', onClose);
    this.body = el('dl', { id: 'feature-descriptor', class: 'info' });
    this.status = el('p', { id: 'feature-status', class: 'muted small', hidden: true });
    this.root = el(
      'section',
      { id: 'feature-panel', class: 'feature-panel maps-only', hidden: true },
      el('div', { class: 'feature-head' }, this.title, close),
      this.body,
      this.status,
    );
  }

  render(sel: FeatureSelection | null): void {
    this.root.hidden = sel === null;
    if (!sel) {
      delete this.root.dataset.feature;
      return;
    }
    if (sel.kind === 'residual') {
      this.root.dataset.feature = '-1';
      this.title.textContent = 'Non-planar piece';
      replaceChildren(
        this.body,
        this.row('lod', 'LOD', sel.lod ?? '–'),
        this.row('what', 'What', 'convex body of points on no plane (trees, vehicles, clutter)'),
      );
      this.setStatus(null);
      return;
    }
    this.root.dataset.feature = String(sel.feature);
    this.title.textContent = `Plane ${sel.feature}`;
    if (sel.plane) {
      replaceChildren(this.body, ...planeDescriptor(sel.plane, sel.lod).map((r) => this.row(r.key, r.label, r.value)));
      this.setStatus(null);
    } else {
      replaceChildren(this.body, this.row('id', 'Plane', String(sel.feature)), this.row('lod', 'LOD', sel.lod ?? '–'));
      this.setStatus(sel.loading ? 'Loading the plane descriptors…' : (sel.error ?? `The map lists no plane ${sel.feature}.`));
    }
  }

  private row(key: string, label: string, value: string): HTMLElement {
    return el('div', { class: 'info-row', 'data-key': key }, el('dt', { text: label }), el('dd', { text: value }));
  }

  private setStatus(text: string | null): void {
    this.status.hidden = text === null;
    this.status.textContent = text ?? '';
  }
}
