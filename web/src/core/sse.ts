/**
 * An incremental parser of `text/event-stream` (the WHATWG "server-sent events" format), for
 * reading a stream with fetch + ReadableStream: browsers' EventSource cannot send an
 * Authorization header.
 */

/** One dispatched message: `id` is the last event id in force when it was dispatched. */
export interface SseMessage {
  kind: 'message';
  event: string;
  data: string;
  id: string | null;
}

/** A comment line (`: text`), without the colon and one leading space. */
export interface SseComment {
  kind: 'comment';
  text: string;
}

/** A `retry: ms` field: the reconnection time the server asks for. */
export interface SseRetry {
  kind: 'retry';
  ms: number;
}

export type SseItem = SseMessage | SseComment | SseRetry;

/**
 * Feed decoded text with `push` in chunks of any size; it returns what each chunk completed.
 * Lines end with CRLF, LF or CR (also when a CRLF is split between chunks); a blank line dispatches
 * the message; a message without `data` is not dispatched; an incomplete message at the end of the
 * stream is dropped, as the standard says.
 */
export class SseParser {
  private buffer = '';
  private data: string[] = [];
  private hasData = false;
  private eventType = '';
  private lastEventId: string | null;
  private skipLf = false;
  private started = false;

  /** @param lastEventId the id in force before the first message (a resumed stream's Last-Event-ID). */
  constructor(lastEventId: string | null = null) {
    this.lastEventId = lastEventId;
  }

  /** The last event id seen so far (it persists across messages). */
  get lastId(): string | null {
    return this.lastEventId;
  }

  push(chunk: string): SseItem[] {
    let text = chunk;
    if (!this.started && text.length > 0) {
      this.started = true;
      if (text.charCodeAt(0) === 0xfeff) text = text.slice(1);
    }
    if (this.skipLf && text.startsWith('\n')) text = text.slice(1);
    this.skipLf = false;
    this.buffer += text;
    const out: SseItem[] = [];
    let start = 0;
    for (let i = 0; i < this.buffer.length; i += 1) {
      const c = this.buffer.charCodeAt(i);
      if (c !== 10 && c !== 13) continue;
      this.line(this.buffer.slice(start, i), out);
      if (c === 13) {
        if (i + 1 < this.buffer.length) {
          if (this.buffer.charCodeAt(i + 1) === 10) i += 1;
        } else {
          this.skipLf = true;
        }
      }
      start = i + 1;
    }
    this.buffer = this.buffer.slice(start);
    return out;
  }

  private line(line: string, out: SseItem[]): void {
    if (line.length === 0) {
      this.dispatch(out);
      return;
    }
    if (line.startsWith(':')) {
      out.push({ kind: 'comment', text: line.slice(line.startsWith(': ') ? 2 : 1) });
      return;
    }
    const colon = line.indexOf(':');
    const field = colon < 0 ? line : line.slice(0, colon);
    let value = colon < 0 ? '' : line.slice(colon + 1);
    if (value.startsWith(' ')) value = value.slice(1);
    switch (field) {
      case 'data':
        this.data.push(value);
        this.hasData = true;
        break;
      case 'event':
        this.eventType = value;
        break;
      case 'id':
        if (!value.includes('\0')) this.lastEventId = value;
        break;
      case 'retry':
        if (/^\d+$/.test(value)) out.push({ kind: 'retry', ms: Number(value) });
        break;
      default:
        break;
    }
  }

  private dispatch(out: SseItem[]): void {
    if (this.hasData) {
      out.push({ kind: 'message', event: this.eventType || 'message', data: this.data.join('\n'), id: this.lastEventId });
    }
    this.data = [];
    this.hasData = false;
    this.eventType = '';
  }
}
