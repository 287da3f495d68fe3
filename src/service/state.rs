//! What the service holds: the verified artifacts, the store, limits and metrics.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore};

use super::batcher::{BatchError, BatchSettings, Batcher, RunBatch};
use super::error::ApiError;
use super::metrics::Metrics;
use crate::app::ArtifactSet;
use crate::app::{Artifacts, LoadedValue, ValueFunctions};
use crate::artifact::ComfortModelMeta;
use crate::artifact::policy_artifact::LoadedPolicy;
use crate::comfort::{Classification, ComfortModel};
use crate::config::Config;
use crate::nav::{NavSettings, OBSERVATION, PolicyName, QFunction};
use crate::reach::ValueFunctionName;
use crate::store::Store;
use crate::store::jobs::Claimant;

/// Shared state of every handler.
pub struct AppState {
    /// The configuration the artifacts were verified against.
    pub config: Config,
    /// The value functions (nominal, and comfort-aware when a comfort map is configured).
    pub values: ValueFunctions,
    /// The ONNX-served navigation policies (those whose value function is configured).
    pub policies: Vec<Arc<LoadedPolicy>>,
    /// The queue and batcher of each policy run, in the order of `policies`.
    pub policy_queues: Vec<Batcher<[f32; OBSERVATION], Vec<f32>>>,
    /// Navigation settings (actions, step, speeds) of the policies and the filter.
    pub nav: NavSettings,
    /// The comfort model, when the map is learned.
    pub comfort_model: Option<Arc<(ComfortModel, ComfortModelMeta)>>,
    /// The comfort model's queue and batcher.
    pub comfort_queue: Option<Batcher<[f32; 4], Classification>>,
    /// The event store.
    pub store: Store,
    /// Bounds CPU-heavy work (batch value queries, pictures, jobs) in flight.
    pub cpu: CpuGate,
    /// Prometheus metrics.
    pub metrics: Metrics,
    /// The bearer token state-changing endpoints require (`CYCLESAFE_TOKEN`), if any.
    pub token: Option<String>,
    /// Wakes the job runner when a job is submitted.
    pub job_wake: Arc<Notify>,
    /// The import roots, resolved (`service.import_roots`, or the store's directory).
    pub import_roots: Vec<std::path::PathBuf>,
    /// This replica's id in the store (`CYCLESAFE_REPLICA`, or made up at start).
    pub replica: String,
    /// The artifact set it serves.
    pub artifact_set: ArtifactSet,
}

/// `CYCLESAFE_REPLICA`, or `replica-` and 8 random hex digits.
fn replica_id() -> String {
    match std::env::var("CYCLESAFE_REPLICA") {
        Ok(id) if !id.trim().is_empty() => id.trim().to_owned(),
        _ => format!("replica-{}", &uuid::Uuid::new_v4().simple().to_string()[..8]),
    }
}

/// The shared state as handlers see it.
pub type Shared = Arc<AppState>;

/// The configured import roots with symlinks resolved (those that exist), or the store's
/// directory.
fn import_roots(config: &Config) -> Vec<std::path::PathBuf> {
    let store_dir = config.store.url.sqlite_path().and_then(Path::parent).map(Path::to_path_buf).unwrap_or_default();
    let configured: Vec<std::path::PathBuf> = if config.service.import_roots.is_empty() {
        vec![if store_dir.as_os_str().is_empty() { ".".into() } else { store_dir }]
    } else {
        config.service.import_roots.iter().map(Into::into).collect()
    };
    configured
        .iter()
        .filter_map(|r| match r.canonicalize() {
            Ok(c) => Some(c),
            Err(e) => {
                tracing::warn!("import root {} is not usable: {e}", r.display());
                None
            }
        })
        .collect()
}

/// Admits CPU-heavy requests: `service.max_inflight_cpu` run at once, up to
/// `service.batching.queue` more wait their turn, beyond that 429.
pub struct CpuGate {
    running: Arc<Semaphore>,
    admitted: Arc<Semaphore>,
}

/// A turn on the CPU: held while the work runs.
pub struct CpuPermit {
    _running: OwnedSemaphorePermit,
    _admitted: Option<OwnedSemaphorePermit>,
}

impl CpuGate {
    /// `running` at once, `queue` more waiting.
    pub fn new(running: usize, queue: usize) -> Self {
        Self { running: Arc::new(Semaphore::new(running)), admitted: Arc::new(Semaphore::new(running + queue)) }
    }

    /// Waits for a turn, or 429 when the queue is full.
    pub async fn enter(&self) -> Result<CpuPermit, ApiError> {
        let admitted = self.admitted.clone().try_acquire_owned().map_err(|_| ApiError::overloaded())?;
        let running = self.running.clone().acquire_owned().await.map_err(|e| ApiError::internal("the CPU gate", e))?;
        Ok(CpuPermit { _running: running, _admitted: Some(admitted) })
    }

    /// Runs `work` on the blocking pool once it has a turn (429 when the queue is full);
    /// `what` names it in the error if it panics.
    pub async fn run<T: Send + 'static>(
        &self,
        what: &'static str,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, ApiError> {
        let permit = self.enter().await?;
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            work()
        })
        .await
        .map_err(|e| ApiError::internal(what, e))
    }

    /// Waits for a turn however long the queue (background jobs, which nobody waits on).
    pub async fn wait(&self) -> Result<CpuPermit, tokio::sync::AcquireError> {
        Ok(CpuPermit { _running: self.running.clone().acquire_owned().await?, _admitted: None })
    }
}

