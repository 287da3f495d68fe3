//! What jobs do (docs/architecture.md, "Jobs"): the kinds ([`kinds`], one file each),
//! admitted by one admission ([`admission`]) and run by the runner of `jobs::runner` in a
//! server or a worker. The training bodies call the same functions as `cyclesafe
//! precompute`, and each shares what it made through the artifact storage.

pub mod admission;
pub mod evaluate;
mod fields;
pub mod import;
pub mod kinds;
pub mod memory;
pub mod solve_value;
pub mod sweep;
pub mod train_comfort;
pub mod train_policy;
mod training;

pub use kinds::{JobKind, JobSpec, KIND_NAMES, KINDS, Kind};
pub use sweep::stages;
pub use training::{TrainingWork, job_child};

use std::future::Future;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;

use super::ValueFunctions;
use crate::artifact::policy_artifact::LoadedPolicy;
use crate::artifact::storage::ArtifactStorage;
use crate::config::Config;
use crate::jobs::runner::{Bodies, Lease, Outcome};
use crate::jobs::{Job, NamedConfiguration, Standing};
use crate::nav::NavSettings;
use crate::store::Store;
use crate::store::events::{self, StoredEvent};
use crate::store::splits::Split;

/// What a serving replica lends its jobs: the artifact set it serves now and its CPU
/// budget, so that an evaluation scores exactly what the replica answers with.
pub trait Serving: Send + Sync + 'static {
    /// The set served now, held by the job to its end whatever a reload swaps in.
    fn current(&self) -> Arc<dyn ServedArtifacts>;
    /// The navigation settings.
    fn nav(&self) -> &NavSettings;
    /// The CPU budget shared with the requests.
    fn cpu(&self) -> Arc<Semaphore>;
}

/// One artifact set as a replica serves it.
pub trait ServedArtifacts: Send + Sync + 'static {
    /// The value functions.
    fn values(&self) -> &ValueFunctions;
    /// The policy runs.
    fn policies(&self) -> Vec<&LoadedPolicy>;
    /// The id of the artifact set.
    fn artifact_set(&self) -> &str;
    /// The parts of the configured set it lacks, by name (empty: it is complete).
    fn missing(&self) -> Vec<&str>;
}

/// What the bodies share: the configuration, the store, the artifact storage, and in a
/// server, what it serves.
pub struct JobEnv {
    /// The process's configuration (a job's configuration overrides are laid over it).
    pub config: Config,
    /// The store the queue and the events are in.
    pub store: Store,
    /// Where artifacts are shared.
    pub storage: ArtifactStorage,
    /// The import roots, resolved (`service.import_roots`), which open the files jobs name.
    pub import_roots: crate::app::user_files::ImportRoots,
    /// What a serving replica serves (none in a worker).
    pub serving: Option<Arc<dyn Serving>>,
}

/// The bodies of every kind over one environment.
pub struct JobBodies(pub Arc<JobEnv>);

impl Bodies for JobBodies {
    fn run(&self, job: Job, lease: Lease) -> Pin<Box<dyn Future<Output = Outcome> + Send>> {
        let env = self.0.clone();
        match JobSpec::of(&job) {
            Ok(spec) => spec.run(env, lease, job),
            Err(e) => Box::pin(async move { Err(format!("cannot run: {e}")) }),
        }
    }
}

/// The sections a job's configuration may set: the model's. The process's own (`service`,
/// `store`, `artifacts`, `data`, `generator`) are the operator's, not a request's.
pub const JOB_SECTIONS: [&str; 6] = ["dynamics", "reachability", "comfort", "navigation", "dqn", "evaluation"];

/// The configuration of a job: the process's with the job's overrides (and training
/// budget) laid over it, its artifacts in a folder of their own below the process's,
/// `configurations/<first 12 hex digits of the sha256 of the overrides>`; and that folder
/// relative to the root of the artifacts.
pub fn configured(
    base: &Config,
    configuration: Option<&NamedConfiguration>,
    budget: Option<u64>,
) -> Result<(Config, PathBuf), String> {
    let mut set = configuration.map(|c| c.set.clone()).unwrap_or_default();
    if let Some(key) = set.keys().find(|k| !JOB_SECTIONS.contains(&k.split('.').next().unwrap_or(""))) {
        return Err(format!(
            "key `{key}`: a job's configuration may set keys of the model's sections only ({})",
            JOB_SECTIONS.join(", ")
        ));
    }
    if let Some(steps) = budget {
        // The budget replaces the configuration's own `dqn.max_steps`, which must still be
        // a value it could hold (the same request without the budget would be refused).
        if set.contains_key("dqn.max_steps") {
            let given = NamedConfiguration { name: String::new(), set: set.clone() }.overrides();
            let refs: Vec<&str> = given.iter().map(String::as_str).collect();
            base.with_overrides(&refs).map_err(|e| format!("configuration: {e}"))?;
        }
        set.insert("dqn.max_steps".into(), steps.into());
    }
    if set.is_empty() {
        return Ok((base.clone(), PathBuf::new()));
    }
    let named = NamedConfiguration { name: String::new(), set };
    let key = serde_json::to_string(&named.set).expect("overrides serialise");
    let hash = crate::artifact::sha256_hex(key.as_bytes());
    let relative = Path::new("configurations").join(&hash[..12]);
    let mut overrides = named.overrides();
    let dir = base.artifacts_dir().join(&relative);
    overrides.push(format!("artifacts.dir={}", toml::Value::String(dir.display().to_string())));
    let refs: Vec<&str> = overrides.iter().map(String::as_str).collect();
    let config = base.with_overrides(&refs).map_err(|e| format!("configuration {key}: {e}"))?;
    Ok((config, relative))
}

