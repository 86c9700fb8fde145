// Wire types of the navtiles HTTP API, written by `python -m server.schemagen` from schemas/.
// Do not edit: change the pydantic models and run `make schemas`.
// Lengths are metres, times seconds, sizes bytes.

/** [x, y, z] in metres */
export type Vec3 = [number, number, number];

export type CellKind = "ground" | "aerial";
export type Change = "kept" | "moved" | "reshaped" | "removed" | "new";
export type EventOrder = "asc" | "desc";
export type EventSource = "report" | "audio";
export type JobKind = "build_map" | "build_nav" | "analyze_audio" | "update_map";
export type JobState = "queued" | "running" | "succeeded" | "failed";
export type LodLevel = "fine" | "medium" | "coarse";
export type MapState = "processing" | "ready" | "failed";
export type PositionFrame = "map_local" | "wgs84";
export type ReportType = "acoustic_event" | "radiation";
export type Role = "admin" | "operator" | "ingest";
export type RouteObjective = "shortest" | "least_data" | "localizable" | "safest";
export type SensorKind = "acoustic" | "radiation" | "acoustic+radiation";
export type StreamDeltas = "exact" | "upgrade" | "cached" | "planned";
export type StreamLod = "auto" | "fine" | "medium" | "coarse";
export type StreamStrategy = "stream" | "path_union" | "whole_map";
export type TourLinkModel = "open" | "forest" | "open_shannon" | "forest_shannon";
export type TourPlanner = "random" | "greedy" | "data_driven" | "optimized";
export type TransitionKind = "delta" | "upgrade" | "missing" | "cell" | "since" | "held";
export type Units = "m" | "ft" | "us-ft";
export type VehicleKind = "fixed_wing" | "quadrotor";

export const LOD_LEVELS: readonly LodLevel[] = Object.freeze(["fine", "medium", "coarse"]);
export const STREAM_LODS: readonly StreamLod[] = Object.freeze(["auto", "fine", "medium", "coarse"]);
export const BGEIGIE_CPM_PER_USV_H = 334.0;

/** Answer of ``POST /api/sensors/{sensor_id}/audio``: the clip is stored and queued for analysis. */
export interface AudioAccepted {
  job_id: string;
  clip_id: string;
}

export interface Bounds {
  /** [x, y, z] in metres */
  min: Vec3;
  /** [x, y, z] in metres */
  max: Vec3;
}

/** The cell and delta GLBs of a map (``/tiles/{map_id}/cells/...``), as the content stage wrote them. */
export interface CellContentReport {
  /** cell GLBs, one per navigation cell */
  cells: number;
  /** delta GLBs, one per ordered pair of neighbouring cells */
  deltas: number;
  /** distinct files (identical content is stored once) */
  files: number;
  /** the distinct files, uncompressed */
  bytes: number;
  /** the distinct files as served with Content-Encoding: gzip */
  gzip_bytes: number;
  cell_gzip_bytes_mean: number;
  cell_gzip_bytes_max: number;
  delta_gzip_bytes_mean: number;
  delta_gzip_bytes_max: number;
  /** deltas with no mesh: the source cell already holds all the target needs */
  empty_deltas: number;
  /** upgrade GLBs, one per ordered pair of neighbouring cells (absent for content built before they existed) */
  upgrades: number | null;
  upgrade_gzip_bytes_mean: number | null;
  /** upgrades with no mesh: the source cell covers the target */
  empty_upgrades: number | null;
  /** files this build encoded; the others are a base version's, hard-linked (absent for content built before versions) */
  files_encoded: number | null;
  /** gzip bytes of the files this build encoded */
  gzip_bytes_encoded: number | null;
}

export interface CellCounts {
  /** cells of version ``to`` */
  total: number;
  /** cells of ``to`` whose content differs from ``from``'s (new cells included) */
  changed: number;
  /** cells ``to`` has beyond ``from``'s count */
  added: number;
  /** cells ``from`` has beyond ``to``'s count */
  removed: number;
}

export interface CellLocated {
  cell_id: number;
}

export interface CellLod {
  cell_id: number;
  /** the levels of detail, finest first */
  levels: LodLevel[];
  /** l_max at or above thresholds[0] is fine, at or above thresholds[1] medium, else coarse (1/m) */
  thresholds: number[];
  features: VisibleFeature[];
}

/** A navigation cell: an axis-aligned box of free space in the map-local frame. */
export interface CellPublic {
  id: number;
  /** ground: the band just above the ground surface; aerial: above it, up to the ceiling */
  kind: CellKind;
  /** [x, y, z] in metres */
  min: Vec3;
  /** [x, y, z] in metres */
  max: Vec3;
  /** ids of the cells sharing a face of positive area with this one */
  neighbors: number[];
  /** fine triangles potentially visible from anywhere inside the cell */
  pvs_faces: number;
}

/** The fine triangles potentially visible from the cell, each with its L(φ,d) maximum over the cell. */
export interface CellPvs {
  cell_id: number;
  feature: number[];
  face: number[];
  l_max: number[];
}

export interface CellsPublic {
  cells: CellPublic[];
}

export interface ChangeFeature {
  type: "Feature";
  id: number;
  /** the plane's footprint: the XY of its outline (a wall's segment buffered to a thin polygon); for a removed feature its outline in ``from``; null without a plane */
  geometry: FootprintGeometry | null;
  properties: ChangeProperties;
}

