//! What the service holds: the configuration, the models (`infer.rs`), the store, the
//! limits, the metrics and who this replica is.

use std::sync::Arc;

use anyhow::{Context, Result};
use arc_swap::ArcSwap;
use tokio::sync::Notify;

use super::batcher::BatchSettings;
use super::infer::{CpuGate, Models};
use super::metrics::Metrics;
use crate::app::{ArtifactSet, Artifacts, MissingPart};
use crate::artifact::storage::ArtifactStorage;
use crate::config::Config;
use crate::nav::NavSettings;
use crate::store::Store;

/// Shared state of every handler.
pub struct AppState {
    /// The configuration the artifacts were verified against.
    pub config: Config,
    /// The artifact set served now (swapped whole by a reload; a request keeps the set it
    /// started with).
    pub served: ArcSwap<ServedSet>,
    /// One reload at a time.
    pub reloading: tokio::sync::Mutex<()>,
    /// The model queues' settings (a reloaded set gets the same).
    pub batching: BatchSettings,
    /// Navigation settings (actions, step, speeds) of the policies and the filter.
    pub nav: NavSettings,
    /// The event store.
    pub store: Store,
    /// Bounds CPU-heavy work (batch value queries, pictures, jobs) in flight.
    pub cpu: CpuGate,
    /// Prometheus metrics (shared with the request-tracking layer).
    pub metrics: Arc<Metrics>,
    /// The bearer token state-changing endpoints require (`CYCLESAFE_TOKEN`), if any.
    pub token: Option<String>,
    /// Wakes the job runner when a job is submitted.
    pub job_wake: Arc<Notify>,
    /// The import roots, resolved (`service.import_roots`, or `imports` beside the store).
    pub import_roots: crate::app::user_files::ImportRoots,
    /// This replica's id in the store (`CYCLESAFE_REPLICA`, or made up at start).
    pub replica: String,
    /// Where artifacts are shared (`artifacts.url`).
    pub storage: ArtifactStorage,
    /// Whether it started with the set it was switched to before a restart (the record of
    /// `app::sets::record_served`) rather than the live folder's.
    pub restored: bool,
    /// While the served set lacks parts: the jobs that make them, as last seen in the store
    /// (`service/partial.rs`).
    pub computing: ArcSwap<Vec<super::partial::Computing>>,
}

/// One loaded artifact set: its models behind their queues, and what it is.
pub struct ServedSet {
    /// The value functions, the comfort model and the policies, with their queues.
    pub models: Models,
    /// The set's id and members.
    pub set: ArtifactSet,
    /// What it lacks of the configured set (empty: it is complete). Only the live folder's
    /// set a server starts with can lack parts; a published set is whole.
    pub missing: Vec<MissingPart>,
}

impl ServedSet {
    /// The verified `artifacts`, each model behind a queue; `missing`, what they lack of the
    /// configured set.
    pub fn start(artifacts: Artifacts, missing: Vec<MissingPart>, settings: BatchSettings, metrics: &Metrics) -> Self {
        let set = artifacts.set();
        Self { models: Models::start(artifacts, settings, metrics), set, missing }
    }

    /// Whether it holds every part the configuration calls for.
    pub fn is_complete(&self) -> bool {
        self.missing.is_empty()
    }

    /// Whether it lacks the part `name` (`value_comfort`, `comfort_model`, `policy_ours_seed21`).
    pub fn lacks(&self, name: &str) -> bool {
        self.missing.iter().any(|m| m.name == name)
    }

    /// Whether it lacks a run of `policy`.
    pub fn lacks_runs_of(&self, policy: crate::nav::PolicyName) -> bool {
        let prefix = format!("policy_{}_", policy.as_str());
        self.missing.iter().any(|m| m.name.starts_with(&prefix))
    }

    /// The response header that says an answer came from this set.
    pub fn tag(&self) -> ServedBy {
        ServedBy(self.set.id.clone())
    }
}

/// The `x-artifact-set` header of an answer: the id of the set that gave it.
pub struct ServedBy(pub String);

/// The header's name.
pub const ARTIFACT_SET_HEADER: &str = "x-artifact-set";

impl axum::response::IntoResponseParts for ServedBy {
    type Error = std::convert::Infallible;

    fn into_response_parts(
        self,
        mut res: axum::response::ResponseParts,
    ) -> Result<axum::response::ResponseParts, Self::Error> {
        if let Ok(value) = axum::http::HeaderValue::from_str(&self.0) {
            res.headers_mut().insert(ARTIFACT_SET_HEADER, value);
        }
        Ok(res)
    }
}

