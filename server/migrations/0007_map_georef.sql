-- Where a map's local frame lies on the Earth: workers.geo.Georef.to_json() as JSON, NULL when the
-- map is not georeferenced.
ALTER TABLE maps ADD COLUMN georef TEXT;
