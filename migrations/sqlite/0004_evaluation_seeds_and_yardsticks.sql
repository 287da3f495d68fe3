-- Table I over several training runs, scored by every value function: one row per event,
-- policy and training run (seed), with the trajectory's scores by each value function as
-- JSON and the closest moment of the pass. SQLite cannot change a primary key in place, so
-- the table is rebuilt; rows of earlier runs keep their numbers (their one score, by the
-- run's value function, without a shortfall; their seed from the run's configuration).
CREATE TABLE evaluation_results_v4 (
    run_id INTEGER NOT NULL REFERENCES evaluation_runs (id) ON DELETE CASCADE,
    event_id INTEGER NOT NULL REFERENCES events (id),
    policy TEXT NOT NULL,
    seed INTEGER NOT NULL,        -- the policy's training run; -1 for the human driver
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
    PRIMARY KEY (run_id, event_id, policy, seed)
) WITHOUT ROWID;

INSERT INTO evaluation_results_v4 (run_id, event_id, policy, seed, scores, steps, time_to_goal_s, time_counted_s,
    collisions, goal_reached, ending, filter_interventions, trajectory)
SELECT r.run_id, r.event_id, r.policy,
    CASE WHEN r.policy = 'human' THEN -1 ELSE COALESCE(json_extract(runs.config, '$.dqn.seed'), 0) END,
    json_array(json_object('scored_by', runs.scored_by, 'safety_factor', r.safety_factor, 'shortfall', NULL,
        'unsafe_steps', r.unsafe_steps, 'outside_steps', r.outside_steps)),
    r.steps, r.time_to_goal_s, r.time_counted_s, r.collisions, r.goal_reached, r.ending, r.filter_interventions,
    r.trajectory
FROM evaluation_results r JOIN evaluation_runs runs ON runs.id = r.run_id;

DROP TABLE evaluation_results;
ALTER TABLE evaluation_results_v4 RENAME TO evaluation_results;
CREATE INDEX evaluation_results_by_event ON evaluation_results (event_id);
