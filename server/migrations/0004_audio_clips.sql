-- Audio clips uploaded by acoustic sensors, analysed by 'analyze_audio' jobs.
CREATE TABLE clips (
    id TEXT PRIMARY KEY,
    sensor_id TEXT NOT NULL REFERENCES sensors(id),
    filename TEXT NOT NULL,
    media_type TEXT NOT NULL,
    bytes INTEGER NOT NULL,
    duration_s REAL NOT NULL,
    sample_rate INTEGER NOT NULL,
    start_time TEXT NOT NULL,
    created_at TEXT NOT NULL
);

ALTER TABLE jobs ADD COLUMN clip_id TEXT REFERENCES clips(id);
CREATE INDEX clips_sensor ON clips (sensor_id, created_at);
