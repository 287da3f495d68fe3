//! What the service holds: the verified artifacts, the store, limits and metrics.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use tokio::sync::{Notify, Semaphore};

use super::metrics::Metrics;
use crate::artifact::policy_artifact::{LoadedPolicy, load_policy};
use crate::artifact::{self, ComfortModelMeta, ValueFunctionMeta};
use crate::comfort::ComfortModel;
use crate::config::{ComfortMapSource, Config, ValueFunctionName};
use crate::nav::{NavSettings, PolicyId, PolicyName, training_seeds};
use crate::reach::sets::InputBox;
use crate::reach::{ReachProblem, ValueFunction};
use crate::store::Store;

/// A loaded value function with its sidecar.
pub struct LoadedValue {
    /// The function.
    pub value: ValueFunction,
    /// Its sidecar.
    pub meta: ValueFunctionMeta,
}

/// Shared state of every handler.
pub struct AppState {
    /// The configuration the artifacts were verified against.
    pub config: Config,
    /// The nominal value function.
    pub nominal: LoadedValue,
    /// The comfort-aware value function, when a comfort map is configured.
    pub comfort: Option<LoadedValue>,
    /// The ONNX-served navigation policies (those whose value function is configured).
    pub policies: Vec<LoadedPolicy>,
    /// Navigation settings (actions, step, speeds) of the policies and the filter.
    pub nav: NavSettings,
    /// The comfort model, when the map is learned.
    pub comfort_model: Option<(ComfortModel, ComfortModelMeta)>,
    /// The vehicle's control box (for the optimal safe control).
    pub vehicle: InputBox,
    /// The event store.
    pub store: Store,
    /// Bounds CPU-heavy work in flight; beyond it requests get 429.
    pub cpu: Arc<Semaphore>,
    /// Prometheus metrics.
    pub metrics: Metrics,
    /// The bearer token state-changing endpoints require (`CYCLESAFE_TOKEN`), if any.
    pub token: Option<String>,
    /// Wakes the job runner when a job is submitted.
    pub job_wake: Arc<Notify>,
}

/// The shared state as handlers see it.
pub type Shared = Arc<AppState>;

impl AppState {
    /// Loads and verifies every artifact the configuration calls for and opens the store;
    /// any missing, corrupt or mismatched artifact is an error that says how to fix it.
    pub async fn load(config: Config) -> Result<Self> {
        let dir = config.artifacts_dir().to_owned();
        let load = |name: ValueFunctionName| -> Result<LoadedValue> {
            let (value, meta) = artifact::load_value_function(&dir, name, &config)
                .with_context(|| format!("loading the {} value function", name.as_str()))?;
            Ok(LoadedValue { value, meta })
        };
        let nominal = load(ValueFunctionName::Nominal)?;
        let comfort =
            if config.comfort.map == ComfortMapSource::None { None } else { Some(load(ValueFunctionName::Comfort)?) };
        let comfort_model = if config.comfort.map == ComfortMapSource::Learned {
            let (model, meta) = artifact::load_comfort_model(&dir, &config).context("loading the comfort model")?;
            if let Some(c) = &comfort {
                anyhow::ensure!(
                    c.meta.comfort_model_sha256.as_deref() == Some(meta.onnx_sha256.as_str()),
                    "the comfort value function was made with another comfort model; run `cyclesafe precompute`"
                );
            }
            // Warm the session.
            model.classify(&[[10.0, -2.0, 1.0, 0.0]]).context("warming the comfort model")?;
            Some((model, meta))
        } else {
            None
        };
        let mut policies = Vec::new();
        for name in PolicyName::ALL {
            let value = match name.value_function() {
                ValueFunctionName::Nominal => Some(&nominal),
                ValueFunctionName::Comfort => comfort.as_ref(),
            };
            let Some(value) = value else { continue };
            for seed in training_seeds(&config.dqn) {
                let policy = load_policy(&dir, PolicyId { name, seed }, &config, &value.meta.npy_sha256, None)
                    .with_context(|| format!("loading the {} policy, seed {seed}", name.as_str()))?;
                // Warm the session.
                policy
                    .q
                    .run(ndarray::Array2::<f32>::zeros((1, crate::nav::OBSERVATION)).view())
                    .context("warming a policy")?;
                policies.push(policy);
            }
        }
        let nav = NavSettings::from_config(&config);
        let store = Store::open(Path::new(&config.store.path)).await.context("opening the store")?;
        let vehicle = ReachProblem::from_config(&config).vehicle;
        let cpu = Arc::new(Semaphore::new(config.service.max_inflight_cpu));
        let token = std::env::var("CYCLESAFE_TOKEN").ok().filter(|t| !t.is_empty());
        Ok(Self {
            config,
            nominal,
            comfort,
            policies,
            nav,
            comfort_model,
            vehicle,
            store,
            cpu,
            metrics: Metrics::new(),
            token,
            job_wake: Arc::new(Notify::new()),
        })
    }

    /// A loaded policy: the run of `seed`, or by default the run with the best validation
    /// return (the network its training kept; ties go to the lowest seed).
    pub fn policy(&self, name: PolicyName, seed: Option<u64>) -> Option<&LoadedPolicy> {
        let runs = self.policies.iter().filter(|p| p.meta.name == name);
        match seed {
            Some(s) => runs.into_iter().find(|p| p.meta.seed == s),
            None => runs.fold(None, |best: Option<&LoadedPolicy>, p| match best {
                Some(b) if b.meta.training.best_validation_return >= p.meta.training.best_validation_return => Some(b),
                _ => Some(p),
            }),
        }
    }

    /// The value function of a name, or `None` when not configured.
    pub fn value(&self, name: ValueFunctionName) -> Option<&LoadedValue> {
        match name {
            ValueFunctionName::Nominal => Some(&self.nominal),
            ValueFunctionName::Comfort => self.comfort.as_ref(),
        }
    }
}