/// `CYCLESAFE_REPLICA`, or `kind` (`replica`, `worker`), a hyphen and 8 random hex digits.
pub fn replica_id(kind: &str) -> String {
    match std::env::var("CYCLESAFE_REPLICA") {
        Ok(id) if !id.trim().is_empty() => id.trim().to_owned(),
        _ => format!("{kind}-{}", &uuid::Uuid::new_v4().simple().to_string()[..8]),
    }
}

/// The shared state as handlers see it.
pub type Shared = Arc<AppState>;

impl AppState {
    /// The artifact set served now: a request holds it to its end, whatever a reload swaps
    /// in meanwhile.
    pub fn current(&self) -> Arc<ServedSet> {
        self.served.load_full()
    }

    /// Loads and verifies the artifacts the configuration calls for and opens the store. The
    /// set it was switched to before a restart is loaded whole; the live folder's may lack
    /// parts (docs/architecture.md, "While the set is computed"): the nominal value function
    /// must be there, and what else is missing, or is corrupt or out of date, is served as
    /// missing (503) and listed by `/readyz` until a complete set is published.
    pub async fn load(config: Config) -> Result<Self> {
        // With a shared store, the local folder is its cache: brought up to date first.
        let storage = ArtifactStorage::open(config.artifacts.url.as_deref())?;
        let fetched = storage.pull(config.artifacts_dir(), std::path::Path::new("")).await?;
        if storage.is_shared() {
            tracing::info!("{fetched} artifact file(s) fetched from {storage:?}");
        }
        let store = Store::open(&config.store.url).await.context("opening the store")?;
        let switched = Self::recorded_switch(&config, &storage, &store).await;
        let restored = switched.is_some();
        let (artifacts, missing) = match switched {
            Some(artifacts) => (artifacts, Vec::new()),
            None => Artifacts::load_available(&config)?,
        };
        if !missing.is_empty() {
            let names: Vec<&str> = missing.iter().map(|m| m.name.as_str()).collect();
            tracing::warn!(
                "the artifacts folder lacks {} part(s) of the configured set ({}): serving the rest; what needs them \
                 answers 503 until a complete set is published (`cyclesafe precompute --jobs` makes it with this \
                 server's jobs)",
                missing.len(),
                names.join(", ")
            );
        }
        artifacts.warm()?;
        let nav = NavSettings::from_config(&config);
        let batching = &config.service.batching;
        let cpu = CpuGate::new(config.service.max_inflight_cpu, batching.queue);
        let settings = BatchSettings {
            queue: batching.queue,
            max_rows: batching.max_rows,
            max_wait: std::time::Duration::from_micros(batching.max_wait_us),
        };
        let metrics = Arc::new(Metrics::new());
        let served = ArcSwap::from_pointee(ServedSet::start(artifacts, missing, settings, &metrics));
        let token = super::auth::token_from_env()?;
        let import_roots = crate::app::user_files::ImportRoots::from_config(&config);
        Ok(Self {
            config,
            served,
            reloading: tokio::sync::Mutex::new(()),
            batching: settings,
            nav,
            store,
            cpu,
            metrics,
            token,
            job_wake: Arc::new(Notify::new()),
            import_roots,
            replica: replica_id("replica"),
            storage,
            restored,
            computing: ArcSwap::from_pointee(Vec::new()),
        })
    }

    /// The set this process was switched to before it restarted, loaded, while no set was
    /// published since the switch; `None` (the live folder's set is served) when there is
    /// none, or when that set cannot be had now (said in the log). The live folder's set is
    /// not loaded first: a restart holds one set.
    async fn recorded_switch(config: &Config, storage: &ArtifactStorage, store: &Store) -> Option<Artifacts> {
        use crate::app::sets;
        let newest = match crate::store::artifact_sets::newest(store).await {
            Ok(newest) => newest.map(|s| s.id),
            Err(e) => {
                tracing::warn!("cannot read the published sets; serving the live folder: {e}");
                return None;
            }
        };
        let id = match sets::recorded_served(config, newest.as_deref()) {
            Ok(Some(id)) => id,
            Ok(None) => return None,
            Err(e) => {
                tracing::warn!("the record of the served set is unreadable; serving the live folder: {e:#}");
                return None;
            }
        };
        let loaded = async {
            let set_config = sets::config_of(config, &id)?;
            storage.pull(set_config.artifacts_dir(), &sets::relative(&id)).await?;
            let artifacts = tokio::task::spawn_blocking(move || Artifacts::load(&set_config, None)).await??;
            anyhow::ensure!(artifacts.set().id == id, "its files make set {} instead", artifacts.set().id);
            anyhow::Ok(artifacts)
        };
        match loaded.await {
            Ok(artifacts) => {
                tracing::info!(set = %id, "serving the artifact set this replica was switched to before it restarted");
                Some(artifacts)
            }
            Err(e) => {
                tracing::warn!(set = %id, "cannot serve the set this replica was switched to; serving the live folder's: {e:#}");
                None
            }
        }
    }
}
