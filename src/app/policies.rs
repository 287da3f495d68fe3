//! The policies: train (or reuse) one DQN run of the `fisac19` or `ours` policy on the
//! store's training events, export it to ONNX and write it as an artifact (the body of a
//! `train-policy` job, which `cyclesafe precompute` runs once per policy and seed, one run
//! per core at a time); and draw the training curves.

use std::ops::ControlFlow;

use anyhow::{Context, Result, bail};

use super::progress::Stop;
use super::progress::{Progress, Report};
use super::{fingerprint, scenarios, value_sha};
use crate::artifact::policy_artifact::{
    self, INPUT, OUTPUT, PolicyMeta, PolicyToWrite, check_policy_meta, read_policy_meta,
};
use crate::config::Config;
use crate::nav::DqnConfig;
use crate::nav::dqn::{self, CurvePoint, TrainedQ, TrainingInput};
use crate::nav::{NavSettings, PolicyId, PolicyName, Scenario, training_seeds};
use crate::onnx::export_mlp;
use crate::reach::ValueFunction;
use crate::store::events::StoredEvent;

/// What every training run of one configuration over one store shares: the scenarios it
/// trains and validates on, and the fingerprint of the events they came from.
pub struct TrainingSets {
    /// The training scenarios.
    pub train: Vec<Scenario>,
    /// The validation scenarios.
    pub validation: Vec<Scenario>,
    /// The navigation settings they were made with.
    pub nav: NavSettings,
    /// The fingerprint of the store's splits (recorded in each policy's sidecar).
    pub fingerprint: String,
}

impl TrainingSets {
    /// The sets of `config` over `splits`; an error when there is nothing to train on.
    pub fn new(config: &Config, splits: &[Vec<StoredEvent>; 3]) -> Result<Self> {
        let nav = NavSettings::from_config(config);
        let train = scenarios(&splits[0], &nav);
        let validation = scenarios(&splits[1], &nav);
        if train.is_empty() || validation.is_empty() {
            bail!(
                "the store {} holds no training or validation events; run `cyclesafe data ensure` first",
                config.store.url
            );
        }
        Ok(Self { train, validation, nav, fingerprint: fingerprint(splits) })
    }
}

/// One run to train: which, with which reward, and its index among the runs shown at once
/// (the progress of run `slot` is drawn on its own bar).
#[derive(Clone, Copy)]
pub struct RunToTrain<'a> {
    /// The policy and seed.
    pub id: PolicyId,
    /// The value function its reward uses.
    pub value: &'a ValueFunction,
    /// Its index among the runs in progress together.
    pub slot: usize,
}

/// The artifact of run `id` when it is present, intact and made with this configuration,
/// these events and the value function whose `.npy` has sha256 `value_sha`.
pub fn up_to_date_policy(config: &Config, sets: &TrainingSets, id: PolicyId, value_sha: &str) -> Option<PolicyMeta> {
    let dir = config.artifacts_dir();
    let fp = Some(sets.fingerprint.as_str());
    let meta = read_policy_meta(dir, id).ok()?;
    (check_policy_meta(&meta, config, value_sha, fp, dir).is_ok()
        && policy_artifact::load_policy(dir, id, config, value_sha, fp).is_ok())
    .then_some(meta)
}

/// Ensures one run: kept when up to date (unless `force`), trained and written otherwise;
/// its sidecar. Stops at the trainer's next evaluation once `stop` says so (an error; nothing
/// is written).
pub fn ensure_policy(
    config: &Config,
    sets: &TrainingSets,
    run: RunToTrain<'_>,
    force: bool,
    report: Report<'_>,
    stop: Stop<'_>,
) -> Result<PolicyMeta> {
    let dir = config.artifacts_dir();
    let sha = value_sha(config, run.id.name)?;
    if !force && let Some(meta) = up_to_date_policy(config, sets, run.id, &sha) {
        report(Progress::Policy { dir, meta: &meta, last: None, fresh: false });
        return Ok(meta);
    }
    let trained = train_one(config, sets, run, report, stop)?;
    let (name, seed) = (run.id.name.as_str(), run.id.seed);
    let onnx = export_mlp(&trained.net.dense_layers(), INPUT, OUTPUT, &format!("cyclesafe policy {name} seed {seed}"));
    let meta = policy_artifact::write_policy(
        dir,
        config,
        &PolicyToWrite {
            id: run.id,
            onnx: &onnx,
            actions: &sets.nav.actions,
            value_sha256: &sha,
            data_fingerprint: &sets.fingerprint,
            training: &trained.summary,
            curve: &trained.curve,
        },
    )?;
    report(Progress::Policy { dir, meta: &meta, last: trained.curve.last(), fresh: true });
    Ok(meta)
}

/// Trains one run (nothing written), reporting its steps on bar `run.slot`.
fn train_one(
    config: &Config,
    sets: &TrainingSets,
    run: RunToTrain<'_>,
    report: Report<'_>,
    stop: Stop<'_>,
) -> Result<TrainedQ> {
    let id = run.id;
    let steps = config.dqn.max_steps;
    let dqn = DqnConfig { seed: id.seed, ..config.dqn.clone() };
    let input =
        TrainingInput { train: &sets.train, validation: &sets.validation, value: run.value, nav: &sets.nav, dqn: &dqn };
    let out = dqn::train(&input, |p| {
        let validation_return = p.validation_return;
        report(Progress::TrainingStep { run: run.slot, id, step: p.step, steps, validation_return });
        if stop() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
    .with_context(|| format!("training the {} policy with seed {}", id.name.as_str(), id.seed));
    report(Progress::TrainingEnded(run.slot));
    out
}

/// Calls `work(k)` for `k` in `0..n`, on as many threads as there are cores (one call per
/// thread at a time, each taking the next `k`); the results in the order of `k`.
pub fn on_cores<T: Send>(n: usize, work: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = std::thread::available_parallelism().map_or(1, usize::from).min(n).max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: std::sync::Mutex<Vec<(usize, T)>> = std::sync::Mutex::new(Vec::with_capacity(n));
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if k >= n {
                        break;
                    }
                    let out = work(k);
                    results.lock().expect("no panic while holding the lock").push((k, out));
                }
            });
        }
    });
    let mut results = results.into_inner().expect("no panic while holding the lock");
    results.sort_by_key(|(k, _)| *k);
    results.into_iter().map(|(_, r)| r).collect()
}

/// Trains `runs` (each a policy and seed with its reward's value function), one per core at
/// a time, writing nothing (the learner study compares them); the results in the order of
/// `runs`.
pub fn train_runs(
    config: &Config,
    sets: &TrainingSets,
    runs: &[(PolicyId, &ValueFunction)],
    report: Report<'_>,
) -> Vec<Result<TrainedQ>> {
    on_cores(runs.len(), |slot| {
        let (id, value) = runs[slot];
        train_one(config, sets, RunToTrain { id, value, slot }, report, &|| false)
    })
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
