//! The training bodies: `solve-value`, `train-comfort` and `train-policy`. Each fetches
//! its configuration's artifacts from the shared storage, makes what is missing or out of
//! date (what is up to date is kept: the job is then done at once) with the functions that
//! `cyclesafe precompute` runs for the same jobs in-process, and shares what it made.
//!
//! The making runs in a child process of this binary (`cyclesafe job-child`, `app::child`)
//! limited to `service.job_memory_mib`: a job that needs more memory than that fails, and
//! the server or worker that runs it goes on. Stopping (cancellation, a lost lease, a
//! shutdown) is relayed to the child, which stops at the solver's and the trainer's safe
//! points; nothing half-made is written.

use std::io::{BufRead as _, Write as _};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::{JobEnv, configured, memory};
use crate::app::child::{self, ChildEnd, ChildError, ChildLine, Limits};
use crate::app::policies::{RunToTrain, TrainingSets, ensure_policy};
use crate::app::precompute::{Upto, ensure_values};
use crate::app::progress::Progress;
use crate::artifact::short;
use crate::config::Config;
use crate::jobs::runner::{JobEnd, Lease, Outcome};
use crate::jobs::{NamedConfiguration, Standing};
use crate::nav::{PolicyId, PolicyName};
use crate::store::events::StoredEvent;

/// What a training job's child makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainingWork {
    /// The value functions (and comfort model) up to this one.
    Values(Upto),
    /// One DQN run (after the value function it is rewarded with).
    Policy(PolicyName, u64),
}

/// What the parent hands its child.
#[derive(Serialize, Deserialize)]
struct ChildRequest {
    config: Config,
    work: TrainingWork,
}

/// What a training body's progress messages say of a precompute step (and its fraction of
/// the work, when it has one).
fn describe(p: &Progress<'_>) -> Option<(f64, String)> {
    match p {
        Progress::Solving { name, step, steps, time, change } => Some((
            *step as f64 / (*steps).max(1) as f64,
            format!(
                "solving the {} value function: {time:.1} s of horizon{}",
                name.as_str(),
                change.map_or(String::new(), |c| format!(", last change {c:.2e} m"))
            ),
        )),
        Progress::ComfortEpoch { epoch, epochs, .. } => {
            Some((*epoch as f64 / (*epochs).max(1) as f64, "training the comfort model".into()))
        }
        Progress::TrainingStep { id, step, steps, .. } => Some((
            *step as f64 / (*steps).max(1) as f64,
            format!("training {} seed {}: step {step} of {steps}", id.name.as_str(), id.seed),
        )),
        _ => None,
    }
}

impl TrainingWork {
    /// What it needs in memory under `config` [bytes] (`memory`).
    pub fn memory_bytes(self, config: &Config) -> u64 {
        match self {
            Self::Values(upto) => memory::values(config, upto),
            Self::Policy(policy, _) => memory::policy(config, policy),
        }
    }

    /// Does the work (blocking): the precompute functions, reporting progress and stopping
    /// at their safe points once `stop` says so.
    fn run(
        self,
        config: &Config,
        splits: &[Vec<StoredEvent>; 3],
        report: &(dyn Fn(f64, String) + Sync),
        stop: &(dyn Fn() -> bool + Sync),
    ) -> anyhow::Result<serde_json::Value> {
        let progress = |p: Progress<'_>| {
            if let Some((f, m)) = describe(&p) {
                report(f, m);
            }
        };
        match self {
            Self::Values(upto) => {
                let values = ensure_values(config, splits, upto, false, &progress, stop)?;
                let dir = config.artifacts_dir();
                let mut made = vec![(
                    "value_nominal".to_owned(),
                    crate::artifact::read_meta(dir, crate::reach::ValueFunctionName::Nominal)?.npy_sha256,
                )];
                if values.comfort.is_some() {
                    let meta = crate::artifact::read_meta(dir, crate::reach::ValueFunctionName::Comfort)?;
                    made.push(("value_comfort".into(), meta.npy_sha256));
                }
                if upto >= Upto::ComfortModel
                    && let Ok(meta) = crate::artifact::comfort_artifact::read_comfort_meta(dir)
                {
                    made.push(("comfort_model".into(), meta.onnx_sha256));
                }
                Ok(serde_json::to_value(made.into_iter().collect::<std::collections::BTreeMap<_, _>>())?)
            }
            Self::Policy(policy, seed) => {
                let values = ensure_values(config, splits, Upto::for_policy(policy), false, &progress, stop)?;
                let sets = TrainingSets::new(config, splits)?;
                let run =
                    RunToTrain { id: PolicyId { name: policy, seed }, value: values.for_policy(policy)?, slot: 0 };
                let meta = ensure_policy(config, &sets, run, false, &progress, stop)?;
                Ok(serde_json::json!({
                    "onnx_sha256": meta.onnx_sha256,
                    "best_validation_return": meta.training.best_validation_return,
                }))
            }
        }
    }
}