/// A model queue's refusal or failure as an API error.
pub fn batch_error(what: &str, e: BatchError) -> ApiError {
    match e {
        BatchError::Full { .. } => ApiError::overloaded(),
        BatchError::Stopped { .. } => ApiError::unavailable(e.to_string()),
        BatchError::Failed(m) => ApiError::internal(what, m),
    }
}

/// `path` with symlinks resolved, if it lies below one of `roots`.
pub fn below_roots(path: &Path, roots: &[std::path::PathBuf]) -> Option<std::path::PathBuf> {
    let resolved = path.canonicalize().ok()?;
    roots.iter().any(|r| resolved.starts_with(r)).then_some(resolved)
}

impl AppState {
    /// Loads and verifies every artifact the configuration calls for and opens the store;
    /// any missing, corrupt or mismatched artifact is an error that says how to fix it.
    pub async fn load(config: Config) -> Result<Self> {
        let (Artifacts { values, comfort_model, policies }, artifact_set) = {
            let artifacts = Artifacts::load(&config, None)?;
            artifacts.warm()?;
            let set = artifacts.set();
            (artifacts, set)
        };
        let comfort_model = comfort_model.map(Arc::new);
        let policies: Vec<Arc<LoadedPolicy>> = policies.into_iter().map(Arc::new).collect();
        let nav = NavSettings::from_config(&config);
        let store = Store::open(&config.store.url).await.context("opening the store")?;
        let batching = &config.service.batching;
        let cpu = CpuGate::new(config.service.max_inflight_cpu, batching.queue);
        let settings = BatchSettings {
            queue: batching.queue,
            max_rows: batching.max_rows,
            max_wait: std::time::Duration::from_micros(batching.max_wait_us),
        };
        let metrics = Metrics::new();
        let policy_queues = policies
            .iter()
            .map(|p| {
                let name = format!("policy_{}_seed{}", p.meta.name.as_str(), p.meta.seed);
                let timer = metrics.inference.with_label_values(&[p.meta.name.as_str()]);
                let p = p.clone();
                let run: RunBatch<[f32; OBSERVATION], Vec<f32>> = Arc::new(move |rows| {
                    let x = ndarray::ArrayView2::from_shape((rows.len(), OBSERVATION), rows.as_flattened())
                        .map_err(|e| e.to_string())?;
                    let started = std::time::Instant::now();
                    let q = p.q.q_values(x).map_err(|e| format!("{e:#}"))?;
                    timer.observe(started.elapsed().as_secs_f64());
                    Ok(q.rows().into_iter().map(|r| r.to_vec()).collect())
                });
                Batcher::spawn(&name, settings, &metrics, run)
            })
            .collect();
        let comfort_queue = match &comfort_model {
            Some(m) => {
                let m = m.clone();
                let timer = metrics.inference.with_label_values(&["comfort_model"]);
                let run: RunBatch<[f32; 4], Classification> = Arc::new(move |rows| {
                    let started = std::time::Instant::now();
                    let out = m.0.classify(rows).map_err(|e| e.to_string());
                    timer.observe(started.elapsed().as_secs_f64());
                    out
                });
                Some(Batcher::spawn("comfort_model", settings, &metrics, run))
            }
            None => None,
        };
        let token = super::auth::token_from_env()?;
        let import_roots = import_roots(&config);
        Ok(Self {
            config,
            values,
            policies,
            policy_queues,
            nav,
            comfort_model,
            comfort_queue,
            store,
            cpu,
            metrics,
            token,
            job_wake: Arc::new(Notify::new()),
            import_roots,
            replica: replica_id(),
            artifact_set,
        })
    }

    /// How this replica claims jobs.
    pub fn claimant(&self) -> Claimant<'_> {
        Claimant {
            replica: &self.replica,
            artifact_set: &self.artifact_set.id,
            lease_s: self.config.service.job_lease_s,
        }
    }

    /// A loaded policy: the run of `seed`, or by default the run with the best validation
    /// return (the network its training kept; ties go to the lowest seed).
    pub fn policy(&self, name: PolicyName, seed: Option<u64>) -> Option<&LoadedPolicy> {
        self.policy_index(name, seed).map(|i| &*self.policies[i])
    }

    /// The index in `policies` (and `policy_queues`) of [`AppState::policy`]'s choice.
    pub fn policy_index(&self, name: PolicyName, seed: Option<u64>) -> Option<usize> {
        let runs = self.policies.iter().filter(|p| p.meta.name == name);
        let chosen = match seed {
            Some(s) => runs.into_iter().find(|p| p.meta.seed == s).map(|p| &p.meta),
            None => crate::artifact::policy_artifact::best_run(runs.map(|p| &p.meta)),
        }?;
        self.policies.iter().position(|p| std::ptr::eq(&p.meta, chosen))
    }

    /// The value function of a name, or `None` when not configured.
    pub fn value(&self, name: ValueFunctionName) -> Option<&LoadedValue> {
        self.values.get(name)
    }
}
