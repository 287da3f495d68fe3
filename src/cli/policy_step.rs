//! The policy stage of `cyclesafe precompute`: train (or reuse) the `fisac19` and `ours`
//! DQN policies on the store's training events, the two at once on separate threads,
//! export them to ONNX and draw their training curves.

use std::ops::ControlFlow;
use std::path::Path;

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use super::comfort_step::{fingerprint, load_splits};
use crate::artifact::policy_artifact::{
    self, INPUT, LoadedPolicy, OUTPUT, PolicyMeta, PolicyToWrite, check_policy_meta, read_policy_meta,
};
use crate::artifact::{self};
use crate::config::Config;
use crate::nav::dqn::{self, CurvePoint, TrainedQ, TrainingInput};
use crate::nav::{NavSettings, PolicyName, Scenario};
use crate::onnx::export_mlp;
use crate::reach::ValueFunction;
use crate::store::events::StoredEvent;

/// Scenarios of stored events (events with fewer than two samples are skipped).
pub(crate) fn scenarios(events: &[StoredEvent], nav: &NavSettings) -> Vec<Scenario> {
    crate::nav::env::scenarios(events.iter().map(|e| (&e.event, e.id)), nav)
}

/// The sha256 of the `.npy` file of the value function a policy is rewarded with.
pub(crate) fn value_sha(config: &Config, name: PolicyName) -> Result<String> {
    Ok(artifact::read_meta(config.artifacts_dir(), name.value_function())?.npy_sha256)
}

/// Loads both policies (those whose value function exists) for inference, checking that they
/// were trained on the splits whose fingerprint is `fp` (the store's current ones).
pub(crate) fn load_policies(config: &Config, fp: &str) -> Result<Vec<LoadedPolicy>> {
    let dir = config.artifacts_dir();
    let mut out = Vec::new();
    for name in PolicyName::ALL {
        let Ok(sha) = value_sha(config, name) else { continue };
        out.push(
            policy_artifact::load_policy(dir, name, config, &sha, Some(fp)).with_context(|| {
                format!("the {} policy cannot be evaluated on the store's test events", name.as_str())
            })?,
        );
    }
    Ok(out)
}

/// Ensures the policies: `values` pairs each policy with its reward's value function.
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
        let fresh = !force
            && read_policy_meta(dir, name).is_ok_and(|m| check_policy_meta(&m, config, &sha, Some(&fp), dir).is_ok())
            && policy_artifact::load_policy(dir, name, config, &sha, Some(&fp)).is_ok();
        if fresh {
            print_policy_summary(dir, &read_policy_meta(dir, name)?, None, false);
        } else {
            todo.push((name, vf, sha));
        }
    }
    if todo.is_empty() {
        return Ok(());
    }
    eprintln!(
        "policies: training {} on {} training events (validation: {} events), budget {} steps each",
        todo.iter().map(|(n, _, _)| n.as_str()).collect::<Vec<_>>().join(" and "),
        train_set.len(),
        validation_set.len().min(config.dqn.validation_events),
        config.dqn.max_steps
    );
    let bars = MultiProgress::new();
    let style = ProgressStyle::with_template(
        "{prefix:>9} [{bar:40.cyan/blue}] {pos}/{len} steps {per_sec} {msg} {elapsed_precise} (eta {eta})",
    )
    .expect("valid template")
    .progress_chars("=> ");
    let trained: Vec<Result<TrainedQ>> = std::thread::scope(|scope| {
        let handles: Vec<_> = todo
            .iter()
            .map(|(name, vf, _)| {
                let bar = bars.add(ProgressBar::new(config.dqn.max_steps as u64));
                bar.set_style(style.clone());
                bar.set_prefix(name.as_str());
                let input = TrainingInput {
                    train: &train_set,
                    validation: &validation_set,
                    value: vf,
                    nav: &nav,
                    dqn: &config.dqn,
                };
                scope.spawn(move || {
                    let out = dqn::train(&input, |p| {
                        bar.set_position(p.step as u64);
                        if let Some(v) = p.validation_return {
                            bar.set_message(format!("val return {v:.2}"));
                        }
                        ControlFlow::Continue(())
                    });
                    bar.finish_and_clear();
                    out
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("training panicked")))).collect()
    });
    for ((name, _, sha), result) in todo.iter().zip(trained) {
        let trained = result.with_context(|| format!("training the {} policy", name.as_str()))?;
        let onnx =
            export_mlp(&trained.net.dense_layers()?, INPUT, OUTPUT, &format!("cyclesafe policy {}", name.as_str()));
        let meta = policy_artifact::write_policy(
            dir,
            config,
            &PolicyToWrite {
                name: *name,
                onnx: &onnx,
                actions: &nav.actions,
                value_sha256: sha,
                data_fingerprint: &fp,
                training: &trained.summary,
                curve: &trained.curve,
            },
        )?;
        print_policy_summary(dir, &meta, trained.curve.last(), true);
    }
    draw_curves(config)
}

/// Draws the curves of the policies on disk to `plots/training_curves.png`.
fn draw_curves(config: &Config) -> Result<()> {
    let dir = config.artifacts_dir();
    let mut curves: Vec<(&str, Vec<CurvePoint>)> = Vec::new();
    for name in PolicyName::ALL {
        if let Ok(c) = policy_artifact::read_curve(dir, name) {
            curves.push((name.as_str(), c));
        }
    }
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots)?;
    let path = plots.join("training_curves.png");
    let refs: Vec<(&str, &[CurvePoint])> = curves.iter().map(|(n, c)| (*n, c.as_slice())).collect();
    crate::plot::training_curves::render_training_curves(&path, &refs)?;
    println!("  training curves: {}", path.display());
    Ok(())
}

fn print_policy_summary(dir: &Path, meta: &PolicyMeta, last: Option<&CurvePoint>, fresh: bool) {
    let t = &meta.training;
    let [onnx, _, csv] = policy_artifact::policy_paths(dir, meta.name);
    println!(
        "{:>8} policy: {} ({}; stopped by {:?} after {} steps / {} episodes / {} updates in {:.1} s = {:.0} env steps/s; \
         kept step {} with validation return {:.2}); curves {}",
        meta.name.as_str(),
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
