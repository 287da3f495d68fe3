-- A filtered row of Table I is run once per yardstick, its safety filter deciding by that
-- yardstick's value function: the row's key gains the value function it was filtered by
-- ('' for a row without the filter; rows of earlier runs get '' and belong to every table).
ALTER TABLE evaluation_results ADD COLUMN filtered_by TEXT NOT NULL DEFAULT ''
    CHECK (filtered_by IN ('', 'nominal', 'comfort'));
ALTER TABLE evaluation_results DROP CONSTRAINT evaluation_results_pkey;
ALTER TABLE evaluation_results ADD PRIMARY KEY (run_id, event_id, policy, seed, filtered_by);
