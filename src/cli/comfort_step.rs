//! The comfort-model stage of `cyclesafe precompute`: train (or reuse) the autoencoder on the
//! store's events, export it, and load it through ONNX Runtime.

use std::path::Path;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::app::fingerprint;
use crate::artifact::comfort_artifact::{check_comfort_meta, read_comfort_meta};
use crate::artifact::{self, ComfortModelMeta};
use crate::comfort::{ComfortMapReport, ComfortModel, train_comfort};
use crate::config::Config;
use crate::reach::DisturbanceField;
use crate::reach::ValueFunction;
use crate::reach::sets::Region;
use crate::store::events::StoredEvent;

/// The comfort model: reused when its artifact matches the configuration and the events,
/// trained and written otherwise; loaded through ONNX Runtime either way.
pub(crate) fn ensure_comfort_model(
    config: &Config,
    nominal: &ValueFunction,
    splits: &[Vec<StoredEvent>; 3],
    force: bool,
) -> Result<(ComfortModel, ComfortModelMeta)> {
    let dir = config.artifacts_dir();
    if splits[0].is_empty() || splits[1].is_empty() {
        bail!(
            "the store {} holds no training or validation events; run `cyclesafe data ensure` (synthetic) or \
             `cyclesafe data import-spmd DIR` first",
            config.store.path
        );
    }
    let fp = fingerprint(splits);
    let reusable =
        !force && read_comfort_meta(dir).is_ok_and(|meta| check_comfort_meta(&meta, config, Some(&fp), dir).is_ok());
    if reusable && let Ok((model, meta)) = artifact::load_comfort_model(dir, config) {
        print_comfort_summary(dir, &meta, false);
        return Ok((model, meta));
    }
    fn refs(v: &[StoredEvent]) -> Vec<&crate::data::event::CyclistEvent> {
        v.iter().map(|e| &e.event).collect()
    }
    let ae = &config.comfort.autoencoder;
    let bar = ProgressBar::new((ae.epochs * ae.restarts.max(1)) as u64);
    bar.set_style(
        ProgressStyle::with_template("  comfort [{bar:40.cyan/blue}] epoch {pos}/{len} {msg} {elapsed_precise}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let trained =
        train_comfort(config, nominal, &refs(&splits[0]), &refs(&splits[1]), &refs(&splits[2]), |e, _, loss| {
            bar.set_position(e as u64);
            bar.set_message(format!("loss {loss:.4}"));
        })
        .context("training the comfort model")?;
    bar.finish_and_clear();
    artifact::write_comfort_model(dir, config, &trained, &fp)?;
    let (model, meta) = artifact::load_comfort_model(dir, config)?;
    print_comfort_summary(dir, &meta, true);
    Ok((model, meta))
}

fn print_comfort_summary(dir: &Path, meta: &ComfortModelMeta, fresh: bool) {
    let r = &meta.report;
    let (onnx, _) = artifact::comfort_paths(dir);
    println!(
        " comfort model: {} ({}; seed {} kept of {} restarts, {} epochs, final loss {:.4}, trained in {:.1} s); threshold {:.4}",
        onnx.display(),
        if fresh { "trained" } else { "up to date" },
        r.chosen_seed,
        meta_restarts(meta),
        r.loss.train.len(),
        r.loss.train.last().copied().unwrap_or(f64::NAN),
        r.wall_time_s,
        meta.threshold
    );
    println!(
        "   training states: {} safe / {} dangerous ({:.1} % dangerous) observed; {} / {} ({:.1} %) with synthetic states",
        r.balance_observed.safe,
        r.balance_observed.dangerous,
        100.0 * r.balance_observed.dangerous_fraction(),
        r.balance_augmented.safe,
        r.balance_augmented.dangerous,
        100.0 * r.balance_augmented.dangerous_fraction()
    );
    let (rule, states) = r.threshold_rule;
    println!(
        "   threshold by {} on the {} validation states; on the test split ({} observed, {} synthetic states):",
        serde_json::to_value(rule).map(|v| v.as_str().unwrap_or_default().to_owned()).unwrap_or_default(),
        serde_json::to_value(states).map(|v| v.as_str().unwrap_or_default().to_owned()).unwrap_or_default(),
        r.test_observed.n,
        r.test_synthetic.n
    );
    for d in &r.detectors {
        for (what, m) in [("observed", &d.test_observed), ("synthetic", &d.test_synthetic)] {
            println!(
                "   {:<22} {what:<9} precision {:.3} recall {:.3} F1 {:.3} (best {:.3}) ROC AUC {:.3} ({} dangerous)",
                d.name, m.precision, m.recall, m.f1, m.best_f1, m.roc_auc, m.positives
            );
        }
    }
}

fn meta_restarts(meta: &ComfortModelMeta) -> u64 {
    meta.config["comfort"]["autoencoder"]["restarts"].as_u64().unwrap_or(1)
}

/// The comfort map's figures: startled shares of the zone, the grid and the observed states
/// of every split, and the zone's support in the training states.
pub(crate) fn measure_map(
    grid: &crate::reach::Grid,
    field: &DisturbanceField,
    zone: &Region,
    splits: &[Vec<StoredEvent>; 3],
) -> ComfortMapReport {
    let samples = |events: &[StoredEvent]| -> Vec<[f32; 4]> {
        events
            .iter()
            .flat_map(|e| {
                e.event.samples.iter().map(|x| [x.dx as f32, x.dv as f32, x.dy as f32, x.cyclist_accel as f32])
            })
            .collect()
    };
    let observed: Vec<[f32; 4]> = splits.iter().flat_map(|s| samples(s)).collect();
    let training = samples(&splits[0]);
    let startled = match field {
        DisturbanceField::Uniform(_) => ndarray::Array3::zeros(grid.shape()),
        DisturbanceField::PerNode { index, .. } => index.clone(),
    };
    ComfortMapReport::measure(grid, startled.view(), zone, &observed, &training)
}
