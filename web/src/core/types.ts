// Wire types of the navtiles HTTP API, written by `python -m schemas.generate` from schemas/.
// Do not edit: change the pydantic models and run `make schemas`.
// Lengths are metres, times seconds, sizes bytes.

/** [x, y, z] in metres */
export type Vec3 = [number, number, number];

export type JobKind = "build_map";
export type JobState = "queued" | "running" | "succeeded" | "failed";
export type MapState = "processing" | "ready" | "failed";
export type Role = "admin" | "operator" | "ingest";
export type Units = "m" | "ft" | "us-ft";

export interface Bounds {
  /** [x, y, z] in metres */
  min: Vec3;
  /** [x, y, z] in metres */
  max: Vec3;
}

export interface ErrorBody {
  error: ErrorInfo;
}

export interface ErrorInfo {
  /** stable snake_case error code */
  code: string;
  /** what went wrong and what to do about it */
  message: string;
  details?: unknown;
}

export interface FaceCounts {
  fine: number | null;
  medium: number | null;
  coarse: number | null;
}

export interface Health {
  status: "ok";
  version: string;
}

/** Who a key belongs to: answered by ``GET /api/me``. */
export interface Identity {
  key_id: string;
  role: Role;
  sensor_ids: string[];
}

export interface JobPublic {
  id: string;
  map_id: string | null;
  kind: JobKind;
  state: JobState;
  /** the pipeline stage running or last run, e.g. 'tiles' */
  stage: string;
  progress: number;
  error: ErrorInfo | null;
  /** how many times a worker has claimed this job */
  attempts: number;
  created_at: string;
  started_at: string | null;
  finished_at: string | null;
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
  /** las, laz, ply, pcd, xyz, csv or npy */
  source_format: string;
  source_bytes: number;
  /** units of the uploaded coordinates */
  units: Units;
  /** metres per input unit: local = input * unit_scale - origin */
  unit_scale: number;
  /** [x, y, z] in metres */
  origin: Vec3;
  /** axis-aligned bounds of the points in the map-local frame */
  bounds: Bounds;
  /** points kept from the upload */
  points: number;
  /** points of the upload without a return (NaN in organised clouds) */
  dropped_points: number;
  /** planar features, once extracted */
  planes: number | null;
  /** navigation cells, once decomposed */
  cells: number | null;
  faces: FaceCounts;
  /** the map's 3D Tiles 1.1 tileset, once built */
  tileset_url: string | null;
  tileset_bytes: number | null;
  /** the map's latest job */
  job: JobPublic | null;
}

export interface MapsPublic {
  maps: MapPublic[];
}
