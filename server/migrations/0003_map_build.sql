-- What a build was told (e.g. the sensor noise) and what it measured (timings, storage report).
ALTER TABLE maps ADD COLUMN params TEXT NOT NULL DEFAULT '{}';
ALTER TABLE maps ADD COLUMN report TEXT;
