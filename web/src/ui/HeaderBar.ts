import type { Identity } from '../core/types.js';
import { el, replaceChildren } from './dom.js';

/** Top bar: product name, who is logged in (key id and role) and the logout button. */
export class HeaderBar {
  readonly root: HTMLElement;
  private readonly who: HTMLElement;
  private readonly logout: HTMLButtonElement;

  constructor(onLogout: () => void) {
    this.who = el('span', { id: 'identity', class: 'identity' });
    this.logout = el('button', { id: 'logout', type: 'button', text: 'Log out', hidden: true });
    this.logout.addEventListener('click', onLogout);
    this.root = el('header', { id: 'header' }, el('span', { class: 'brand', text: 'navtiles' }), this.who, this.logout);
  }

  render(identity: Identity | null): void {
    if (!identity) {
      replaceChildren(this.who);
      this.logout.hidden = true;
      return;
    }
    replaceChildren(
      this.who,
      el('span', { class: 'muted', text: `key ${identity.key_id}` }),
      ' ',
      el('span', { id: 'role', class: `role role-${identity.role}`, 'data-role': identity.role, text: identity.role }),
    );
    this.logout.hidden = false;
  }
}
