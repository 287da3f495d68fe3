-- Scenes: the tracks of a trip seen together, grouped at import by data.scenes' rule
-- (docs/model.md section 6). Events imported before this migration have no scene; each
-- counts as a scene of its own.
CREATE TABLE scenes (
    id INTEGER PRIMARY KEY,
    dataset_id INTEGER NOT NULL REFERENCES datasets (id) ON DELETE CASCADE,
    device INTEGER NOT NULL,
    trip INTEGER NOT NULL,
    start_time_cs INTEGER NOT NULL,  -- the first detection of any of its tracks
    end_time_cs INTEGER NOT NULL,    -- the last
    cyclists INTEGER NOT NULL CHECK (cyclists >= 1),  -- tracks grouped, dropped ones included
    kind TEXT NOT NULL CHECK (kind IN ('single', 'in_line', 'abreast', 'both_sides', 'oncoming'))
);
CREATE INDEX scenes_by_dataset ON scenes (dataset_id);
ALTER TABLE events ADD COLUMN scene_id INTEGER REFERENCES scenes (id) ON DELETE SET NULL;
CREATE INDEX events_by_scene ON events (scene_id);
