-- Ground sensors, and the events they report (or the server detects in their audio).
-- Positions are (frame, px, py, pz): x, y, z in a map-local frame, or lat, lon, alt in WGS 84.
-- Times used for ordering and filtering are integer microseconds since 1970-01-01T00:00:00Z.

CREATE TABLE sensors (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL CHECK (kind IN ('acoustic', 'radiation', 'acoustic+radiation')),
    frame TEXT NOT NULL CHECK (frame IN ('map_local', 'wgs84')),
    px REAL NOT NULL,
    py REAL NOT NULL,
    pz REAL NOT NULL,
    map_id TEXT REFERENCES maps(id) ON DELETE SET NULL,
    comm_radius_m REAL,
    cpm_per_usv_h REAL NOT NULL,
    created_at TEXT NOT NULL,
    reports INTEGER NOT NULL DEFAULT 0,
    last_report_us INTEGER,
    last_received_at TEXT,
    battery_v REAL,
    battery_pct REAL,
    battery_us INTEGER
);

-- seq (AUTOINCREMENT: never reused) is the insertion order; sqlite has one writer at a time,
-- so seq order is commit order and a reader resuming after seq N misses nothing.
CREATE TABLE events (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    sensor_id TEXT NOT NULL REFERENCES sensors(id),
    time_us INTEGER NOT NULL,
    type TEXT NOT NULL CHECK (type IN ('acoustic_event', 'radiation')),
    label TEXT,
    confidence REAL,
    cpm REAL,
    usv_h REAL,
    frame TEXT CHECK (frame IN ('map_local', 'wgs84')),
    px REAL,
    py REAL,
    pz REAL,
    map_id TEXT,
    source TEXT NOT NULL CHECK (source IN ('report', 'audio')),
    onset_s REAL,
    offset_s REAL,
    report_id TEXT UNIQUE,
    report_hash BLOB,
    clip_id TEXT,
    received_at TEXT NOT NULL
);

CREATE INDEX events_time ON events (time_us, id);
CREATE INDEX events_sensor_time ON events (sensor_id, time_us, id);
