CREATE TABLE api_keys (
    id TEXT PRIMARY KEY,
    key_hash TEXT NOT NULL UNIQUE,
    role TEXT NOT NULL CHECK (role IN ('admin', 'operator', 'ingest')),
    sensor_ids TEXT NOT NULL DEFAULT '[]',
    label TEXT,
    created_at TEXT NOT NULL,
    revoked_at TEXT
);

CREATE TABLE maps (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('processing', 'ready', 'failed')),
    created_at TEXT NOT NULL,
    source_format TEXT NOT NULL,
    source_bytes INTEGER NOT NULL,
    units TEXT NOT NULL,
    unit_scale REAL NOT NULL,
    origin TEXT NOT NULL,
    bounds TEXT NOT NULL,
    points INTEGER NOT NULL,
    dropped_points INTEGER NOT NULL DEFAULT 0,
    planes INTEGER,
    cells INTEGER,
    faces TEXT NOT NULL DEFAULT '{}',
    tiles INTEGER,
    tileset_bytes INTEGER
);

CREATE TABLE jobs (
    id TEXT PRIMARY KEY,
    map_id TEXT REFERENCES maps(id) ON DELETE CASCADE,
    kind TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed')),
    stage TEXT NOT NULL DEFAULT 'queued',
    progress REAL NOT NULL DEFAULT 0,
    error TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    lease_owner TEXT,
    lease_expires REAL,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT
);

CREATE INDEX jobs_claim ON jobs (state, created_at);
CREATE INDEX jobs_map ON jobs (map_id, created_at);
