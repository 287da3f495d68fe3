-- A sweep enqueues child jobs (one per policy, seed and configuration) and follows them.
ALTER TABLE jobs ADD COLUMN parent TEXT;
CREATE INDEX jobs_by_parent ON jobs (parent);
