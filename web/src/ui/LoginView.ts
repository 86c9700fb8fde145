import { el } from './dom.js';

/** The login overlay: asks for an API key and shows why the last one was refused. */
export class LoginView {
  readonly root: HTMLElement;
  private readonly input: HTMLInputElement;
  private readonly error: HTMLElement;
  private readonly button: HTMLButtonElement;

  constructor(onSubmit: (key: string) => void) {
    this.input = el('input', {
      id: 'login-key',
      type: 'password',
      name: 'key',
      autocomplete: 'off',
      placeholder: 'API key',
      required: true,
    });
    this.error = el('p', { id: 'login-error', class: 'error', role: 'alert', hidden: true });
    this.button = el('button', { type: 'submit', id: 'login-submit', text: 'Log in' });
    const form = el(
      'form',
      { id: 'login-form', class: 'login-card' },
      el('h1', { text: 'navtiles' }),
      el('p', {
        class: 'muted',
        text: 'Enter an API key (the server prints a login link with one when it starts).',
      }),
      el('label', { for: 'login-key', text: 'API key' }),
      this.input,
      this.button,
      this.error,
    );
    form.addEventListener('submit', (ev) => {
      ev.preventDefault();
      const key = this.input.value.trim();
      if (key.length === 0) {
        this.showError('Enter a key.');
        return;
      }
      onSubmit(key);
    });
    this.root = el('div', { id: 'login', class: 'overlay' }, form);
  }

  show(error: string | null): void {
    this.root.hidden = false;
    this.setBusy(false);
    if (error) this.showError(error);
    else this.error.hidden = true;
    this.input.focus();
  }

  hide(): void {
    this.root.hidden = true;
    this.input.value = '';
  }

  setBusy(busy: boolean): void {
    this.button.disabled = busy;
    this.button.textContent = busy ? 'Checking…' : 'Log in';
  }

  private showError(message: string): void {
    this.error.textContent = message;
    this.error.hidden = false;
  }
}
