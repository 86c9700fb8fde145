/**
 * Wire types of the navtiles HTTP API (snake_case, exactly as sent by the server).
 * Lengths are metres, times seconds, sizes bytes. Every wire type lives in this file.
 */

export type Vec3 = [number, number, number];

export interface Bounds {
  min: Vec3;
  max: Vec3;
}

export interface ErrorInfo {
  code: string;
  message: string;
  details?: unknown;
}

export interface ErrorBody {
  error: ErrorInfo;
}

export interface Health {
  status: 'ok';
  version: string;
}

export type Role = 'admin' | 'operator' | 'ingest';

export interface Identity {
  key_id: string;
  role: Role;
  sensor_ids: string[];
}

export type JobState = 'queued' | 'running' | 'succeeded' | 'failed';
export type JobKind = 'build_map';

export interface JobPublic {
  id: string;
  map_id: string | null;
  kind: JobKind;
  state: JobState;
  stage: string;
  progress: number;
  error: ErrorInfo | null;
  attempts: number;
  created_at: string;
  started_at: string | null;
  finished_at: string | null;
}

export type MapState = 'processing' | 'ready' | 'failed';
export type Units = 'm' | 'ft' | 'us-ft';

export interface FaceCounts {
  fine: number | null;
  medium: number | null;
  coarse: number | null;
}

export interface MapCreated {
  map_id: string;
  job_id: string;
}

export interface MapPublic {
  id: string;
  name: string;
  state: MapState;
  created_at: string;
  source_format: string;
  source_bytes: number;
  units: Units;
  unit_scale: number;
  origin: Vec3;
  bounds: Bounds;
  points: number;
  dropped_points: number;
  planes: number | null;
  cells: number | null;
  faces: FaceCounts;
  tileset_url: string | null;
  tileset_bytes: number | null;
  job: JobPublic | null;
}

export interface MapsPublic {
  maps: MapPublic[];
}
