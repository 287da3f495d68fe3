//! Training the comfort model: data, autoencoder, threshold on validation, metrics on test,
//! ONNX export.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::autoencoder::{Autoencoder, LossCurve, TrainSettings};
use super::dataset::{Augmentation, ClassBalance, LabelledState, Normalisation, augment, observed_states};
use super::metrics::{ClassifierMetrics, best_f1_threshold, evaluate};
use crate::config::Config;
use crate::data::event::CyclistEvent;
use crate::onnx::export_mlp;
use crate::reach::ValueFunction;

/// Name of the model's input.
pub const INPUT: &str = "features";
/// Name of the model's output.
pub const OUTPUT: &str = "reconstruction";

/// What training measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingReport {
    /// Observed training states.
    pub balance_observed: ClassBalance,
    /// Observed plus synthetic training states.
    pub balance_augmented: ClassBalance,
    /// Safe states the autoencoder was trained on.
    pub trained_on: usize,
    /// Validation states (observed and synthetic) the threshold was chosen on.
    pub validation: ClassifierMetrics,
    /// Autoencoder on the test states (observed and synthetic).
    pub test: ClassifierMetrics,
    /// Autoencoder on the observed test states only.
    pub test_observed: ClassifierMetrics,
    /// The rule "outlier iff V_nominal <= 0" on the same test states. The labels are made by
    /// this rule, so it scores 1 by construction: the autoencoder's worth is a smooth map in
    /// `(dx, dv, dy, da)` learned from driving data, not a better fit to these labels.
    pub test_rule_nominal: ClassifierMetrics,
    /// Reconstruction errors of the test states, for the error-distribution plot:
    /// (error, dangerous).
    pub test_errors: Vec<(f32, bool)>,
    /// Loss per epoch.
    pub loss: LossCurve,
    /// Wall time [s].
    pub wall_time_s: f64,
}

/// A trained comfort model.
pub struct TrainedComfort {
    /// The candle model (for parity checks).
    pub autoencoder: Autoencoder,
    /// The exported model.
    pub onnx: Vec<u8>,
    /// The z-score.
    pub normalisation: Normalisation,
    /// The outlier threshold on the reconstruction error.
    pub threshold: f32,
    /// The measurements.
    pub report: TrainingReport,
}

fn labelled(
    events: &[&CyclistEvent],
    nominal: &ValueFunction,
    aug: &Augmentation,
    seed: u64,
) -> (Vec<LabelledState>, Vec<LabelledState>) {
    let observed = observed_states(events.iter().copied(), nominal);
    let synthetic = augment(&observed, nominal, aug, seed);
    (observed, synthetic)
}

/// Trains, thresholds, evaluates and exports. `progress` sees (epoch, epochs, loss).
pub fn train_comfort(
    config: &Config,
    nominal: &ValueFunction,
    train: &[&CyclistEvent],
    validation: &[&CyclistEvent],
    test: &[&CyclistEvent],
    mut progress: impl FnMut(usize, usize, f64),
) -> anyhow::Result<TrainedComfort> {
    let started = Instant::now();
    let c = &config.comfort;
    let aug = Augmentation {
        copies: c.augmentation.copies,
        ttc_scale: (c.augmentation.ttc_scale.lo, c.augmentation.ttc_scale.hi),
        accel: (c.augmentation.accel.lo, c.augmentation.accel.hi),
    };
    let seed = c.autoencoder.seed;
    let (train_obs, train_syn) = labelled(train, nominal, &aug, seed);
    anyhow::ensure!(!train_obs.is_empty(), "no training states on the value function's grid");
    let balance_observed = ClassBalance::of(&train_obs);
    let all_train: Vec<LabelledState> = train_obs.iter().chain(&train_syn).copied().collect();
    let balance_augmented = ClassBalance::of(&all_train);
    let safe_rows: Vec<[f32; 4]> = all_train.iter().filter(|s| !s.dangerous).map(|s| s.features).collect();
    let normalisation = Normalisation::fit(&safe_rows);
    let norm =
        |rows: &[LabelledState]| -> Vec<[f32; 4]> { rows.iter().map(|s| normalisation.apply(s.features)).collect() };
    let train_rows: Vec<[f32; 4]> = safe_rows.iter().map(|&r| normalisation.apply(r)).collect();

    let (val_obs, val_syn) = labelled(validation, nominal, &aug, seed + 1);
    let val: Vec<LabelledState> = val_obs.into_iter().chain(val_syn).collect();
    anyhow::ensure!(!val.is_empty(), "no validation states on the value function's grid");
    let val_safe: Vec<LabelledState> = val.iter().filter(|s| !s.dangerous).copied().collect();

    let settings = TrainSettings {
        encoder: c.autoencoder.encoder.clone(),
        epochs: c.autoencoder.epochs,
        batch_size: c.autoencoder.batch_size,
        learning_rate: c.autoencoder.learning_rate,
        seed,
    };
    let ae = Autoencoder::new(&settings.encoder, seed)?;
    let epochs = settings.epochs;
    let loss = ae.train(&train_rows, &norm(&val_safe), &settings, |e, l| progress(e, epochs, l))?;

    let score = |rows: &[LabelledState]| -> anyhow::Result<Vec<f64>> {
        Ok(ae.errors(&norm(rows))?.into_iter().map(f64::from).collect())
    };
    let val_scores = score(&val)?;
    let val_actual: Vec<bool> = val.iter().map(|s| s.dangerous).collect();
    let threshold = best_f1_threshold(&val_scores, &val_actual);
    let validation_metrics = evaluate(&val_scores, &val_actual, threshold);

    let (test_obs, test_syn) = labelled(test, nominal, &aug, seed + 2);
    let test_all: Vec<LabelledState> = test_obs.iter().chain(&test_syn).copied().collect();
    anyhow::ensure!(!test_all.is_empty(), "no test states on the value function's grid");
    let test_scores = score(&test_all)?;
    let test_actual: Vec<bool> = test_all.iter().map(|s| s.dangerous).collect();
    let obs_scores = score(&test_obs)?;
    let obs_actual: Vec<bool> = test_obs.iter().map(|s| s.dangerous).collect();
    // The rule's score: -V_nominal, so that larger means more dangerous; threshold 0.
    let rule_scores: Vec<f64> = test_all
        .iter()
        .map(|s| -nominal.value([s.features[0], s.features[1], s.features[2]].map(f64::from)).unwrap_or(0.0))
        .collect();
    let report = TrainingReport {
        balance_observed,
        balance_augmented,
        trained_on: train_rows.len(),
        validation: validation_metrics,
        test: evaluate(&test_scores, &test_actual, threshold),
        test_observed: evaluate(&obs_scores, &obs_actual, threshold),
        test_rule_nominal: evaluate(&rule_scores, &test_actual, -1e-12),
        test_errors: test_scores.iter().zip(&test_actual).map(|(&e, &d)| (e as f32, d)).collect(),
        loss,
        wall_time_s: started.elapsed().as_secs_f64(),
    };
    let onnx = export_mlp(&ae.dense_layers()?, INPUT, OUTPUT, "cyclesafe-comfort-autoencoder");
    Ok(TrainedComfort { autoencoder: ae, onnx, normalisation, threshold: threshold as f32, report })
}
