import { ApiError } from '../core/ApiError.js';
import type { UploadRequest } from '../core/ApiClient.js';
import { formatPercent } from '../core/format.js';
import type { MapCreated, MapPublic, Units } from '../core/types.js';
import { el } from './dom.js';

export type UploadFn = (req: UploadRequest, onProgress: (fraction: number) => void) => Promise<MapCreated>;

const ACCEPT = '.las,.laz,.ply,.pcd,.xyz,.csv,.txt,.npy';

/** Form to upload a point cloud; shows the server's refusal, or the new map's build progress. */
export class UploadForm {
  readonly root: HTMLElement;
  private readonly file: HTMLInputElement;
  private readonly name: HTMLInputElement;
  private readonly units: HTMLSelectElement;
  private readonly submit: HTMLButtonElement;
  private readonly status: HTMLElement;
  private createdMapId: string | null = null;
  private createdName = '';

  constructor(upload: UploadFn, onCreated: (created: MapCreated) => void) {
    this.file = el('input', { id: 'upload-file', type: 'file', name: 'file', accept: ACCEPT, required: true });
    this.name = el('input', { id: 'upload-name', type: 'text', name: 'name', placeholder: 'Map name', required: true, maxlength: 200 });
    this.units = el(
      'select',
      { id: 'upload-units', name: 'units' },
      el('option', { value: '', text: 'units: from file / metres' }),
      el('option', { value: 'm', text: 'metres (m)' }),
      el('option', { value: 'ft', text: 'international feet (ft)' }),
      el('option', { value: 'us-ft', text: 'US survey feet (us-ft)' }),
    );
    this.submit = el('button', { id: 'upload-submit', type: 'submit', text: 'Upload' });
    this.status = el('p', { id: 'upload-status', class: 'status', role: 'status', hidden: true });

    this.file.addEventListener('change', () => {
      const f = this.file.files?.[0];
      if (f && this.name.value.trim() === '') this.name.value = f.name.replace(/\.[^.]+$/, '');
    });

    const form = el(
      'form',
      { id: 'upload-form' },
      el('h2', { text: 'Upload a point cloud' }),
      el('p', { class: 'muted small', text: 'LAS, LAZ, PLY, PCD, XYZ/CSV or NPY.' }),
      this.file,
      this.name,
      this.units,
      this.submit,
      this.status,
    );
    form.addEventListener('submit', (ev) => {
      ev.preventDefault();
      void this.send(upload, onCreated);
    });
    this.root = el('section', { id: 'upload-panel', class: 'panel' }, form);
  }

  /** Follow the build of the map the last upload created. */
  render(maps: readonly MapPublic[]): void {
    if (this.createdMapId === null) return;
    const m = maps.find((x) => x.id === this.createdMapId);
    if (!m) return;
    const job = m.job;
    if (m.state === 'ready') {
      this.setStatus('ok', `“${m.name}” is ready.`);
    } else if (m.state === 'failed' || job?.state === 'failed') {
      this.setStatus('error', `“${m.name}” failed: ${job?.error?.message ?? 'the build did not finish'}`);
    } else if (job) {
      this.setStatus('progress', `Building “${m.name}”: ${job.state}${job.stage ? ` · ${job.stage}` : ''} · ${formatPercent(job.progress)}`);
    }
  }

  private async send(upload: UploadFn, onCreated: (created: MapCreated) => void): Promise<void> {
    const f = this.file.files?.[0];
    const name = this.name.value.trim();
    if (!f) {
      this.setStatus('error', 'Choose a file to upload.');
      return;
    }
    if (name.length === 0) {
      this.setStatus('error', 'Give the map a name.');
      return;
    }
    const units = this.units.value === '' ? undefined : (this.units.value as Units);
    this.submit.disabled = true;
    this.setStatus('progress', `Uploading ${f.name}…`);
    try {
      const created = await upload({ file: f, fileName: f.name, name, units }, (fr) =>
        this.setStatus('progress', `Uploading ${f.name}: ${formatPercent(fr)}`),
      );
      this.createdMapId = created.map_id;
      this.createdName = name;
      this.setStatus('progress', `Uploaded; building “${this.createdName}”…`);
      this.file.value = '';
      this.name.value = '';
      onCreated(created);
    } catch (err) {
      const msg = err instanceof ApiError ? err.describe() : err instanceof Error ? err.message : String(err);
      const code = err instanceof ApiError ? err.code : 'error';
      this.status.dataset.code = code;
      this.setStatus('error', msg);
    } finally {
      this.submit.disabled = false;
    }
  }

  private setStatus(kind: 'ok' | 'error' | 'progress', message: string): void {
    this.status.hidden = false;
    this.status.dataset.status = kind;
    if (kind !== 'error') delete this.status.dataset.code;
    this.status.className = `status status-${kind}`;
    this.status.textContent = message;
  }
}