/// Runs `work` in a child with the job's configuration, between a download of its artifacts
/// and an upload of what it made. `Ok(None)`: stopped when asked.
async fn with_artifacts(
    env: &JobEnv,
    lease: &Lease,
    configuration: Option<&NamedConfiguration>,
    budget: Option<u64>,
    work: TrainingWork,
) -> Result<Option<(serde_json::Value, Config)>, JobFailure> {
    let (config, relative) = configured(&env.config, configuration, budget)?;
    let dir = config.artifacts_dir().to_owned();
    env.storage.pull(&dir, &relative).await.map_err(|e| e.to_string())?;
    lease.progress(0.0, "starting").await;
    let budget = env.config.service.job_memory_mib;
    let limits = Limits::job(&env.config);
    let request = serde_json::to_value(ChildRequest { config: config.clone(), work }).map_err(|e| e.to_string())?;
    let relay = lease.clone();
    let progress = move |p: f64, message: String| {
        let lease = relay.clone();
        async move {
            lease.progress(p.clamp(0.0, 0.99), &message).await;
        }
    };
    let end = child::run_job(&request, limits, progress, || lease.standing() != Standing::Held).await;
    match end {
        Ok(ChildEnd::Done(mut result)) => {
            env.storage.push(&dir, &relative).await.map_err(|e| e.to_string())?;
            let peak = result.get("peak_rss_bytes").and_then(serde_json::Value::as_u64).unwrap_or(0);
            let memory = serde_json::json!({
                "estimated_mib": memory::mib(work.memory_bytes(&config)),
                "peak_rss_mib": memory::mib(peak),
                "budget_mib": budget,
            });
            if let Some(o) = result.as_object_mut() {
                o.remove("peak_rss_bytes");
                o.insert("memory".into(), memory);
            }
            Ok(Some((result, config)))
        }
        Ok(ChildEnd::Stopped) => Ok(None),
        Ok(ChildEnd::Failed(e)) => Err(JobFailure::Failed(e)),
        // Deterministic: the same work needs the same memory; another try fails the same way.
        Err(e @ (ChildError::OutOfMemory { .. } | ChildError::Panicked { .. })) => {
            Err(JobFailure::Failed(format!("the job failed: {e}")))
        }
        Err(e) => Err(JobFailure::Crashed(format!("the job's process failed: {e}"))),
    }
}

/// A training job that did not finish.
enum JobFailure {
    /// Its work failed: the job fails.
    Failed(String),
    /// Its process died: another attempt may succeed.
    Crashed(String),
}

impl From<String> for JobFailure {
    fn from(e: String) -> Self {
        Self::Failed(e)
    }
}

fn outcome_of(failure: JobFailure) -> Outcome {
    match failure {
        JobFailure::Failed(e) => Err(e),
        JobFailure::Crashed(e) => Ok(JobEnd::Crashed(e)),
    }
}

/// `solve-value` and `train-comfort`: the value functions (and comfort model) up to `upto`.
pub async fn values(env: &JobEnv, lease: &Lease, upto: Upto, configuration: Option<&NamedConfiguration>) -> Outcome {
    let made = match with_artifacts(env, lease, configuration, None, TrainingWork::Values(upto)).await {
        Ok(made) => made,
        Err(f) => return outcome_of(f),
    };
    let Some((mut result, config)) = made else {
        return Ok(JobEnd::Canceled("stopped before it finished; nothing was written".into()));
    };
    let memory = result.as_object_mut().and_then(|o| o.remove("memory")).unwrap_or_default();
    let list: Vec<String> = result
        .as_object()
        .map(|o| o.iter().map(|(n, sha)| format!("{n} {}", short(sha.as_str().unwrap_or_default()))).collect())
        .unwrap_or_default();
    let result = serde_json::json!({
        "artifacts_dir": config.artifacts_dir().display().to_string(),
        "artifacts": result,
        "memory": memory,
    });
    Ok(JobEnd::Done(format!("up to date: {}", list.join(", ")), result))
}

