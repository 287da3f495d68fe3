-- A filtered row of Table I is run once per yardstick, its safety filter deciding by that
-- yardstick's value function: the row's key gains the value function it was filtered by
-- ('' for a row without the filter). SQLite cannot change a primary key in place, so the
-- table is rebuilt; rows of earlier runs keep every column ('' as their filter's yardstick:
-- they belong to every table, as before).
CREATE TABLE evaluation_results_v6 (
    run_id INTEGER NOT NULL REFERENCES evaluation_runs (id) ON DELETE CASCADE,
    event_id INTEGER NOT NULL REFERENCES events (id),
    policy TEXT NOT NULL,
    seed INTEGER NOT NULL,        -- the policy's training run; -1 for the human driver
    filtered_by TEXT NOT NULL DEFAULT '' CHECK (filtered_by IN ('', 'nominal', 'comfort')),
    scores TEXT NOT NULL,         -- JSON array of {scored_by, safety_factor, shortfall, unsafe_steps, outside_steps}
    steps INTEGER NOT NULL,
    time_to_goal_s REAL,
    time_counted_s REAL NOT NULL,
    collisions INTEGER NOT NULL,
    goal_reached INTEGER NOT NULL CHECK (goal_reached IN (0, 1)),
    ending TEXT NOT NULL CHECK (ending IN ('goal', 'collision', 'off-road', 'time-limit')),
    filter_interventions INTEGER NOT NULL DEFAULT 0,
    pass_clearance REAL,          -- m, edge to edge, smallest while alongside; NULL: no pass
    pass_speed_difference REAL,   -- m/s, vehicle minus cyclist at that moment
    trajectory TEXT,
    PRIMARY KEY (run_id, event_id, policy, seed, filtered_by)
) WITHOUT ROWID;

INSERT INTO evaluation_results_v6 (run_id, event_id, policy, seed, filtered_by, scores, steps, time_to_goal_s,
    time_counted_s, collisions, goal_reached, ending, filter_interventions, pass_clearance, pass_speed_difference,
    trajectory)
SELECT run_id, event_id, policy, seed, '', scores, steps, time_to_goal_s, time_counted_s, collisions, goal_reached,
    ending, filter_interventions, pass_clearance, pass_speed_difference, trajectory
FROM evaluation_results;

DROP TABLE evaluation_results;
ALTER TABLE evaluation_results_v6 RENAME TO evaluation_results;
CREATE INDEX evaluation_results_by_event ON evaluation_results (event_id);
