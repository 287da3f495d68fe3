//! The policies: train (or reuse) the `fisac19` and `ours` DQN policies, each with
//! `dqn.seeds` seeds, on the store's training events, one run per core at a time, export
//! them to ONNX and draw their training curves.

use std::ops::ControlFlow;

use anyhow::{Context, Result, bail};

use super::precompute::Stop;
use super::progress::{Progress, Report, TrainingPlan};
use super::{fingerprint, scenarios, value_sha};
use crate::artifact::policy_artifact::{self, INPUT, OUTPUT, PolicyToWrite, check_policy_meta, read_policy_meta};
use crate::config::Config;
use crate::nav::DqnConfig;
use crate::nav::dqn::{self, CurvePoint, TrainedQ, TrainingInput};
use crate::nav::{NavSettings, PolicyId, PolicyName, Scenario, training_seeds};
use crate::onnx::export_mlp;
use crate::reach::ValueFunction;
use crate::store::events::StoredEvent;

/// One training run to do.
struct Run<'a> {
    id: PolicyId,
    value: &'a ValueFunction,
    value_sha256: String,
}

/// Ensures the policies: `values` pairs each policy with its reward's value function. Every
/// policy is trained with each of `seeds`; runs whose artifacts are up to date are kept,
/// the others train on as many threads as there are cores (one run per thread). A
/// `train-policy` job is this with one policy and one seed.
pub fn ensure_policies(
    config: &Config,
    splits: &[Vec<StoredEvent>; 3],
    values: &[(PolicyName, &ValueFunction)],
    seeds: &[u64],
    force: bool,
    report: Report<'_>,
    stop: Stop<'_>,
) -> Result<()> {
    let dir = config.artifacts_dir();
    let fp = fingerprint(splits);
    let nav = NavSettings::from_config(config);
    let train_set = scenarios(&splits[0], &nav);
    let validation_set = scenarios(&splits[1], &nav);
    if train_set.is_empty() || validation_set.is_empty() {
        bail!(
            "the store {} holds no training or validation events; run `cyclesafe data ensure` first",
            config.store.url
        );
    }
    let mut todo = Vec::new();
    for &(name, vf) in values {
        let sha = value_sha(config, name)?;
        for &seed in seeds {
            let id = PolicyId { name, seed };
            let fresh = !force
                && read_policy_meta(dir, id).is_ok_and(|m| check_policy_meta(&m, config, &sha, Some(&fp), dir).is_ok())
                && policy_artifact::load_policy(dir, id, config, &sha, Some(&fp)).is_ok();
            if fresh {
                report(Progress::Policy { dir, meta: &read_policy_meta(dir, id)?, last: None, fresh: false });
            } else {
                todo.push(Run { id, value: vf, value_sha256: sha.clone() });
            }
        }
    }
    if todo.is_empty() {
        return Ok(());
    }
    report(Progress::Training(&TrainingPlan {
        runs: todo.len(),
        seeds: seeds.len(),
        policies: values.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(" and "),
        train_events: train_set.len(),
        validation_events: validation_set.len().min(config.dqn.validation_events),
        max_steps: config.dqn.max_steps,
    }));
    let runs: Vec<(PolicyId, &ValueFunction)> = todo.iter().map(|r| (r.id, r.value)).collect();
    // Each run is written as soon as it is trained: a failure or an interruption later keeps it.
    let write = |k: usize, trained: &TrainedQ| -> Result<()> {
        let run = &todo[k];
        let (name, seed) = (run.id.name.as_str(), run.id.seed);
        let onnx =
            export_mlp(&trained.net.dense_layers(), INPUT, OUTPUT, &format!("cyclesafe policy {name} seed {seed}"));
        let meta = policy_artifact::write_policy(
            dir,
            config,
            &PolicyToWrite {
                id: run.id,
                onnx: &onnx,
                actions: &nav.actions,
                value_sha256: &run.value_sha256,
                data_fingerprint: &fp,
                training: &trained.summary,
                curve: &trained.curve,
            },
        )?;
        report(Progress::Policy { dir, meta: &meta, last: trained.curve.last(), fresh: true });
        Ok(())
    };
    let results = train_runs(config, &runs, &train_set, &validation_set, &nav, &write, report, stop);
    let failures: Vec<String> = results.iter().filter_map(|r| r.as_ref().err()).map(|e| format!("{e:#}")).collect();
    if !failures.is_empty() {
        bail!(
            "{} of {} training runs failed (the others are written): {}",
            failures.len(),
            todo.len(),
            failures.join("; ")
        );
    }
    Ok(())
}

/// Trains `runs` (each a policy and seed with its reward's value function), one per core at a
/// time, handing each trained run to `finished` (with its index) as soon as it is done; the
/// results in the order of `runs` (a run whose `finished` failed is that error). A run
/// stops at its next evaluation once `stop` says so (an error).
#[allow(clippy::too_many_arguments)]
pub fn train_runs(
    config: &Config,
    runs: &[(PolicyId, &ValueFunction)],
    train_set: &[Scenario],
    validation_set: &[Scenario],
    nav: &NavSettings,
    finished: &(dyn Fn(usize, &TrainedQ) -> Result<()> + Sync),
    report: Report<'_>,
    stop: Stop<'_>,
) -> Vec<Result<TrainedQ>> {
    let threads = std::thread::available_parallelism().map_or(1, usize::from).min(runs.len()).max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: std::sync::Mutex<Vec<(usize, Result<TrainedQ>)>> = std::sync::Mutex::new(Vec::new());
    let steps = config.dqn.max_steps;
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let run = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&(id, value)) = runs.get(run) else { break };
                    let dqn = DqnConfig { seed: id.seed, ..config.dqn.clone() };
                    let input = TrainingInput { train: train_set, validation: validation_set, value, nav, dqn: &dqn };
                    let out = dqn::train(&input, |p| {
                        let validation_return = p.validation_return;
                        report(Progress::TrainingStep { run, id, step: p.step, steps, validation_return });
                        if stop() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
                    })
                    .with_context(|| format!("training the {} policy with seed {}", id.name.as_str(), id.seed));
                    report(Progress::TrainingEnded(run));
                    let out = out.and_then(|t| finished(run, &t).map(|()| t));
                    results.lock().expect("no panic while holding the lock").push((run, out));
                }
            });
        }
    });
    let mut results = results.into_inner().expect("no panic while holding the lock");
    results.sort_by_key(|(k, _)| *k);
    results.into_iter().map(|(_, r)| r).collect()
}

/// Draws the curves of every configured run on disk to `plots/training_curves.png`.
pub fn draw_curves(config: &Config, report: Report<'_>) -> Result<()> {
    let dir = config.artifacts_dir();
    let mut curves: Vec<(String, Vec<CurvePoint>)> = Vec::new();
    for name in PolicyName::ALL {
        for seed in training_seeds(&config.dqn) {
            if let Ok(c) = policy_artifact::read_curve(dir, PolicyId { name, seed }) {
                curves.push((format!("{} seed {seed}", name.as_str()), c));
            }
        }
    }
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots)?;
    let path = plots.join("training_curves.png");
    let refs: Vec<(&str, &[CurvePoint])> = curves.iter().map(|(n, c)| (n.as_str(), c.as_slice())).collect();
    crate::plot::training_curves::render_training_curves(&path, &refs)?;
    report(Progress::Curves(&path));
    Ok(())
}
