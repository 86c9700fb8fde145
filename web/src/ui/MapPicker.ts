import { isViewable } from '../core/state.js';
import type { MapPublic } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

/** A compact map selector for the ops tab: which ready map the sensors and events are drawn over. */
export class MapPicker {
  readonly root: HTMLElement;
  private readonly select: HTMLSelectElement;
  private key = '';

  constructor(onSelect: (mapId: string) => void) {
    this.select = el('select', { id: 'ops-map' });
    this.select.addEventListener('change', () => {
      if (this.select.value) onSelect(this.select.value);
    });
    this.root = el('section', { id: 'ops-map-panel', class: 'panel ops-only' }, el('h2', {}, el('label', { for: 'ops-map', text: 'Map' })), this.select);
  }

  render(maps: readonly MapPublic[], selectedId: string | null): void {
    const ready = maps.filter((m) => isViewable(m));
    const key = ready.map((m) => `${m.id}:${m.name}`).join('|');
    if (key !== this.key) {
      this.key = key;
      replaceChildren(
        this.select,
        ready.length === 0 ? el('option', { value: '', text: 'no ready map' }) : null,
        ...ready.map((m) => el('option', { value: m.id, text: m.name })),
      );
    }
    this.select.value = selectedId && ready.some((m) => m.id === selectedId) ? selectedId : '';
  }
}
