/** Where the viewer keeps its API key between visits. */

export interface KeyValueStorage {
  getItem(key: string): string | null;
  setItem(key: string, value: string): void;
  removeItem(key: string): void;
}

export const TOKEN_STORAGE_KEY = 'navtiles.token';

/**
 * Split a `?token=KEY` login link into the key and the same address without it.
 * Other query parameters and the fragment are kept.
 *
 * @returns token null when the address has no (non-empty) token parameter.
 */
export function takeTokenFromUrl(href: string): { token: string | null; cleanedUrl: string } {
  const url = new URL(href);
  const token = url.searchParams.get('token');
  if (token === null) return { token: null, cleanedUrl: href };
  url.searchParams.delete('token');
  const query = url.searchParams.toString();
  const cleanedUrl = `${url.pathname}${query ? `?${query}` : ''}${url.hash}`;
  const trimmed = token.trim();
  return { token: trimmed.length > 0 ? trimmed : null, cleanedUrl };
}

/** The API key in persistent storage (localStorage in the browser). */
export class TokenStore {
  private readonly storage: KeyValueStorage;

  constructor(storage: KeyValueStorage) {
    this.storage = storage;
  }

  get(): string | null {
    const t = this.storage.getItem(TOKEN_STORAGE_KEY);
    return t && t.length > 0 ? t : null;
  }

  set(token: string): void {
    this.storage.setItem(TOKEN_STORAGE_KEY, token);
  }

  clear(): void {
    this.storage.removeItem(TOKEN_STORAGE_KEY);
  }
}
