//! The HTTP service's settings (the configuration's `[service]` section), read by the
//! server, the worker and the jobs' admission.

use serde::{Deserialize, Serialize};

use crate::settings::{SettingError, positive};

/// The HTTP service.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceConfig {
    /// Address to bind.
    pub bind: String,
    /// Largest request body [bytes].
    pub max_body_bytes: usize,
    /// Most states or samples per batch request.
    pub max_batch: usize,
    /// Cyclists per scene request (`POST /v1/scenes/recommend`).
    pub max_scene_cyclists: usize,
    /// Request timeout [s].
    pub request_timeout: f64,
    /// Batch value queries and pictures computed at once (more wait in a queue).
    pub max_inflight_cpu: usize,
    /// The model queues and their batching.
    pub batching: BatchingConfig,
    /// Directories below which the files a request names (an `import-spmd` folder, a user's
    /// policy) must lie, symlinks resolved; empty: the folder `imports` beside an SQLite
    /// store's file (`./imports` with PostgreSQL).
    pub import_roots: Vec<String>,
    /// The memory a training job's process may use [MiB]: a job estimated to need more is
    /// refused at submission, and one that needs more than estimated fails alone.
    pub job_memory_mib: u64,
    /// Bounds on the probe of a user's policy model (run in a child process).
    pub policy_probe: ProbeLimits,
    /// How long a claimed job's lease holds [s]; its replica renews it every third of that,
    /// and a job whose lease expired (its replica died) is claimed again by another.
    pub job_lease_s: f64,
    /// Origins (`https://dash.example.org`) whose browser pages may call the API (CORS);
    /// empty: none, and no CORS headers are sent.
    pub cors_origins: Vec<String>,
    /// Without a token, the host names (beyond the loopback ones) requests may address the
    /// server by (`Host`); `"*"`: any. Guards against DNS rebinding.
    pub allowed_hosts: Vec<String>,
    /// Connections served at once; more wait in the kernel's backlog.
    pub max_connections: usize,
    /// Time a client has to send a request's headers [s]; then the connection is closed.
    pub header_read_timeout: f64,
    /// Jobs of one kind that may wait in the queue; more get 429 with `Retry-After`.
    pub max_queued_jobs: usize,
    /// The kinds of job `serve` runs itself (`["all"]`: every kind; `[]`: none, workers run
    /// them all).
    #[serde(default = "every_kind")]
    pub job_kinds: Vec<String>,
    /// CPU-bound jobs `serve` runs at once (the requests share the CPU with them).
    #[serde(default = "one")]
    pub job_slots: usize,
    /// When `/readyz` answers 200: as soon as a set is served (`"serving"`: what a partial
    /// set lacks answers 503 meanwhile), or only once the served set is complete
    /// (`"complete"`, for rollouts that need every model).
    #[serde(default)]
    pub ready_when: ReadyWhen,
    /// Switch by itself to each newly published artifact set (polling the store).
    #[serde(default)]
    pub follow_artifacts: bool,
    /// How often a replica that follows looks for a newer set [s].
    #[serde(default = "follow_interval")]
    pub follow_interval_s: f64,
}

/// When a server is ready (`service.ready_when`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReadyWhen {
    /// As soon as it serves a set, complete or not.
    #[default]
    Serving,
    /// Once the set it serves is complete.
    Complete,
}

/// Bounds on one probe of a user's model (`service.policy_probe`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbeLimits {
    /// CPU time [s].
    pub cpu_s: u64,
    /// Memory [MiB].
    pub memory_mib: u64,
}

/// The queue and batcher in front of each model (`service.batching`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchingConfig {
    /// Requests that may wait per model (and for the CPU beyond `max_inflight_cpu`); more get
    /// 429.
    pub queue: usize,
    /// Most rows per model call.
    pub max_rows: usize,
    /// How long a model's worker waits for more requests once it holds some [us].
    pub max_wait_us: u64,
}

