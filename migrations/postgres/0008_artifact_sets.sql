-- Published artifact sets: the value functions, comfort model and policies that were
-- checked against each other, kept under their id (sha256 over their hashes) so that a
-- replica can switch to one, and back, without a restart.
CREATE TABLE artifact_sets (
    id TEXT PRIMARY KEY,
    parts TEXT NOT NULL,          -- JSON: each artifact's name and sha256
    produced_by TEXT NOT NULL,    -- what published it (`precompute`, `sweep <job id>`)
    published_at TEXT NOT NULL,
    seq INTEGER NOT NULL          -- publication order (newest highest), across replicas
);
CREATE INDEX artifact_sets_by_seq ON artifact_sets (seq);