/// `train-policy`: one DQN run (after the value function it is rewarded with).
pub async fn policy(
    env: &JobEnv,
    lease: &Lease,
    policy: PolicyName,
    seed: u64,
    budget: Option<u64>,
    configuration: Option<&NamedConfiguration>,
) -> Outcome {
    let made = match with_artifacts(env, lease, configuration, budget, TrainingWork::Policy(policy, seed)).await {
        Ok(made) => made,
        Err(f) => return outcome_of(f),
    };
    let Some((result, config)) = made else {
        return Ok(JobEnd::Canceled("stopped before it finished; nothing was written".into()));
    };
    let sha = result["onnx_sha256"].as_str().unwrap_or_default().to_owned();
    let message = format!(
        "policy {} seed {seed}: onnx {}, best validation return {:.3}",
        policy.as_str(),
        short(&sha),
        result["best_validation_return"].as_f64().unwrap_or(f64::NAN)
    );
    let result = serde_json::json!({
        "artifacts_dir": config.artifacts_dir().display().to_string(),
        "policy": policy, "seed": seed, "onnx_sha256": sha, "memory": result["memory"],
    });
    Ok(JobEnd::Done(message, result))
}

/// `cyclesafe job-child`: reads the request from the first line of standard input, does the
/// work with the configuration's store and artifacts, writes progress and the end as lines
/// of JSON on standard output (`ChildLine`), and stops at the next safe point when a line
/// `stop` comes (or standard input closes: the parent is gone).
pub fn job_child() -> anyhow::Result<()> {
    let mut first = String::new();
    std::io::stdin().lock().read_line(&mut first)?;
    let request: ChildRequest = serde_json::from_str(&first)?;
    request.config.validate()?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut lines = std::io::stdin().lock().lines();
            // A line `stop`, or the end of the input: stop at the next safe point.
            while let Some(Ok(line)) = lines.next() {
                if line.trim() == "stop" {
                    break;
                }
            }
            stop.store(true, Ordering::Relaxed);
        });
    }
    let out = Mutex::new(std::io::stdout());
    let write = |line: &ChildLine| {
        let mut out = out.lock().unwrap_or_else(|p| p.into_inner());
        let _ = writeln!(out, "{}", serde_json::to_string(line).unwrap_or_default());
        let _ = out.flush();
    };
    let last = Mutex::new(None::<Instant>);
    let report = |p: f64, message: String| {
        let mut last = last.lock().unwrap_or_else(|p| p.into_inner());
        if last.is_some_and(|t| t.elapsed() < Duration::from_millis(500)) {
            return;
        }
        *last = Some(Instant::now());
        write(&ChildLine::Progress(p, message));
    };
    let stopping = || stop.load(Ordering::Relaxed);
    let ctx = crate::app::Context::new(request.config.clone())?;
    let splits = ctx.splits();
    let outcome = splits.and_then(|splits| request.work.run(&request.config, &splits, &report, &stopping));
    let line = match outcome {
        Ok(mut result) => {
            if let Some(o) = result.as_object_mut() {
                o.insert("peak_rss_bytes".into(), peak_rss_bytes().into());
            }
            ChildLine::Done(result)
        }
        Err(_) if stopping() => ChildLine::Stopped,
        Err(e) => ChildLine::Failed(format!("{e:#}")),
    };
    write(&line);
    ctx.close(Duration::from_secs(1));
    Ok(())
}

/// This process's peak resident memory [bytes].
fn peak_rss_bytes() -> u64 {
    // SAFETY: getrusage(2) writes the struct it is given and nothing else.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return 0;
    }
    u64::try_from(usage.ru_maxrss).unwrap_or(0) * 1024
}
