-- The cyclesafe store: cyclist events and what is computed from them.

-- One import of SPMD tables or one synthetic generation.
CREATE TABLE datasets (
    id INTEGER PRIMARY KEY,
    source TEXT NOT NULL CHECK (source IN ('spmd', 'synthetic')),
    path TEXT NOT NULL,
    -- sha256 over the three tables' bytes: the same data is imported once.
    content_sha256 TEXT NOT NULL UNIQUE,
    -- JSON: the import parameters (filters, sign convention, generator settings).
    parameters TEXT NOT NULL,
    rows_front_targets INTEGER NOT NULL,
    rows_wsu INTEGER NOT NULL,
    rows_lane INTEGER NOT NULL,
    malformed_rows INTEGER NOT NULL,
    events_found INTEGER NOT NULL,
    events_kept INTEGER NOT NULL,
    dropped_max_range INTEGER NOT NULL,
    dropped_min_duration INTEGER NOT NULL,
    dropped_right_side INTEGER NOT NULL,
    created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);

-- One Mobileye track of a bicycle from first to last detection.
CREATE TABLE events (
    id INTEGER PRIMARY KEY,
    dataset_id INTEGER NOT NULL REFERENCES datasets (id) ON DELETE CASCADE,
    device INTEGER NOT NULL,
    trip INTEGER NOT NULL,
    obstacle_id INTEGER NOT NULL,
    start_time_cs INTEGER NOT NULL,
    end_time_cs INTEGER NOT NULL,
    samples INTEGER NOT NULL,
    duration_s REAL NOT NULL,
    max_range_m REAL NOT NULL,
    min_range_m REAL NOT NULL,
    -- Smallest |dy| over the event [m] (centre to centre).
    min_lateral_m REAL NOT NULL,
    mean_host_speed REAL,
    mean_cyclist_speed REAL,
    status TEXT NOT NULL CHECK (status IN ('kept', 'dropped')),
    dropped_by TEXT CHECK (dropped_by IN ('max_range', 'min_duration', 'right_side')),
    CHECK ((status = 'kept') = (dropped_by IS NULL)),
    UNIQUE (device, trip, obstacle_id, start_time_cs)
);
CREATE INDEX events_by_dataset ON events (dataset_id);

-- The time series of a kept event, in the model's frame (left-positive dy).
CREATE TABLE event_samples (
    event_id INTEGER NOT NULL REFERENCES events (id) ON DELETE CASCADE,
    seq INTEGER NOT NULL,
    t REAL NOT NULL,              -- s since the event's first detection
    dx REAL NOT NULL,             -- m, cyclist ahead > 0
    dv REAL NOT NULL,             -- m/s, closing < 0
    dy REAL NOT NULL,             -- m, cyclist to the left > 0
    cyclist_accel REAL NOT NULL,  -- m/s^2, AxWsu + d(Rangerate)/dt, smoothed
    host_speed REAL NOT NULL,     -- m/s
    host_accel REAL NOT NULL,     -- m/s^2, AxWsu smoothed
    lane_left REAL,               -- m to the left lane line, NULL when not usable
    lane_right REAL,              -- m to the right lane line, NULL when not usable
    host_x REAL NOT NULL,         -- m along the road from the event's start
    host_y REAL NOT NULL,         -- m left of the lane centre
    PRIMARY KEY (event_id, seq)
) WITHOUT ROWID;

-- Train / validation / test assignment of kept events, deterministic from a seed.
CREATE TABLE splits (
    event_id INTEGER PRIMARY KEY REFERENCES events (id) ON DELETE CASCADE,
    split TEXT NOT NULL CHECK (split IN ('train', 'validation', 'test')),
    seed INTEGER NOT NULL
);

-- An evaluation (the paper's Table I) and its per-event rows.
CREATE TABLE evaluation_runs (
    id INTEGER PRIMARY KEY,
    created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    config TEXT NOT NULL,
    scored_by TEXT NOT NULL CHECK (scored_by IN ('nominal', 'comfort')),
    summary TEXT
);

CREATE TABLE evaluation_results (
    run_id INTEGER NOT NULL REFERENCES evaluation_runs (id) ON DELETE CASCADE,
    event_id INTEGER NOT NULL REFERENCES events (id),
    policy TEXT NOT NULL,
    safety_factor REAL NOT NULL,
    unsafe_steps INTEGER NOT NULL,
    steps INTEGER NOT NULL,
    time_to_goal_s REAL,
    collisions INTEGER NOT NULL,
    goal_reached INTEGER NOT NULL CHECK (goal_reached IN (0, 1)),
    filter_interventions INTEGER NOT NULL DEFAULT 0,
    trajectory TEXT,
    PRIMARY KEY (run_id, event_id, policy)
) WITHOUT ROWID;

-- Long-running work submitted through the API; survives restarts.
CREATE TABLE jobs (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('enqueued', 'processing', 'succeeded', 'failed', 'canceled', 'interrupted')),
    parameters TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0,
    message TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    result_run_id INTEGER REFERENCES evaluation_runs (id),
    created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    started_at TEXT,
    finished_at TEXT
);
CREATE INDEX jobs_by_status ON jobs (status);
