//! The model calls (docs/architecture.md, "Model calls under load"): the value functions,
//! the comfort model and the Q-networks as the handlers call them, each model behind its
//! queue and batcher, and the CPU gate that admits the heavier work (batch value queries,
//! pictures, jobs).

use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::batcher::{BatchError, BatchSettings, Batcher, RunBatch};
use super::error::ApiError;
use super::metrics::Metrics;
use crate::app::{Artifacts, LoadedValue, ValueFunctions};
use crate::artifact::ComfortModelMeta;
use crate::artifact::policy_artifact::LoadedPolicy;
use crate::comfort::{Classification, ComfortModel};
use crate::nav::{OBSERVATION, PolicyName, QFunction};
use crate::reach::ValueFunctionName;

/// The loaded models and their queues.
pub struct Models {
    /// The value functions (nominal, and comfort-aware when a comfort map is configured).
    pub values: ValueFunctions,
    /// The ONNX-served navigation policies (those whose value function is configured).
    pub policies: Vec<Arc<LoadedPolicy>>,
    /// The queue and batcher of each policy run, in the order of `policies`.
    policy_queues: Vec<Batcher<[f32; OBSERVATION], Vec<f32>>>,
    /// The comfort model, when the map is learned.
    pub comfort_model: Option<Arc<(ComfortModel, ComfortModelMeta)>>,
    /// The comfort model's queue and batcher.
    comfort_queue: Option<Batcher<[f32; 4], Classification>>,
}

/// One call of a policy run's Q-network on a batch of normalised observations.
fn q_network_call(policy: Arc<LoadedPolicy>, metrics: &Metrics) -> RunBatch<[f32; OBSERVATION], Vec<f32>> {
    let timer = metrics.inference.with_label_values(&[policy.meta.name.as_str()]);
    Arc::new(move |rows| {
        let x = ndarray::ArrayView2::from_shape((rows.len(), OBSERVATION), rows.as_flattened())
            .map_err(|e| e.to_string())?;
        let started = std::time::Instant::now();
        let q = policy.q.q_values(x).map_err(|e| format!("{e:#}"))?;
        timer.observe(started.elapsed().as_secs_f64());
        Ok(q.rows().into_iter().map(|r| r.to_vec()).collect())
    })
}

/// One call of the comfort model on a batch of `(dx, dv, dy, da)` samples.
fn comfort_call(model: Arc<(ComfortModel, ComfortModelMeta)>, metrics: &Metrics) -> RunBatch<[f32; 4], Classification> {
    let timer = metrics.inference.with_label_values(&["comfort_model"]);
    Arc::new(move |rows| {
        let started = std::time::Instant::now();
        let out = model.0.classify(rows).map_err(|e| e.to_string());
        timer.observe(started.elapsed().as_secs_f64());
        out
    })
}

impl Models {
    /// The verified `artifacts`, each model behind a queue of `settings` (its batcher a task
    /// of the current runtime), timed in `metrics`.
    pub fn start(artifacts: Artifacts, settings: BatchSettings, metrics: &Metrics) -> Self {
        let Artifacts { values, comfort_model, policies } = artifacts;
        let comfort_model = comfort_model.map(Arc::new);
        let policies: Vec<Arc<LoadedPolicy>> = policies.into_iter().map(Arc::new).collect();
        let policy_queues = policies
            .iter()
            .map(|p| {
                let name = crate::artifact::policy_artifact::policy_part(crate::nav::PolicyId {
                    name: p.meta.name,
                    seed: p.meta.seed,
                });
                Batcher::spawn(&name, settings, metrics, q_network_call(p.clone(), metrics))
            })
            .collect();
        let comfort_queue = comfort_model
            .as_ref()
            .map(|m| Batcher::spawn("comfort_model", settings, metrics, comfort_call(m.clone(), metrics)));
        Self { values, policies, policy_queues, comfort_model, comfort_queue }
    }

    /// The value function of a name, or `None` when not configured.
    pub fn value(&self, name: ValueFunctionName) -> Option<&LoadedValue> {
        self.values.get(name)
    }

    /// A loaded policy: the run of `seed`, or by default the run with the best validation
    /// return (the network its training kept; ties go to the lowest seed).
    pub fn policy(&self, name: PolicyName, seed: Option<u64>) -> Option<&LoadedPolicy> {
        self.policy_index(name, seed).map(|i| &*self.policies[i])
    }

    /// The index in `policies` of [`Models::policy`]'s choice.
    pub fn policy_index(&self, name: PolicyName, seed: Option<u64>) -> Option<usize> {
        let runs = self.policies.iter().filter(|p| p.meta.name == name);
        let chosen = match seed {
            Some(s) => runs.into_iter().find(|p| p.meta.seed == s).map(|p| &p.meta),
            None => crate::artifact::policy_artifact::best_run(runs.map(|p| &p.meta)),
        }?;
        self.policies.iter().position(|p| std::ptr::eq(&p.meta, chosen))
    }

    /// The Q-values of policy run `index` for normalised observations, from one model call
    /// for these and whatever else is queued for the same run.
    pub async fn q_values(&self, index: usize, rows: Vec<[f32; OBSERVATION]>) -> Result<Vec<Vec<f32>>, ApiError> {
        self.policy_queues[index].submit(rows).await.map_err(|e| batch_error("recommending actions", e))
    }

    /// The comfort model and its classifications of `rows`, from one model call for these
    /// and whatever else is queued; `None` without a comfort model.
    pub async fn classify(
        &self,
        rows: Vec<[f32; 4]>,
    ) -> Option<Result<(&(ComfortModel, ComfortModelMeta), Vec<Classification>), ApiError>> {
        let (model, queue) = (self.comfort_model.as_deref()?, self.comfort_queue.as_ref()?);
        Some(queue.submit(rows).await.map(|out| (model, out)).map_err(|e| batch_error("comfort classification", e)))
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

/// The admission's CPU-bound checks take a turn of the gate, as requests do.
impl crate::app::jobs::admission::Gate for CpuGate {
    async fn blocking<T: Send + 'static>(
        &self,
        what: &'static str,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, crate::app::jobs::admission::Refusal> {
        use crate::app::jobs::admission::Refusal;
        // The gate turns work away with 429; anything else is a failure of the work itself.
        self.run(what, work).await.map_err(|e| {
            if e.status == axum::http::StatusCode::TOO_MANY_REQUESTS {
                Refusal::Busy(e.body.detail.clone())
            } else {
                Refusal::Internal(e.body.detail.clone())
            }
        })
    }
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

    /// The turns themselves, for background jobs (which nobody waits on: they wait however
    /// long the queue).
    pub fn running(&self) -> Arc<Semaphore> {
        self.running.clone()
    }
}
