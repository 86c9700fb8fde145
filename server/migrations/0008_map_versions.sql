-- Map versions (docs/updates.md): the version a map serves now, every version built by an update
-- (version 1, the map's own build, has no row), and the updates queued or running.
ALTER TABLE maps ADD COLUMN version INTEGER NOT NULL DEFAULT 1;

CREATE TABLE map_versions (
    map_id TEXT NOT NULL REFERENCES maps(id) ON DELETE CASCADE,
    version INTEGER NOT NULL,
    created_at TEXT NOT NULL,
    job_id TEXT,
    report TEXT,
    PRIMARY KEY (map_id, version)
);

-- what an update job builds: the version it was given, the version it starts from, the staged scan
CREATE TABLE map_updates (
    job_id TEXT PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,
    map_id TEXT NOT NULL REFERENCES maps(id) ON DELETE CASCADE,
    base INTEGER NOT NULL,
    version INTEGER NOT NULL,
    created_at TEXT NOT NULL,
    source_format TEXT NOT NULL,
    source_bytes INTEGER NOT NULL,
    points INTEGER NOT NULL
);

CREATE INDEX map_updates_map ON map_updates (map_id, version);
