-- What Table I needs beyond the first schema: how each episode ended, the time counted in
-- the table (the time limit for an episode that missed the goal), and the states scored off
-- the value function's grid.
ALTER TABLE evaluation_results ADD COLUMN ending TEXT NOT NULL DEFAULT 'goal'
    CHECK (ending IN ('goal', 'collision', 'off-road', 'time-limit'));
ALTER TABLE evaluation_results ADD COLUMN time_counted_s REAL NOT NULL DEFAULT 0;
ALTER TABLE evaluation_results ADD COLUMN outside_steps INTEGER NOT NULL DEFAULT 0;
CREATE INDEX evaluation_results_by_event ON evaluation_results (event_id);