impl ServiceConfig {
    /// Checks every value against its allowed range; errors name the key within `[service]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let sv = self;
        if sv.bind.parse::<std::net::SocketAddr>().is_err() {
            return Err(SettingError::new("bind", &sv.bind, "must be an address such as 127.0.0.1:8080"));
        }
        if !(1024..=1 << 30).contains(&sv.max_body_bytes) {
            return Err(SettingError::new("max_body_bytes", sv.max_body_bytes, "must be in [1024, 1073741824]"));
        }
        if !(1..=1_000_000).contains(&sv.max_batch) {
            return Err(SettingError::new("max_batch", sv.max_batch, "must be in [1, 1000000]"));
        }
        crate::settings::count(
            "max_scene_cyclists",
            sv.max_scene_cyclists,
            crate::settings::Range::closed(1.0, 1024.0),
        )?;
        positive("request_timeout", sv.request_timeout)?;
        if !(1..=4096).contains(&sv.max_inflight_cpu) {
            return Err(SettingError::new("max_inflight_cpu", sv.max_inflight_cpu, "must be in [1, 4096]"));
        }
        let b = &sv.batching;
        if !(1..=1_000_000).contains(&b.queue) {
            return Err(SettingError::new("batching.queue", b.queue, "must be in [1, 1000000]"));
        }
        if !(1..=1_000_000).contains(&b.max_rows) {
            return Err(SettingError::new("batching.max_rows", b.max_rows, "must be in [1, 1000000]"));
        }
        if b.max_wait_us > 1_000_000 {
            return Err(SettingError::new("batching.max_wait_us", b.max_wait_us, "must be in [0, 1000000]"));
        }
        for origin in &sv.cors_origins {
            // As a browser sends it: scheme, host and port, nothing else.
            let exact = url::Url::parse(origin)
                .is_ok_and(|u| matches!(u.scheme(), "http" | "https") && u.origin().ascii_serialization() == *origin);
            if !exact {
                return Err(SettingError::new(
                    "cors_origins",
                    origin,
                    "each must be an origin such as https://dash.example.org (scheme, host, optional port; no path)",
                ));
            }
        }
        for host in &sv.allowed_hosts {
            let plain = host == "*"
                || (!host.is_empty()
                    && host.len() <= 253
                    && host.chars().all(|c| c.is_ascii_alphanumeric() || "-.:".contains(c)));
            if !plain {
                return Err(SettingError::new(
                    "allowed_hosts",
                    host,
                    "each must be a host name or address without a port (cyclesafe.example.org, 10.0.0.5), or \"*\"",
                ));
            }
        }
        if !(1..=1_000_000).contains(&sv.max_connections) {
            return Err(SettingError::new("max_connections", sv.max_connections, "must be in [1, 1000000]"));
        }
        if !(sv.header_read_timeout.is_finite() && (0.1..=3600.0).contains(&sv.header_read_timeout)) {
            return Err(SettingError::new("header_read_timeout", sv.header_read_timeout, "must be in [0.1, 3600] s"));
        }
        if !(1..=1_000_000).contains(&sv.max_queued_jobs) {
            return Err(SettingError::new("max_queued_jobs", sv.max_queued_jobs, "must be in [1, 1000000]"));
        }
        // The names are checked against the registry of kinds when the server starts
        // (`app::jobs::kinds::named`): the settings know no kinds.
        for name in &sv.job_kinds {
            if name.is_empty() || !name.chars().all(|c| c.is_ascii_lowercase() || c == '-') {
                return Err(SettingError::new("job_kinds", format!("{name:?}"), "a kind's name, or \"all\""));
            }
        }
        if !(1..=256).contains(&sv.job_slots) {
            return Err(SettingError::new("job_slots", sv.job_slots, "must be in [1, 256]"));
        }
        if !(0.1..=86_400.0).contains(&sv.follow_interval_s) {
            return Err(SettingError::new("follow_interval_s", sv.follow_interval_s, "must be in [0.1, 86400] s"));
        }
        if !(256..=1 << 24).contains(&sv.job_memory_mib) {
            return Err(SettingError::new("job_memory_mib", sv.job_memory_mib, "must be in [256, 16777216] MiB"));
        }
        if !(1..=3600).contains(&sv.policy_probe.cpu_s) {
            return Err(SettingError::new("policy_probe.cpu_s", sv.policy_probe.cpu_s, "must be in [1, 3600] s"));
        }
        if !(16..=1 << 20).contains(&sv.policy_probe.memory_mib) {
            return Err(SettingError::new(
                "policy_probe.memory_mib",
                sv.policy_probe.memory_mib,
                "must be in [16, 1048576] MiB",
            ));
        }
        if !(0.3..=86_400.0).contains(&sv.job_lease_s) {
            return Err(SettingError::new("job_lease_s", sv.job_lease_s, "must be in [0.3, 86400]"));
        }
        Ok(())
    }
}

fn one() -> usize {
    1
}

fn follow_interval() -> f64 {
    5.0
}

fn every_kind() -> Vec<String> {
    vec!["all".into()]
}
