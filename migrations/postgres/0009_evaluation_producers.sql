-- What stored each evaluation run: `cyclesafe evaluate`, or `job <id>` (runs stored before
-- this column existed have none).
ALTER TABLE evaluation_runs ADD COLUMN produced_by TEXT;