/** GeoJSON (RFC 7946) of a change report; ``from``, ``to`` and ``frame`` are foreign members. */
export interface ChangeFeatureCollection {
  type: "FeatureCollection";
  features: ChangeFeature[];
  from: number;
  to: number;
  /** wgs84 for a georeferenced map (RFC 7946's CRS), else map_local metres */
  frame: PositionFrame;
}

export interface ChangeProperties {
  id: number;
  change: Change;
  moved_m: number | null;
}

/** What changed from version ``from`` to version ``to`` (one update's ``update.json``, or several */
export interface ChangeReport {
  /** the earlier version */
  from: number;
  /** the later version */
  to: number;
  /** 4 x 4 rows taking the update's points, in the map-local frame, onto the map (the registration that comes before comparing); over several versions, the last update's */
  transform: number[][];
  registration: Registration | null;
  /** one per feature of from ∪ to, ascending id (kept ones included; a feature both added and removed inside the span is left out) */
  features: FeatureChange[];
  /** cell ids of ``to`` whose content differs from ``from`` */
  cells_changed: number[];
  cells: CellCounts | null;
  totals: ChangeTotals;
  free_space: FreeSpace | null;
  /** what building the version(s) took */
  timings_s: Record<string, number>;
  /** the updates the span is made of, in order (one for adjacent versions) */
  steps: ChangeStep[];
}

/** One update of a span: the registration of its scan. */
export interface ChangeStep {
  from: number;
  to: number;
  /** 4 x 4 rows: the step's scan (map-local) onto the map */
  transform: number[][];
  registration: Registration | null;
}

export interface ChangeTotals {
  kept: number;
  moved: number;
  reshaped: number;
  removed: number;
  new: number;
}

export interface ClipPublic {
  id: string;
  sensor_id: string;
  filename: string;
  media_type: string;
  bytes: number;
  duration_s: number;
  sample_rate: number;
  /** RFC 3339 time of the clip's first sample; events get start_time + onset_s */
  start_time: string;
  created_at: string;
  /** where the clip itself is served */
  audio_url: string;
  /** id of the analysis job */
  job: string | null;
}

