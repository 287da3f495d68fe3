//! The comfort-model stage of `cyclesafe precompute`: train (or reuse) the autoencoder on the
//! store's events, export it, and load it through ONNX Runtime.

use std::path::Path;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::artifact::comfort_artifact::{check_comfort_meta, read_comfort_meta};
use crate::artifact::{self, ComfortModelMeta};
use crate::comfort::{ComfortModel, train_comfort};
use crate::config::Config;
use crate::reach::ValueFunction;
use crate::store::Store;
use crate::store::events::{self, StoredEvent};
use crate::store::splits::Split;

/// The train, validation and test events of the store.
pub(crate) fn load_splits(config: &Config) -> Result<[Vec<StoredEvent>; 3]> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(async {
        let store = Store::open(Path::new(&config.store.path)).await?;
        let out = [
            events::load_split(&store, Split::Train).await?,
            events::load_split(&store, Split::Validation).await?,
            events::load_split(&store, Split::Test).await?,
        ];
        store.close().await;
        Ok(out)
    })
}

/// sha256 over the splits' natural keys: which events a model was trained on.
pub(crate) fn fingerprint(splits: &[Vec<StoredEvent>; 3]) -> String {
    let names = [Split::Train, Split::Validation, Split::Test];
    events::split_fingerprint(names.iter().zip(splits).flat_map(|(s, v)| v.iter().map(|e| (*s, &e.event))))
}

/// The comfort model: reused when its artifact matches the configuration and the events,
/// trained and written otherwise; loaded through ONNX Runtime either way.
pub(crate) fn ensure_comfort_model(
    config: &Config,
    nominal: &ValueFunction,
    force: bool,
) -> Result<(ComfortModel, ComfortModelMeta)> {
    let dir = config.artifacts_dir();
    let splits = load_splits(config)?;
    if splits[0].is_empty() || splits[1].is_empty() {
        bail!(
            "the store {} holds no training or validation events; run `cyclesafe data ensure` (synthetic) or \
             `cyclesafe data import-spmd DIR` first",
            config.store.path
        );
    }
    let fp = fingerprint(&splits);
    let reusable =
        !force && read_comfort_meta(dir).is_ok_and(|meta| check_comfort_meta(&meta, config, Some(&fp), dir).is_ok());
    if reusable {
        if let Ok((model, meta)) = artifact::load_comfort_model(dir, config) {
            print_comfort_summary(dir, &meta, false);
            return Ok((model, meta));
        }
    }
    fn refs(v: &[StoredEvent]) -> Vec<&crate::data::event::CyclistEvent> {
        v.iter().map(|e| &e.event).collect()
    }
    let bar = ProgressBar::new(config.comfort.autoencoder.epochs as u64);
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
        " comfort model: {} ({}; {} epochs, final loss {:.4}, trained in {:.1} s); threshold {:.4}",
        onnx.display(),
        if fresh { "trained" } else { "up to date" },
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
    for (what, m) in [
        ("autoencoder, test states", &r.test),
        ("autoencoder, observed test states", &r.test_observed),
        ("rule V_nominal <= 0, test states", &r.test_rule_nominal),
    ] {
        println!(
            "   {what:<34} precision {:.3} recall {:.3} F1 {:.3} ROC AUC {:.3} ({} states, {} dangerous)",
            m.precision, m.recall, m.f1, m.roc_auc, m.n, m.positives
        );
    }
}
