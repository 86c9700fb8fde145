import type { Tab } from '../core/state.js';
import { el } from './dom.js';

/** The side panel's tabs: "Maps" and "Ops". */
export class Tabs {
  readonly root: HTMLElement;
  private readonly buttons: Record<Tab, HTMLButtonElement>;

  constructor(onSelect: (tab: Tab) => void) {
    const make = (tab: Tab, text: string) => {
      const b = el('button', { type: 'button', id: `tab-${tab}`, class: 'tab', role: 'tab', 'data-tab': tab, text });
      b.addEventListener('click', () => onSelect(tab));
      return b;
    };
    this.buttons = { maps: make('maps', 'Maps'), ops: make('ops', 'Ops') };
    this.root = el('nav', { id: 'side-tabs', class: 'tabs', role: 'tablist' }, this.buttons.maps, this.buttons.ops);
  }

  render(tab: Tab, opsAllowed: boolean): void {
    for (const [t, b] of Object.entries(this.buttons) as [Tab, HTMLButtonElement][]) {
      b.setAttribute('aria-selected', String(t === tab));
      b.classList.toggle('active', t === tab);
    }
    this.buttons.ops.hidden = !opsAllowed;
  }
}
