import type { ErrorInfo } from './types.js';

/** A failed API call: the HTTP status and the server's `{"error": {...}}` body (or a stand-in). */
export class ApiError extends Error {
  readonly status: number;
  readonly code: string;
  readonly details: unknown;

  constructor(status: number, info: ErrorInfo) {
    super(info.message);
    this.name = 'ApiError';
    this.status = status;
    this.code = info.code;
    this.details = info.details ?? null;
  }

  /** True for a missing, wrong or revoked key. */
  get unauthorized(): boolean {
    return this.status === 401;
  }

  /** The message with the per-field validation details the server lists, if any. */
  describe(): string {
    const extra = describeDetails(this.details);
    return extra ? `${this.message} (${extra})` : this.message;
  }
}

/** Turn a validation `details` value (a list of field errors, an object or a string) into one line. */
export function describeDetails(details: unknown): string {
  if (details === null || details === undefined) return '';
  if (typeof details === 'string') return details;
  if (Array.isArray(details)) {
    return details
      .map((d) => {
        if (d && typeof d === 'object') {
          const o = d as Record<string, unknown>;
          const where = Array.isArray(o.loc) ? o.loc.join('.') : (o.field ?? o.loc ?? '');
          const msg = o.msg ?? o.message ?? '';
          return where ? `${String(where)}: ${String(msg)}` : String(msg);
        }
        return String(d);
      })
      .filter((s) => s.length > 0)
      .join('; ');
  }
  if (typeof details === 'object') {
    return Object.entries(details as Record<string, unknown>)
      .map(([k, v]) => `${k}: ${typeof v === 'object' ? JSON.stringify(v) : String(v)}`)
      .join('; ');
  }
  return String(details);
}

/**
 * Build an ApiError from a non-2xx response body. A body that is not the documented error shape
 * (a proxy's HTML page, an empty body) still gives an actionable message naming the status.
 */
export function errorFromBody(status: number, statusText: string, body: unknown): ApiError {
  if (body && typeof body === 'object' && 'error' in body) {
    const info = (body as { error: unknown }).error;
    if (info && typeof info === 'object' && typeof (info as ErrorInfo).message === 'string') {
      const e = info as ErrorInfo;
      return new ApiError(status, {
        code: typeof e.code === 'string' ? e.code : `http_${status}`,
        message: e.message,
        details: e.details,
      });
    }
  }
  const text = typeof body === 'string' && body.trim().length > 0 ? `: ${body.trim().slice(0, 200)}` : '';
  return new ApiError(status, {
    code: `http_${status}`,
    message: `The server answered ${status} ${statusText}${text}`,
    details: null,
  });
}
