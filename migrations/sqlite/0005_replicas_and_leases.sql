-- Several replicas over one store: a job is claimed under a lease that its replica renews
-- while it works (an expired lease means the replica died: another claims the job again);
-- each replica records the artifact set it serves, and each job and evaluation run the set
-- that produced it.
ALTER TABLE jobs ADD COLUMN lease_owner TEXT;
ALTER TABLE jobs ADD COLUMN lease_until TEXT;
ALTER TABLE jobs ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN artifact_set TEXT;
ALTER TABLE evaluation_runs ADD COLUMN artifact_set TEXT;
CREATE INDEX jobs_by_lease ON jobs (status, lease_until);

CREATE TABLE replicas (
    id TEXT PRIMARY KEY,
    artifact_set TEXT NOT NULL,   -- sha256 over the artifacts' hashes
    artifacts TEXT NOT NULL,      -- JSON: each artifact's name and sha256
    address TEXT NOT NULL,
    version TEXT NOT NULL,
    started_at TEXT NOT NULL,
    seen_at TEXT NOT NULL
);