/// How long a job body waits for a store that is away (a restart) before it fails.
pub const STORE_PATIENCE: Duration = Duration::from_secs(60);

/// The train, validation and test events of the store (waiting out a restart of it).
pub async fn load_splits(store: &Store) -> anyhow::Result<[Vec<StoredEvent>; 3]> {
    let load =
        |split| crate::store::retrying("loading the events", STORE_PATIENCE, move || events::load_split(store, split));
    Ok([load(Split::Train).await?, load(Split::Validation).await?, load(Split::Test).await?])
}

/// Reports a job's progress from blocking work at most every `every`, and says whether to
/// stop (the lease's standing, current as of the last report or renewal).
struct Throttled {
    lease: Lease,
    handle: tokio::runtime::Handle,
    every: Duration,
    last: Mutex<Option<Instant>>,
}

impl Throttled {
    /// For work whose reports are its safe points (between policies): every one asks the
    /// store, so that a cancellation is seen at the next safe point.
    fn every(lease: &Lease, every: Duration) -> Self {
        Self { lease: lease.clone(), handle: tokio::runtime::Handle::current(), every, last: Mutex::new(None) }
    }

    fn report(&self, progress: f64, message: impl FnOnce() -> String) {
        let mut last = self.last.lock().expect("no panic while holding the lock");
        if last.is_some_and(|t| t.elapsed() < self.every) {
            return;
        }
        *last = Some(Instant::now());
        drop(last);
        let _ = self.handle.block_on(self.lease.progress(progress.clamp(0.0, 0.99), &message()));
    }

    fn stop(&self) -> bool {
        self.lease.standing() != Standing::Held
    }
}

/// The largest training budget a job may ask for [environment steps] (the default profile's
/// runs take 200 000).
pub const MAX_BUDGET: u64 = 100_000_000;

/// Whether what a training job needs in memory fits the process's budget; `field` is blamed.
fn fits(base: &Config, config: &Config, work: TrainingWork, field: &'static str) -> Result<(), (&'static str, String)> {
    memory::within_budget(base, "the job", work.memory_bytes(config)).map_err(|e| (field, e))
}

/// Whether `spec` makes artifacts of the process's own configuration, in the live folder
/// (those a partial set lacks): a solve, a comfort model, a run not on a budget, or a sweep,
/// none with a configuration of its own.
pub fn makes_live_artifacts(spec: &JobSpec) -> bool {
    match spec {
        JobSpec::SolveValue(s) => s.configuration.is_none(),
        JobSpec::TrainComfort(t) => t.configuration.is_none(),
        JobSpec::TrainPolicy(t) => t.configuration.is_none() && t.budget.is_none(),
        JobSpec::Sweep(s) => s.configurations.is_empty(),
        _ => false,
    }
}