export interface CloudStorage {
  points: number;
  /** the prepared cloud: float32 positions (+ RGB bytes) */
  bytes: number;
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

export interface EventFeature {
  type: "Feature";
  id: string;
  geometry: PointGeometry | null;
  properties: EventProperties;
}

/** GeoJSON (RFC 7946) of a page of events; ``next_cursor`` is a foreign member for paging. */
export interface EventFeatureCollection {
  type: "FeatureCollection";
  features: EventFeature[];
  next_cursor: string | null;
}

/** The fields of an event that its JSON and its GeoJSON properties share (all but where it is). */
export interface EventFields {
  id: string;
  /** insertion order on this server: the stream's event id (Last-Event-ID) */
  seq: number;
  sensor_id: string;
  /** when it happened (RFC 3339, UTC) */
  time: string;
  type: ReportType;
  label: string | null;
  confidence: number | null;
  /** radiation counts per minute */
  cpm: number | null;
  /** dose rate in µSv/h: cpm / the sensor's cpm_per_usv_h */
  usv_h: number | null;
  source: EventSource;
  /** start within the audio clip (source audio) */
  onset_s: number | null;
  /** end within the audio clip (source audio) */
  offset_s: number | null;
  /** the report it came from (source report) */
  report_id: string | null;
  /** the audio clip it was detected in (source audio) */
  clip_id: string | null;
  /** when the server stored it */
  received_at: string;
}

/** An event's fields except its position (``position_local`` and ``position_wgs84`` included), plus the */
export interface EventProperties extends EventFields {
  /** wgs84 (RFC 7946 coordinates) or map_local (map_id's frame). Every event of a georeferenced map is wgs84 */
  frame: PositionFrame | null;
  map_id: string | null;
  /** the position in map_id's local frame when known (given so, or converted) */
  position_local: LocalPosition | null;
  /** the position in WGS 84 when known (given so, or converted): the geometry's */
  position_wgs84: GeoPosition | null;
}

/** One event. Radiation readings carry ``cpm`` and ``usv_h``; acoustic events a ``label``. */
export interface EventPublic extends EventFields {
  /** where: the report's position, else the sensor's */
  position: LocalPosition | GeoPosition | null;
  /** the map whose local frame an {x, y, z} position is in */
  map_id: string | null;
  /** the position in map_id's local frame: as given, or converted from WGS 84 when map_id is georeferenced; null otherwise */
  position_local: LocalPosition | null;
  /** the position in WGS 84: as given, or converted from the map-local frame when map_id is georeferenced; null otherwise */
  position_wgs84: GeoPosition | null;
}

export interface EventsPage {
  events: EventPublic[];
  /** pass as cursor for the next page; null on the last page */
  next_cursor: string | null;
}

export interface FaceCounts {
  fine: number | null;
  medium: number | null;
  coarse: number | null;
}

/** One feature (a plane id) between two versions. */
export interface FeatureChange {
  id: number;
  change: Change;
  /** moved: how far, m (over several versions: the sum of each step's move, an upper bound of the net move) */
  moved_m: number | null;
}

/** A (feature, level of detail) item: a plane id (or ``-1 - i``: residual piece i) at one level. */
export interface FeatureLod {
  feature: number;
  lod: LodLevel;
}

export interface FootprintGeometry {
  type: "Polygon";
  /** one closed ring, counter-clockwise: [x, y] map-local metres, or [lon, lat] (degrees) for a georeferenced map */
  coordinates: number[][][];
}

export interface FreeSpace {
  /** free space the change opened (e.g. a building removed) */
  gained_m3: number;
  /** free space the change closed (e.g. a building added) */
  lost_m3: number;
}

/** A WGS 84 position: degrees, and ``alt`` in metres above the WGS 84 ellipsoid (ellipsoidal */
export interface GeoPosition {
  lat: number;
  lon: number;
  /** metres above the WGS 84 ellipsoid */
  alt: number;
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
  /** the audio clip an analyze_audio job reads */
  clip_id: string | null;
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
  /** of a build_map job on a server that builds navigation cells: the build_nav job it queued for its map, whose state, stage, progress and error this job's include (it succeeds once the map's cells, PVS, LOD and cell tiles are built too) */
  nav_job_id: string | null;
}

/** The beam pattern of a raw scan (a spinning multi-beam LiDAR); default: a VLP-16 at 0.2°. */
export interface LidarPattern {
  beams?: number;
  /** vertical field of view, degrees */
  fov_deg?: number;
  azimuth_step_deg?: number;
}

/** A point in the map-local frame (metres, z up) of the sensor's map. */
export interface LocalPosition {
  x: number;
  y: number;
  z: number;
}

/** What is known before the scan: a position with its 1-σ uncertainty; optionally the rotation. */
export interface LocalizePrior {
  /** map-local metres */
  position: Vec3;
  /** 1-σ of the position along each axis, m */
  sigma_m: number;
  /** sensor → map rotation (rows), e.g. from the IMU; orthonormal */
  rotation?: Vec3[] | null;
  /** 1-σ of the rotation, degrees */
  rotation_sigma_deg?: number;
}

export interface LocalizeReplay {
  path: Vec3[];
  length_m: number;
  times_s: number[];
  truth: Vec3[];
  tracks: ReplayTrackPublic[];
  /** per scan, the ids of the map planes ours matched */
  matched: number[][];
  /** per scan, the axes ours could not observe from planes (0-3) */
  unobservable: number[];
  /** per scan, planes found in the scan */
  scan_planes: number[];
}

/** A scan to localise: its planes, or its raw points (the server finds the planes); exactly one. */
export interface LocalizeRequest {
  planes?: ScanPlane[] | null;
  /** raw returns in the sensor frame, metres */
  points?: Vec3[] | null;
  /** beam pattern of ``points`` */
  lidar?: LidarPattern | null;
  prior?: LocalizePrior | null;
}

/** The sensor's pose in the map: ``p_map = rotation · p_sensor + position``. */
export interface LocalizeResult {
  /** [x, y, z] in metres */
  position: Vec3;
  rotation: Vec3[];
  /** scan planes matched to map planes */
  matched: number;
  /** 1-σ position uncertainty along its worst axis, m (the prior's along unobservable axes) */
  error_estimate_m: number;
  /** unit directions the matched planes do not observe (along a straight street); the prior fills them */
  unobservable_axes: Vec3[];
  /** planes in the scan */
  scan_planes: number;
  matches: PlaneMatchPublic[];
}

export interface LodStorage {
  /** planar features with a mesh at this LOD */
  features: number;
  vertices: number;
  faces: number;
  /** faces of the non-planar (residual) pieces, included in faces */
  residual_faces: number;
  /** one GLB holding every mesh of this LOD */
  bytes: number;
  /** that GLB as served with Content-Encoding: gzip */
  gzip_bytes: number;
  /** the GLB of the planar features alone */
  planar_bytes: number;
  /** cloud bytes / GLB bytes */
  reduction: number | null;
  /** largest Hausdorff distance of a feature to its fine surface */
  max_hausdorff_m: number;
}

export interface LodsStorage {
  fine: LodStorage;
  medium: LodStorage;
  coarse: LodStorage;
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
  /** the map's 3D Tiles 1.1 tileset, once built (a token URL when the server signs tile URLs: docs/scaling.md) */
  tileset_url: string | null;
  tileset_bytes: number | null;
  /** what the build measured, once built */
  report: MapReport | null;
  /** the map's latest job */
  job: JobPublic | null;
  /** a georeferenced map's CRS: EPSG:n, or WKT2 for a CRS without an EPSG code; null for a map that is not georeferenced */
  crs: string | null;
  /** the CRS's name, e.g. Amersfoort / RD New */
  crs_name: string | null;
  /** [lon_deg, lat_deg, h] of the local frame's origin (WGS 84, h: metres above the ellipsoid) */
  origin_wgs84: Vec3 | null;
  /** metres per input unit of z, when it differs from unit_scale (a CRS whose vertical unit is not its horizontal one): local z = input z * vertical_unit_scale - origin z */
  vertical_unit_scale: number | null;
  /** the tileset root's transform: 16 numbers, a column-major 4 x 4 matrix taking map-local metres to ECEF (EPSG:4978), fitted to pyproj over the map's bounds */
  ecef_transform: number[] | null;
  /** the largest distance between ecef_transform and pyproj over the map's bounds, m */
  ecef_residual_m: number | null;
  /** the version the map serves now (docs/updates.md) */
  version: number;
  /** every version of the map, oldest first (version 1: its build) */
  versions: MapVersion[];
}

/** What the map's build measured. */
export interface MapReport {
  /** wall seconds per pipeline stage */
  timings_s: Record<string, number>;
  /** points assigned to a planar feature */
  points_on_planes: number;
  storage: StorageReport | null;
  nav: NavReport | null;
}

/** One version of a map (docs/updates.md): version 1 is its build, each later one an update. */
export interface MapVersion {
  version: number;
  created_at: string;
  /** the job that built it */
  job_id: string | null;
  /** the version the update started from (null for version 1) */
  base: number | null;
  /** features kept, moved, reshaped, removed, new against base */
  totals: Record<string, number> | null;
  /** cells whose content differs from base's */
  cells_changed: number | null;
}

export interface MapsPublic {
  maps: MapPublic[];
}

/** What a client holds: (feature, level) items, as ``items`` or as parallel ``features`` and ``lods``. */
export interface MissingRequest {
  /** the held items; or send features and lods instead */
  items?: FeatureLod[] | null;
  /** feature ids (planes, and -1 - i for residual piece i), as in the GLBs' node extras; with lods, instead of items */
  features?: number[] | null;
  /** the level held of each feature; with features, instead of items */
  lods?: LodLevel[] | null;
  /** cells the client will enter next: the answer then covers them too, each feature at the finest level the cell or any of them wants */
  ahead?: number[];
  /** cells the client will pass later on a route it knows: the answer covers only the cell (and ahead), but each item at the finest level any of these cells wants too, so none is needed again finer */
  route?: number[];
}

/** What the navigation stages built. */
export interface NavReport {
  cells: number;
  /** fine triangles the PVS were computed over */
  triangles: number;
  /** rays cast for all PVS */
  rays: number;
  /** cells per kind */
  kinds: Record<string, number>;
  mean_pvs_faces: number;
  /** the cell and delta GLBs (absent for maps built before the content stage existed) */
  content: CellContentReport | null;
}

export interface PlaneMatchPublic {
  /** index of the scan plane (in the request, or as found in the points) */
  scan: number;
  /** id of the map plane (GET /api/maps/{map_id}/planes) */
  map_plane: number;
}

/** A planar feature: ``normal · p + offset = 0`` in the map-local frame; descriptor D = [normal, offset, inliers]. */
export interface PlanePublic {
  id: number;
  /** unit normal (upward for non-vertical planes) */
  normal: Vec3;
  offset: number;
  /** points supporting the plane */
  inliers: number;
  /** area of the support outline minus its holes, m² */
  area: number;
  /** RMS point-to-plane distance of the inliers, m */
  rms: number;
  /** outline of the plane's support, in order (counter-clockwise seen from the normal) */
  boundary: Vec3[];
  /** holes of the support, each a clockwise ring */
  holes: Vec3[][];
}

export interface PlanesPublic {
  planes: PlanePublic[];
}

export interface PointGeometry {
  type: "Point";
  /** [lon, lat, alt] (degrees, metres above the WGS 84 ellipsoid) for wgs84, [x, y, z] in metres for map_local (see properties.frame) */
  coordinates: Vec3;
}

/** How the update's scan was registered onto the map before comparing. */
export interface Registration {
  /** RMS point-to-plane distance of the unchanged part after ICP */
  residual_m: number | null;
  /** plane correspondences of the coarse (plane) step */
  planes_matched: number | null;
  /** points of the unchanged part ICP ran on */
  points_used: number | null;
}

/** A localisation replay over the map: a flight along ``path`` (default: the centre line of the */
export interface ReplayRequest {
  /** map-local waypoints, m */
  path?: Vec3[] | null;
  speed_mps?: number;
  /** scans localised per second of flight */
  scan_hz?: number;
  seed?: number;
  /** run the point-to-plane ICP baseline too */
  icp?: boolean;
}

export interface ReplayTrackPublic {
  /** ours | icp | gps */
  method: string;
  /** per scan; null where the method gave nothing (no GPS fix) */
  positions: (Vec3 | null)[];
  /** per scan, distance to the true position */
  errors_m: (number | null)[];
  mean_m: number | null;
  max_m: number | null;
  /** share of scans with a position */
  available: number;
}

/** ``POST /api/reports``: validated as a whole; any bad entry refuses the batch and stores nothing. */
export interface ReportBatch {
  /** at most 10000 reports; each entry is checked and every bad one listed */
  reports: ReportIn[];
}

/** One report. ``acoustic_event`` needs a ``label``; ``radiation`` needs ``cpm``. */
export interface ReportIn {
  /** unique per report, chosen by the sensor: re-posting it is a no-op */
  id: string;
  sensor_id: string;
  /** RFC 3339 with an offset */
  time: string;
  type: ReportType;
  /** the class of an acoustic event */
  label?: string | null;
  confidence?: number | null;
  /** radiation counts per minute */
  cpm?: number | null;
  /** where it was measured; default: the sensor's position */
  position?: LocalPosition | GeoPosition | null;
  battery_v?: number | null;
  battery_pct?: number | null;
}

export interface ReportsAccepted {
  /** reports stored by this request */
  accepted: number;
  /** reports whose id was already stored (or repeated in the batch) */
  duplicates: number;
}

export interface ResidualStorage {
  /** points on no plane */
  points: number;
  /** of those, inside a residual piece */
  meshed_points: number;
  /** isolated points and clusters too small to mesh */
  dropped_points: number;
  pieces: number;
}

/** The best route by ``objective`` from the start to the goal. */
export interface Route {
  objective: RouteObjective;
  /** the cells crossed, in order */
  cells: number[];
  /** the string-pulled path through the cells' shared faces, map-local m */
  polyline: Vec3[];
  length_m: number;
  duration_s: number;
  /** the objective's graph cost of the cell path */
  cost: number;
  /** what streaming the map along the polyline costs (stream-plan's answer for it: lod auto, deltas exact) */
  stream: StreamPlan;
  figures: RouteFigures;
  /** the same points as ``polyline`` (CONTRACT.md's name) */
  path: Vec3[];
  /** figures.bytes: what a client streams along the route (gzip) */
  bytes: number;
  /** CONTRACT.md's figures of the route */
  metrics: RouteMetrics;
  /** for see and see_event goals */
  vantage: RouteVantage | null;
  /** the polyline as [lon, lat, alt] (degrees, metres above the WGS 84 ellipsoid) when the map is georeferenced; null otherwise */
  path_wgs84: Vec3[] | null;
}

/** A navigation cell by its id: the route starts or ends at its centre. */
export interface RouteCell {
  /** a cell id (GET /api/maps/{map_id}/cells) */
  cell: number;
}

/** Every objective's figures for one route, so routes by different objectives compare. */
export interface RouteFigures {
  /** polyline length, m */
  length_m: number;
  /** length_m / the vehicle's speed_mps, s */
  duration_s: number;
  /** what a client streams along it (the stream plan's total_bytes, gzip) */
  bytes: number;
  /** the least, over the route's cells, of the smallest eigenvalue of the plane information Σ n nᵀ of the planes in the cell's PVS */
  worst_lambda_min: number;
  /** its mean over the route's cells */
  mean_lambda_min: number;
  /** route cells with an axis their visible planes do not fix (an eigenvalue below 1) */
  unobservable_cells: number;
  /** the least distance from the polyline (sampled every 0.25 m) to a triangle of the map; null without triangles */
  least_clearance_m: number | null;
}

/** The figures CONTRACT.md names for a route (a subset of ``figures``, under the contract's names). */
export interface RouteMetrics {
  /** path length, m */
  length_m: number;
  /** what a client streams along it (gzip) */
  bytes: number;
  /** figures.worst_lambda_min: the least plane information eigenvalue over the route's cells */
  min_localizability: number;
  /** figures.least_clearance_m */
  min_clearance_m: number | null;
}

/** A point in the map-local frame, metres (z up). */
export interface RoutePoint {
  x: number;
  y: number;
  z: number;
}

/** From a start to a goal by one objective. */
export interface RouteRequest {
  /** a point {x, y, z} (or {lat, lon, alt}) or a cell {cell} */
  start: RoutePoint | GeoPosition | RouteCell;
  /** a point {x, y, z} (or {lat, lon, alt}), a cell {cell}, a point to see {see: {x, y, z} or {lat, lon, alt}} or an event to see {see_event: id} */
  goal: RoutePoint | GeoPosition | RouteCell | SeePoint | SeeEvent;
  vehicle?: RouteVehicle;
  /** the edge cost minimised (docs/routes.md) */
  objective?: RouteObjective;
}

/** For a see goal: the point seen and the route's last cell, which sees it. */
export interface RouteVantage {
  /** the point seen, map-local metres */
  point: Vec3;
  /** the seeing cell (the route's last) */
  cell: number;
  /** least distance from a seeing sample of the cell to the point */
  distance_m: number;
  /** largest L = cos φ / d over the cell's seeing samples */
  l_value: number;
  /** how many of the cell's 27 samples see the point */
  samples: number;
  /** the event seen (see_event goals) */
  event_id: string | null;
  /** the point seen as [lon, lat, alt] when the map is georeferenced */
  point_wgs84: Vec3 | null;
}

/** What flies or drives the route. */
export interface RouteVehicle {
  /** the cells it may use: ground, only ground cells; aerial, every cell */
  band?: CellKind;
  /** speed along the route, m/s */
  speed_mps?: number;
  /** distance to keep from every surface, m: at most the clearance the map's cells were cut with (more is 422 clearance_unavailable) */
  clearance_m?: number;
}

/** A plane of the scan in the sensor frame: ``normal · p + offset = 0``; descriptor D = [n, d, I]. */
export interface ScanPlane {
  /** normal (need not be unit: it is normalised; not zero) */
  normal: Vec3;
  offset: number;
  /** points supporting the plane */
  inliers: number;
}

/** Goal: the nearest cell, by the objective, that sees where an event of this map happened. */
export interface SeeEvent {
  /** an event id (GET /api/events) with a map-local position in this map, or a WGS 84 one when the map is georeferenced */
  see_event: string;
}

/** Goal: the nearest cell, by the objective, from which the point is potentially visible. */
export interface SeePoint {
  /** {x, y, z} map-local, or {lat, lon, alt} WGS 84 on a georeferenced map */
  see: RoutePoint | GeoPosition;
}

/** A cell from which the point is potentially visible. */
export interface SeenCell {
  cell: number;
  /** the same as ``cell`` (CONTRACT.md's name) */
  id: number;
  /** least distance from a seeing sample of the cell, m */
  distance_m: number;
  /** largest L = cos φ / d over its seeing samples (φ against the normal of the triangle the point lies on; φ = 0 for a point in the air) */
  l_value: number;
  /** how many of the cell's 27 samples (3 × 3 × 3 at 10, 50, 90 %) see it */
  samples: number;
  /** the same as ``l_value`` (CONTRACT.md's name) */
  l: number;
}

/** ``POST /api/sensors``: register a sensor once; reports and audio name it by ``id``. */
export interface SensorCreate {
  /** stable id chosen by the deployment, e.g. 'aaus-07' */
  id: string;
  kind: SensorKind;
  position: LocalPosition | GeoPosition;
  /** the map whose local frame an {x, y, z} position is in */
  map_id?: string | null;
  /** radio range a ferrying drone must come within */
  comm_radius_m?: number | null;
  /** bytes waiting for a ferrying drone to collect (POST /api/tours uses them) */
  data_bytes?: number | null;
  /** the delivered rate of its radio link to a drone in range, bits per second */
  rate_bps?: number | null;
  /** the radiation tube's counts per minute per µSv/h (bGeigie: 334) */
  cpm_per_usv_h?: number;
}

export interface SensorPublic {
  id: string;
  kind: SensorKind;
  position: LocalPosition | GeoPosition;
  /** map_local for {x, y, z} (in map_id's frame), wgs84 for {lat, lon, alt} */
  frame: PositionFrame;
  map_id: string | null;
  /** the position in map_id's local frame: as given, or converted from WGS 84 when map_id is georeferenced; null otherwise */
  position_local: LocalPosition | null;
  /** the position in WGS 84: as given, or converted from the map-local frame when map_id is georeferenced; null otherwise */
  position_wgs84: GeoPosition | null;
  comm_radius_m: number | null;
  data_bytes: number | null;
  rate_bps: number | null;
  cpm_per_usv_h: number;
  created_at: string;
  status: SensorStatus;
}

/** What the server last heard from a sensor. */
export interface SensorStatus {
  /** reports accepted from this sensor */
  reports: number;
  /** the newest report's time (RFC 3339) */
  last_report_time: string | null;
  /** when the server last accepted a new report from it */
  last_received_at: string | null;
  /** battery voltage of the newest report that had one */
  battery_v: number | null;
  /** battery charge (0..100) of the newest report that had one */
  battery_pct: number | null;
  /** time of the report the battery values come from */
  battery_time: string | null;
}

export interface SensorsPublic {
  sensors: SensorPublic[];
}

/** The cloud against the planar meshes of each LOD (the dissertation's Table 5.1). */
export interface StorageReport {
  cloud: CloudStorage;
  lods: LodsStorage;
  residual: ResidualStorage | null;
}

/** What streaming a map along a path costs. Bytes are as sent with ``Content-Encoding: gzip``. */
export interface StreamPlan {
  /** the cells the path crosses, in order (a cell re-entered appears again) */
  cells: number[];
  /** the first cell's GLB, fetched before take-off */
  initial_bytes: number;
  transitions: StreamTransition[];
  /** initial_bytes plus every transition's bytes */
  total_bytes: number;
  /** path length / speed_mps */
  duration_s: number;
  /** total_bytes / duration_s, bytes per second */
  mean_bandwidth_bps: number;
  lod: StreamLod;
  deltas: StreamDeltas;
  speed_mps: number;
  /** length of the path */
  length_m: number;
  /** length of the path inside no cell (skipped) */
  outside_m: number;
  /** path points inside no cell */
  skipped_points: number;
  encoding: "gzip";
  /** as requested */
  lookahead_s: number;
  /** as requested */
  refill_s: number | null;
  /** with lookahead_s: the cells entered within lookahead_s of take-off, which the first download covers too */
  initial_ahead: number[];
  /** with lod auto, the first cell's GLB to GET (a token URL when the server signs tile URLs); null when the first download is no tile (a forced lod, initial_ahead, or deltas planned: the missing route) */
  initial_url: string | null;
  /** when the token URLs stop being accepted (RFC 3339); null without token URLs */
  urls_expire_at: string | null;
  /** as requested: the version whose content the client holds along the path */
  since_version: number | null;
  /** with since_version: the same flight's total_bytes for a client holding nothing (the plan without since_version), to compare with */
  fresh_total_bytes: number | null;
  /** the request's path as [lon, lat, alt] (degrees, metres above the WGS 84 ellipsoid) when the map is georeferenced; null otherwise */
  path_wgs84: Vec3[] | null;
  /** bytes (gzip) of three ways of serving this path at the plan's lod: stream (this plan, total_bytes), path_union (one GLB of the union of the visited cells' sets, each feature at the finest level any of them wants, fetched before take-off: the lower bound of any strategy up to per-file overhead) and whole_map (one GLB of every feature of the map, at fine for lod auto, else at the forced lod); null where not priced */
  strategies: Record<string, number> | null;
  /** the strategy of fewest bytes (ties: stream, then path_union, then whole_map); null where not priced */
  cheapest: StreamStrategy | null;
}

/** A flight path to price: which cells it crosses and what streaming their content costs. */
export interface StreamPlanRequest {
  /** polyline in the map-local frame, metres ([x, y, z]), or with frame wgs84 [lon, lat, alt]; at least two points */
  path: Vec3[];
  /** map_local: path points are [x, y, z] map-local metres; wgs84: [lon, lat, alt] (degrees, metres above the WGS 84 ellipsoid), for a georeferenced map only (else 422 map_not_georeferenced) */
  frame?: PositionFrame;
  /** ground speed along the path, m/s */
  speed_mps?: number;
  /** auto: each cell's own levels (the served GLBs); fine, medium, coarse: every feature forced to that level */
  lod?: StreamLod;
  /** exact: the delta GLB of each transition (what `to` needs that `from` does not hold); upgrade: the upgrade GLB (what `from` does not cover: a finer level held is kept); cached: the client keeps everything it received and downloads only the items it does not cover yet (the missing route); planned: the same client on a route it knows, each item asked for at the finest level the rest of the path wants (the missing route's route), so none is sent twice */
  deltas?: StreamDeltas;
  /** with deltas: cached or planned, each download also covers the cells the path enters within this many seconds after it (the missing route's ahead), each feature at the finest level any of them wants; 0: only the cell entered */
  lookahead_s?: number;
  /** with lookahead_s: a buffering client, which downloads only when what it holds covers less than this many seconds of the path ahead, and then fills it to lookahead_s ahead in one download; a cell entered with nothing due is a held transition (0 bytes, no request). At most lookahead_s (else 422 invalid_refill); null: a download on every cell entered */
  refill_s?: number | null;
  /** price a client that holds this earlier version's content of every cell of the path (docs/updates.md): each cell's first entry costs its ?since= GLB (what that content lacks for the current version), re-entries nothing; deltas and lookahead_s do not apply. 404 version_not_found for a version the map lacks */
  since_version?: number | null;
}

/** Entering cell ``to`` from cell ``from``: what must be downloaded then. */
export interface StreamTransition {
  /** time along the path at which ``to`` is entered, s */
  t_s: number;
  /** the cell left */
  from: number;
  /** the cell entered */
  to: number;
  /** bytes sent for the transition (gzip) */
  bytes: number;
  /** delta: the delta GLB from → to; upgrade: the upgrade GLB from → to; missing: the items of ``to`` the client does not cover yet; cell: the whole cell GLB of ``to`` (the two cells are not neighbours, so no delta exists); since: the ?since= GLB of ``to`` (since_version); held: nothing to download, the buffer covers ``to`` (refill_s) */
  kind: TransitionKind;
  /** with lookahead_s: the cells entered within lookahead_s after ``to`` that no earlier download covered, which this one covers too (the missing route's ahead; the others are held already) */
  ahead: number[];
  /** with lod auto, the GLB to GET (delta, upgrade or cell): a token URL when the server signs tile URLs, else a path fetched with a key; null for missing (POST the missing route) */
  url: string | null;
}

/** Append ``?{query}`` to any ``/tiles/{map_id}/...`` URL to fetch it without a key until ``expires_at``. */
export interface TileToken {
  /** md5={hash}&expires={unix time}: what nginx's secure_link checks */
  query: string;
  /** when the token stops being accepted (RFC 3339, UTC) */
  expires_at: string;
  /** expires_at as Unix time (the query's expires) */
  expires: number;
  /** where the tiles are fetched with it: the public base serving /tiles (NAVTILES_TILE_URL_BASE), or '' for the API's own origin */
  base_url: string;
  /** the map's tileset.json with the token */
  tileset_url: string;
}

export interface TileTokenRequest {
  /** how long the token should be good for, s (its expiry is rounded up to the next minute) */
  ttl_s?: number;
}

/** ``POST /api/tours``: plan a tour from ``start`` collecting all data of the sensors. */
export interface TourCreate {
  start: TourStartGiven;
  sensors?: TourSensor[];
  /** registered sensors (GET /api/sensors) with map-local positions, or WGS 84 ones when map_id is georeferenced */
  sensor_ids?: string[];
  /** the map whose local frame x, y are in: needed for WGS 84 positions (start, sensors, registered sensors) and for the answer's path_wgs84, and must be georeferenced for them */
  map_id?: string | null;
  /** values for registered sensors without their own */
  sensor_defaults?: TourSensorValues;
  /** per registered sensor id */
  sensor_values?: Record<string, TourSensorValues>;
  vehicle: TourVehicle;
  planner?: TourPlanner;
  /** the random planner's permutation */
  seed?: number | null;
  /** spacing of the answer's path points (coarser for very long tours) */
  path_step_m?: number;
}

/** A loiter circle of a fixed-wing tour (centred on its sensor) or a quadrotor's hover point (radius 0). */
export interface TourLoiter {
  sensor: string;
  x: number;
  y: number;
  radius_m: number;
}

export interface TourPublic {
  id: string;
  created_at: string;
  planner: TourPlanner;
  vehicle: TourVehicle;
  start: TourStart;
  /** sensor ids in the order their data is collected */
  order: string[];
  /** the flyable path as [x, y] points (map-local metres) */
  path: number[][];
  /** mission time of each path point (s); a hover repeats its point */
  path_t_s: number[];
  length_m: number;
  /** from the start until the last sensor's data is complete */
  duration_s: number;
  visits: TourVisit[];
  loiters: TourLoiter[];
  /** Σ data_bytes * 8 / rate_bps: the time the radios need */
  receive_s: number;
  /** duration_s − receive_s */
  overhead_s: number;
  /** no tour of any planner is shorter (Σ receive time + the minimum spanning tree of the gaps between range disks / speed) */
  lower_bound_s: number;
  planning_s: number;
  /** the sensors as planned (registered ones resolved to their values) */
  sensors: TourSensorPlanned[];
  /** as requested */
  map_id: string | null;
  /** path as [lon, lat] points (degrees, WGS 84) when map_id is georeferenced; null otherwise */
  path_wgs84: number[][] | null;
}

/** A sensor to collect from, given in full: at map-local ``x, y`` or WGS 84 ``lat, lon`` (a */
export interface TourSensor {
  /** its name in the answer; default: its index in ``sensors`` as a string */
  id?: string | null;
  x?: number | null;
  y?: number | null;
  /** WGS 84 latitude, degrees (instead of x, y) */
  lat?: number | null;
  /** WGS 84 longitude, degrees (instead of x, y) */
  lon?: number | null;
  /** bytes waiting to be collected */
  data_bytes: number;
  /** the link's delivered rate, bits per second */
  rate_bps: number;
  /** horizontal range within which the link works */
  comm_radius_m: number;
}

export interface TourSensorDelivery {
  sensor: string;
  data_bytes: number;
  /** bytes of the file the UAV holds at the end of its session */
  bytes_delivered: number;
  delivered_ratio: number;
  /** the whole file arrived and its CRC matched */
  complete: boolean;
  /** when the UAV turned to this sensor (done with the previous one) */
  session_start_s: number;
  /** when it moved on: the file complete, or the contact timeout after the planned departure (or the end of the path) */
  session_end_s: number;
  /** the tour's planned completion (its visit's depart_s) */
  planned_depart_s: number;
  completed_s: number | null;
  frames_sent: number;
  frames_delivered: number;
  data_frames_sent: number;
  data_frames_delivered: number;
  effective_kbit_s: number;
}

/** A sensor as the tour was planned for it (a registered one with the values it was given). */
export interface TourSensorPlanned {
  id: string;
  x: number;
  y: number;
  data_bytes: number;
  rate_bps: number;
  comm_radius_m: number;
}

/** What a registered sensor holds and how fast it sends (any field left out takes the default). */
export interface TourSensorValues {
  data_bytes?: number | null;
  rate_bps?: number | null;
  /** overrides the registered communication radius */
  comm_radius_m?: number | null;
}

/** ``POST /api/tours/{id}/simulate``: fly the stored tour through the link model and the ARQ protocol. */
export interface TourSimulateRequest {
  /** the field test's fit: open field or forest, empirical (logistic in log-distance) or Shannon-Hartley */
  link?: TourLinkModel;
  /** flight altitude above the sensors */
  altitude_m?: number;
  /** Send_Data payload (256 B fits XBee-PRO 900HP; most firmwares 73-100 B) */
  chunk_bytes?: number;
  /** the radio channel's random draws */
  seed?: number;
}

export interface TourSimulation {
  tour_id: string;
  link: TourLinkModel;
  altitude_m: number;
  chunk_bytes: number;
  seed: number;
  /** in the tour's order */
  sensors: TourSensorDelivery[];
  data_bytes: number;
  bytes_delivered: number;
  delivered_ratio: number;
  sensors_complete: number;
  /** wall time the simulation took */
  simulation_s: number;
}

/** Where the vehicle starts: map-local metres and heading (radians, 0 along +x, counter-clockwise). */
export interface TourStart {
  x: number;
  y: number;
  heading: number;
}

/** Where the vehicle starts: map-local ``x, y`` metres, or WGS 84 ``lat, lon`` (a georeferenced */
export interface TourStartGiven {
  x?: number | null;
  y?: number | null;
  /** WGS 84 latitude, degrees (instead of x, y) */
  lat?: number | null;
  /** WGS 84 longitude, degrees (instead of x, y) */
  lon?: number | null;
  heading: number;
}

export interface TourSummary {
  id: string;
  created_at: string;
  planner: TourPlanner;
  vehicle_kind: VehicleKind;
  sensors: number;
  length_m: number;
  duration_s: number;
}

export interface TourVehicle {
  kind: VehicleKind;
  /** constant airspeed of a fixed wing; cruise of a quadrotor (the dissertation's Ecosoar: 15 m/s) */
  speed_mps: number;
  /** minimum turn radius of a fixed wing (> 0); ignored for a quadrotor */
  turn_radius_m: number;
}

export interface TourVisit {
  sensor: string;
  /** when the vehicle came in range after the previous sensor finished */
  arrive_s: number;
  /** when this sensor's data was complete */
  depart_s: number;
  /** bytes received from it */
  bytes: number;
}

export interface ToursPublic {
  tours: TourSummary[];
}

export interface UpdateCreated {
  /** the update's job: GET /api/jobs/{job_id} */
  job_id: string;
  /** the version the update builds; the map switches to it when the job succeeds */
  version: number;
}

/** The cells that potentially see a point, or a cell (``cell``: who can see it). */
export interface VisibilityPublic {
  /** the point queried; null for a cell query */
  point: Vec3 | null;
  /** the cell queried (its 8 inset corners and centre); null for a point */
  cell: number | null;
  /** the seeing cells, by id */
  cells: SeenCell[];
}

/** A feature visible from the cell, at the level the cell wants it. */
export interface VisibleFeature extends FeatureLod {
  /** largest L(φ,d) = cos φ / d over the cell and the feature's visible triangles, 1/m */
  l_max: number;
  /** for a piece: the plane it is part of (as in its GLB node's extras) */
  plane: number | null;
  /** for a piece: its grid square [i, j] (x from i·piece_m, y from j·piece_m) */
  piece: number[] | null;
}
