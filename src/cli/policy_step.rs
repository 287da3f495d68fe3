//! The policy stage of `cyclesafe precompute`: train (or reuse) the `fisac19` and `ours`
//! DQN policies, each with `dqn.seeds` seeds, on the store's training events, one run per
//! core at a time, export them to ONNX and draw their training curves.

use std::ops::ControlFlow;
use std::path::Path;

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use crate::app::{fingerprint, load_splits, scenarios, value_sha};
use crate::artifact::policy_artifact::{
    self, INPUT, OUTPUT, PolicyMeta, PolicyToWrite, check_policy_meta, read_policy_meta,
};
use crate::config::{Config, DqnConfig};
use crate::nav::dqn::{self, CurvePoint, TrainedQ, TrainingInput};
use crate::nav::{NavSettings, PolicyId, PolicyName, Scenario, training_seeds};
use crate::onnx::export_mlp;
use crate::reach::ValueFunction;

/// One training run to do.
struct Run<'a> {
    id: PolicyId,
    value: &'a ValueFunction,
    value_sha256: String,
}

/// Ensures the policies: `values` pairs each policy with its reward's value function. Every
/// policy is trained with `dqn.seeds` seeds; runs whose artifacts are up to date are kept,
/// the others train on as many threads as there are cores (one run per thread).
pub(crate) fn ensure_policies(config: &Config, values: &[(PolicyName, &ValueFunction)], force: bool) -> Result<()> {
    let dir = config.artifacts_dir();
    let splits = load_splits(config)?;
    let fp = fingerprint(&splits);
    let nav = NavSettings::from_config(config);
    let train_set = scenarios(&splits[0], &nav);
    let validation_set = scenarios(&splits[1], &nav);
    if train_set.is_empty() || validation_set.is_empty() {
        bail!(
            "the store {} holds no training or validation events; run `cyclesafe data ensure` first",
            config.store.path
        );
    }
    let mut todo = Vec::new();
    for &(name, vf) in values {
        let sha = value_sha(config, name)?;
        for seed in training_seeds(&config.dqn) {
            let id = PolicyId { name, seed };
            let fresh = !force
                && read_policy_meta(dir, id).is_ok_and(|m| check_policy_meta(&m, config, &sha, Some(&fp), dir).is_ok())
                && policy_artifact::load_policy(dir, id, config, &sha, Some(&fp)).is_ok();
            if fresh {
                print_policy_summary(dir, &read_policy_meta(dir, id)?, None, false);
            } else {
                todo.push(Run { id, value: vf, value_sha256: sha.clone() });
            }
        }
    }
    if todo.is_empty() {
        return draw_curves(config);
    }
    eprintln!(
        "policies: {} training runs ({} seeds of {}) on {} training events (validation: {} events), budget {} steps each",
        todo.len(),
        config.dqn.seeds,
        values.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(" and "),
        train_set.len(),
        validation_set.len().min(config.dqn.validation_events),
        config.dqn.max_steps
    );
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
        print_policy_summary(dir, &meta, trained.curve.last(), true);
        Ok(())
    };
    let results = train_runs(config, &runs, &train_set, &validation_set, &nav, &write);
    let failures: Vec<String> = results.iter().filter_map(|r| r.as_ref().err()).map(|e| format!("{e:#}")).collect();
    let drawn = draw_curves(config);
    if !failures.is_empty() {
        bail!(
            "{} of {} training runs failed (the others are written): {}",
            failures.len(),
            todo.len(),
            failures.join("; ")
        );
    }
    drawn
}

/// Trains `runs` (each a policy and seed with its reward's value function), one per core at a
/// time, with progress bars, handing each trained run to `finished` (with its index) as soon
/// as it is done; the results in the order of `runs` (a run whose `finished` failed is that
/// error).
pub(crate) fn train_runs(
    config: &Config,
    runs: &[(PolicyId, &ValueFunction)],
    train_set: &[Scenario],
    validation_set: &[Scenario],
    nav: &NavSettings,
    finished: &(dyn Fn(usize, &TrainedQ) -> Result<()> + Sync),
) -> Vec<Result<TrainedQ>> {
    let threads = std::thread::available_parallelism().map_or(1, usize::from).min(runs.len()).max(1);
    let bars = MultiProgress::new();
    let style = ProgressStyle::with_template(
        "{prefix:>16} [{bar:40.cyan/blue}] {pos}/{len} steps {per_sec} {msg} {elapsed_precise} (eta {eta})",
    )
    .expect("valid template")
    .progress_chars("=> ");
    let overall = bars.add(ProgressBar::new(runs.len() as u64));
    overall.set_style(
        ProgressStyle::with_template("{prefix:>16} {pos}/{len} runs done, {elapsed_precise}").expect("valid template"),
    );
    overall.set_prefix("training");
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: std::sync::Mutex<Vec<(usize, Result<TrainedQ>)>> = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&(id, value)) = runs.get(k) else { break };
                    let bar = bars.add(ProgressBar::new(config.dqn.max_steps as u64));
                    bar.set_style(style.clone());
                    bar.set_prefix(format!("{} seed {}", id.name.as_str(), id.seed));
                    let dqn = DqnConfig { seed: id.seed, ..config.dqn.clone() };
                    let input = TrainingInput { train: train_set, validation: validation_set, value, nav, dqn: &dqn };
                    let out = dqn::train(&input, |p| {
                        bar.set_position(p.step as u64);
                        if let Some(v) = p.validation_return {
                            bar.set_message(format!("val return {v:.2}"));
                        }
                        ControlFlow::Continue(())
                    })
                    .with_context(|| format!("training the {} policy with seed {}", id.name.as_str(), id.seed));
                    bar.finish_and_clear();
                    bars.remove(&bar);
                    let out = out.and_then(|t| bars.suspend(|| finished(k, &t)).map(|()| t));
                    overall.inc(1);
                    results.lock().expect("no panic while holding the lock").push((k, out));
                }
            });
        }
    });
    overall.finish_and_clear();
    let mut results = results.into_inner().expect("no panic while holding the lock");
    results.sort_by_key(|(k, _)| *k);
    results.into_iter().map(|(_, r)| r).collect()
}

/// Draws the curves of every run on disk to `plots/training_curves.png`.
fn draw_curves(config: &Config) -> Result<()> {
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
    println!("  training curves: {}", path.display());
    Ok(())
}

fn print_policy_summary(dir: &Path, meta: &PolicyMeta, last: Option<&CurvePoint>, fresh: bool) {
    let t = &meta.training;
    let [onnx, _, csv] = policy_artifact::policy_paths(dir, PolicyId { name: meta.name, seed: meta.seed });
    println!(
        "{:>8} seed {}: {} ({}; stopped by {:?} after {} steps / {} episodes / {} updates in {:.1} s = {:.0} env steps/s; \
         kept step {} with validation return {:.2}); curves {}",
        meta.name.as_str(),
        meta.seed,
        onnx.display(),
        if fresh { "trained" } else { "up to date" },
        t.stop_reason,
        t.env_steps,
        t.episodes,
        t.updates,
        t.wall_time_s,
        t.env_steps_per_s,
        t.best_step,
        t.best_validation_return,
        csv.display()
    );
    if let Some(c) = last {
        println!(
            "          last validation: return {:.2}, goal {:.0} %, collision {:.0} %, off road {:.0} %",
            c.validation_return,
            100.0 * c.goal_rate,
            100.0 * c.collision_rate,
            100.0 * c.off_road_rate
        );
    }
}
