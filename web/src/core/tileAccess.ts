/**
 * Signed tile URLs. When the server signs tile URLs (its map answers' `tileset_url` carries a token:
 * `?md5=...&expires=...`), the viewer asks `POST /api/maps/{id}/tile-token` for its own token and
 * fetches every file under `/tiles/{id}/` with that query instead of its key, from the public tile
 * base the server names (nginx or a CDN), renewing the token before it expires. 3d-tiles-renderer
 * resolves a tileset's relative content URIs against the tileset's URL without its query, so the
 * query is put on every URL by a `preprocessURL` hook ({@link TileAccess.sign}).
 */
import type { TileToken } from './types.js';

/** The names of a token's query arguments. */
const TOKEN_ARGS = ['md5', 'expires'];

/** True when a tile URL carries a token (the server hands out signed URLs). */
export function isSignedUrl(url: string | null | undefined): boolean {
  if (!url) return false;
  const q = url.indexOf('?');
  if (q < 0) return false;
  return url
    .slice(q + 1)
    .split('&')
    .some((part) => {
      const [name, value] = part.split('=', 2);
      return name.toLowerCase() === 'md5' && !!value && value !== '0';
    });
}

/** A URL without a token's arguments (the same file whatever token it was handed out with). */
export function unsignedUrl(url: string): string {
  const q = url.indexOf('?');
  if (q < 0) return url;
  const rest = url
    .slice(q + 1)
    .split('&')
    .filter((part) => part !== '' && !TOKEN_ARGS.includes(part.split('=', 1)[0].toLowerCase()));
  return rest.length ? `${url.slice(0, q)}?${rest.join('&')}` : url.slice(0, q);
}

/** The path prefix one map's token covers. */
export function tilePrefix(mapId: string): string {
  return `/tiles/${encodeURIComponent(mapId)}/`;
}

/** The path of a URL (absolute, or a path with an optional query). */
function pathOf(url: string): string {
  const m = /^[a-z][a-z0-9+.-]*:\/\/[^/?#]*([^?#]*)/i.exec(url);
  const path = m ? m[1] : url.split(/[?#]/, 1)[0];
  return path || '/';
}

/** `url` with `query` in place of any token it had, when its path is under the map's prefix; else `url`. */
export function withTileQuery(url: string, mapId: string, query: string): string {
  if (!pathOf(url).startsWith(tilePrefix(mapId))) return url;
  const hash = url.indexOf('#');
  const body = hash < 0 ? url : url.slice(0, hash);
  const base = unsignedUrl(body);
  return `${base}${base.includes('?') ? '&' : '?'}${query}${hash < 0 ? '' : url.slice(hash)}`;
}

/** What TileAccess asks the API. */
export interface TokenSource {
  tileToken(mapId: string): Promise<TileToken>;
}

/** Renew when less than this share of a token's lifetime is left (and never later than a minute before). */
const RENEW_SHARE = 0.2;
const RENEW_MIN_MS = 60_000;

/** One map's token: the URLs to fetch its tiles at, renewed before it expires. */
export class TileAccess {
  readonly mapId: string;
  private readonly api: TokenSource;
  private readonly now: () => number;
  private token: TileToken | null = null;
  private issuedMs = 0;
  private timer: ReturnType<typeof setTimeout> | null = null;
  private stopped = false;
  /** Called with a message when renewing fails (the current token is kept until it expires). */
  onError: (message: string) => void = () => {};

  constructor(api: TokenSource, mapId: string, now: () => number = () => Date.now()) {
    this.api = api;
    this.mapId = mapId;
    this.now = now;
  }

  /** The current token (after {@link refresh}). */
  get current(): TileToken | null {
    return this.token;
  }

  /** The map's tileset with the current token. */
  get tilesetUrl(): string {
    if (!this.token) throw new Error('TileAccess: no token yet (call refresh first)');
    return this.token.tileset_url;
  }

  /** True when `path` (a server path or URL) is one of this map's tiles. */
  covers(path: string): boolean {
    return pathOf(path).startsWith(tilePrefix(this.mapId));
  }

  /** The URL to fetch a tile path (`/tiles/{id}/...`) at: the public tile base and the token. */
  url(path: string): string {
    if (!this.token) throw new Error('TileAccess: no token yet (call refresh first)');
    const absolute = /^[a-z][a-z0-9+.-]*:\/\//i.test(path) ? path : `${this.token.base_url}${path}`;
    return withTileQuery(absolute, this.mapId, this.token.query);
  }

  /** A URL as 3d-tiles-renderer resolved it, with the current token when it is one of this map's tiles. */
  sign(url: string): string {
    return this.token ? withTileQuery(url, this.mapId, this.token.query) : url;
  }

  /** When the token should be renewed (ms since the epoch). */
  renewAt(): number {
    if (!this.token) return this.now();
    const expiresMs = this.token.expires * 1000;
    const lifetime = Math.max(0, expiresMs - this.issuedMs);
    return expiresMs - Math.max(RENEW_MIN_MS, lifetime * RENEW_SHARE);
  }

  /** Ask the API for a token now. */
  async refresh(): Promise<TileToken> {
    const token = await this.api.tileToken(this.mapId);
    this.token = token;
    this.issuedMs = this.now();
    return token;
  }

  /** Renew the token on a timer until {@link stop}. */
  start(): void {
    this.stopped = false;
    this.schedule();
  }

  stop(): void {
    this.stopped = true;
    if (this.timer !== null) clearTimeout(this.timer);
    this.timer = null;
  }

  private schedule(): void {
    if (this.stopped) return;
    if (this.timer !== null) clearTimeout(this.timer);
    const wait = Math.max(1000, this.renewAt() - this.now());
    this.timer = setTimeout(() => {
      this.timer = null;
      this.refresh().then(
        () => this.schedule(),
        (err: unknown) => {
          this.onError(`Could not renew the tile token: ${err instanceof Error ? err.message : String(err)}`);
          if (!this.stopped) this.timer = setTimeout(() => this.schedule(), 30_000);
        },
      );
    }, Math.min(wait, 2 ** 31 - 1));
  }
}
