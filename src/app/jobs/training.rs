//! The training bodies: `solve-value`, `train-comfort` and `train-policy`. Each fetches
//! its configuration's artifacts from the shared storage, makes what is missing or out of
//! date (what is up to date is kept: the job is then done at once) with the functions that
//! `cyclesafe precompute` runs for the same jobs in-process, and shares what it made. Stopping (cancellation, a lost lease, a
//! shutdown) happens at the solver's and the trainer's safe points; nothing half-made is
//! written.

use super::{JobEnv, Throttled, configured, load_splits};
use crate::app::policies::{RunToTrain, TrainingSets, ensure_policy};
use crate::app::precompute::{Upto, ensure_values};
use crate::app::progress::Progress;
use crate::config::Config;
use crate::jobs::NamedConfiguration;
use crate::jobs::runner::{JobEnd, Lease, Outcome};
use crate::nav::{PolicyId, PolicyName};

/// What a training body's progress messages say of a precompute step (and its fraction of
/// the work, when it has one).
fn describe(p: &Progress<'_>) -> Option<(f64, String)> {
    match p {
        Progress::Solving { name, step, steps } => {
            Some((*step as f64 / (*steps).max(1) as f64, format!("solving the {} value function", name.as_str())))
        }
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

/// Runs `work` (blocking: the precompute functions) with the job's configuration, between a
/// download of its artifacts and an upload of what it made.
async fn with_artifacts<T: Send + 'static>(
    env: &JobEnv,
    lease: &Lease,
    configuration: Option<&NamedConfiguration>,
    budget: Option<u64>,
    work: impl FnOnce(&Config, &[Vec<crate::store::events::StoredEvent>; 3], &Throttled) -> anyhow::Result<T>
    + Send
    + 'static,
) -> Result<Option<(T, Config)>, String> {
    let (config, relative) = configured(&env.config, configuration, budget)?;
    let dir = config.artifacts_dir().to_owned();
    env.storage.pull(&dir, &relative).await.map_err(|e| e.to_string())?;
    lease.progress(0.0, "loading the events").await;
    let splits = load_splits(&env.store).await.map_err(|e| format!("{e:#}"))?;
    let throttled = Throttled::new(lease);
    let outcome = tokio::task::spawn_blocking(move || {
        let out = work(&config, &splits, &throttled);
        let stopped = throttled.stop();
        (out, stopped, config)
    })
    .await
    .map_err(|e| format!("the job panicked: {e}"))?;
    let (out, stopped, config) = outcome;
    match out {
        Ok(v) => {
            env.storage.push(&dir, &relative).await.map_err(|e| e.to_string())?;
            Ok(Some((v, config)))
        }
        Err(_) if stopped => Ok(None),
        Err(e) => Err(format!("{e:#}")),
    }
}

/// `solve-value` and `train-comfort`: the value functions (and comfort model) up to `upto`.
pub async fn values(env: &JobEnv, lease: &Lease, upto: Upto, configuration: Option<&NamedConfiguration>) -> Outcome {
    let made = with_artifacts(env, lease, configuration, None, move |config, splits, t| {
        let report = |p: Progress<'_>| {
            if let Some((f, m)) = describe(&p) {
                t.report(f, || m);
            }
        };
        let stop = || t.stop();
        let values = ensure_values(config, splits, upto, false, &report, &stop)?;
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
        Ok(made)
    })
    .await?;
    let Some((made, config)) = made else {
        return Ok(JobEnd::Canceled("stopped before it finished; nothing was written".into()));
    };
    let list: Vec<String> = made.iter().map(|(n, sha)| format!("{n} {}", &sha[..12])).collect();
    let result = serde_json::json!({
        "artifacts_dir": config.artifacts_dir().display().to_string(),
        "artifacts": made.into_iter().collect::<std::collections::BTreeMap<_, _>>(),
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
    let made = with_artifacts(env, lease, configuration, budget, move |config, splits, t| {
        let report = |p: Progress<'_>| {
            if let Some((f, m)) = describe(&p) {
                t.report(f, || m);
            }
        };
        let stop = || t.stop();
        let values = ensure_values(config, splits, Upto::for_policy(policy), false, &report, &stop)?;
        let sets = TrainingSets::new(config, splits)?;
        let run = RunToTrain { id: PolicyId { name: policy, seed }, value: values.for_policy(policy)?, slot: 0 };
        ensure_policy(config, &sets, run, false, &report, &stop)
    })
    .await?;
    let Some((meta, config)) = made else {
        return Ok(JobEnd::Canceled("stopped before it finished; nothing was written".into()));
    };
    let message = format!(
        "policy {} seed {seed}: onnx {}, best validation return {:.3}",
        policy.as_str(),
        &meta.onnx_sha256[..12],
        meta.training.best_validation_return
    );
    let result = serde_json::json!({
        "artifacts_dir": config.artifacts_dir().display().to_string(),
        "policy": policy, "seed": seed, "onnx_sha256": meta.onnx_sha256,
    });
    Ok(JobEnd::Done(message, result))
}