/// Refuses `what` when `config` has no comfort map (so no comfort value function).
fn needs_comfort(config: &Config, what: &str) -> Result<(), String> {
    if config.comfort.map == crate::comfort::ComfortMapSource::None {
        Err(format!("{what} needs the comfort value function, and comfort.map is \"none\""))
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::nav::PolicyName;
    use crate::reach::ValueFunctionName;

    fn check(base: &Config, spec: &JobSpec) -> Result<(), (&'static str, String)> {
        spec.check(base)
    }

    fn named(pairs: &[(&str, serde_json::Value)]) -> NamedConfiguration {
        let set: BTreeMap<String, serde_json::Value> =
            pairs.iter().map(|(k, v)| ((*k).to_owned(), v.clone())).collect();
        NamedConfiguration { name: "x".into(), set }
    }

    #[test]
    fn a_configuration_gets_its_own_folder_named_by_its_overrides() {
        let base = Config::quick();
        let (same, relative) = configured(&base, None, None).unwrap();
        assert_eq!((same, relative), (base.clone(), PathBuf::new()), "no overrides: the process's configuration");
        let wide = named(&[("dynamics.cyclist_startled.lateral_velocity", serde_json::json!([-2.0, 2.0]))]);
        let (config, relative) = configured(&base, Some(&wide), None).unwrap();
        assert_eq!(config.dynamics.cyclist_startled.lateral_velocity, crate::reach::sets::Interval::from([-2.0, 2.0]));
        assert!(relative.starts_with("configurations") && relative.iter().count() == 2, "{relative:?}");
        assert_eq!(config.artifacts_dir(), base.artifacts_dir().join(&relative));
        // The folder depends on the overrides only: the same set under another name shares it.
        let renamed = NamedConfiguration { name: "other".into(), ..wide.clone() };
        assert_eq!(configured(&base, Some(&renamed), None).unwrap().1, relative);
        let narrow = named(&[("dynamics.cyclist_startled.lateral_velocity", serde_json::json!([-1.5, 1.5]))]);
        assert_ne!(configured(&base, Some(&narrow), None).unwrap().1, relative);
        // A budget is part of the configuration.
        let (budgeted, other) = configured(&base, Some(&wide), Some(1234)).unwrap();
        assert_eq!(budgeted.dqn.max_steps, 1234);
        assert_ne!(other, relative);
        // The budget replaces the configuration's `dqn.max_steps`, which must still be one.
        let steps = |v: serde_json::Value| configured(&base, Some(&named(&[("dqn.max_steps", v)])), Some(9));
        assert_eq!(steps(serde_json::json!(5)).unwrap().0.dqn.max_steps, 9);
        assert!(steps(serde_json::json!({})).unwrap_err().contains("dqn.max_steps"));
        assert!(steps(serde_json::json!(0)).unwrap_err().contains("dqn.max_steps"));
    }

    #[test]
    fn jobs_are_checked_like_the_command_line_checks_its_settings() {
        let base = Config::quick();
        let bad = named(&[("dqn.gamma", serde_json::json!(1.5))]);
        let sweep = |seeds: Vec<u64>, configurations: BTreeMap<String, BTreeMap<String, serde_json::Value>>| {
            JobSpec::from(sweep::Sweep { policies: vec![PolicyName::Fisac19, PolicyName::Ours], seeds, configurations })
        };
        let (field, message) = check(&base, &sweep(vec![1], [("bad".into(), bad.set.clone())].into())).unwrap_err();
        assert_eq!(field, "configurations");
        assert!(message.contains("bad") && message.contains("dqn.gamma"), "{message}");
        // Repeats count once.
        let repeated = sweep(vec![3, 1, 3], BTreeMap::new()).normalized();
        assert!(matches!(repeated, JobSpec::Sweep(sweep::Sweep { ref seeds, .. }) if seeds == &[3, 1]));
        assert_eq!(check(&base, &sweep(vec![], BTreeMap::new())).unwrap_err().0, "seeds");
        assert!(check(&base, &sweep(vec![1, 2], BTreeMap::new())).is_ok());
        let train = |budget| {
            JobSpec::from(train_policy::TrainPolicy { policy: PolicyName::Ours, seed: 1, budget, configuration: None })
        };
        assert_eq!(check(&base, &train(Some(0))).unwrap_err().0, "budget");
        assert_eq!(check(&base, &train(Some(MAX_BUDGET + 1))).unwrap_err().0, "budget");
        assert!(check(&base, &train(Some(10))).is_ok());
        // Without a comfort map there is no comfort value function to reward `ours` with.
        let no_map = base.with_overrides(&["comfort.map=\"none\""]).unwrap();
        let (field, message) = check(&no_map, &train(None)).unwrap_err();
        assert_eq!(field, "policy");
        assert!(message.contains("comfort.map"), "{message}");
        let solve =
            JobSpec::from(solve_value::SolveValue { function: ValueFunctionName::Comfort, configuration: None });
        assert_eq!(check(&no_map, &solve).unwrap_err().0, "function");
        // Users' policies: valid names, and not with a sweep (whose runs alone are scored).
        let evaluate = |sweep: Option<&str>, name: &str| {
            JobSpec::from(evaluate::Evaluate {
                scored_by: None,
                sweep: sweep.map(str::to_owned),
                policies: [(name.to_owned(), "p.onnx".to_owned())].into(),
            })
        };
        assert!(check(&base, &evaluate(None, "mine")).is_ok());
        let (field, message) = check(&base, &evaluate(None, "ours")).unwrap_err();
        assert_eq!(field, "policies");
        assert!(message.contains("built-in"), "{message}");
        assert_eq!(check(&base, &evaluate(None, "Not A Name")).unwrap_err().0, "policies");
        assert_eq!(
            check(&base, &evaluate(Some("0b8f6c1e-0000-4000-8000-000000000000"), "mine")).unwrap_err().0,
            "policies"
        );
    }
}
