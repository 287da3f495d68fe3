//! Training the comfort model: labelled and augmented states, mirrored; the autoencoder on
//! the safe ones; the threshold by a stated rule on the validation split; metrics on the test
//! split (observed and synthetic states apart) beside reference detectors trained on the same
//! safe states; ONNX export.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::autoencoder::{Autoencoder, LossCurve, TrainSettings};
use super::dataset::{Augmentation, ClassBalance, LabelledState, augment, observed_states, with_mirrors};
use super::features::{InputMap, Normalisation, Sample, feature_rows};
use super::metrics::{ClassifierMetrics, best_f1_threshold, evaluate, false_positive_rate_threshold};
use super::reference::{IsolationForest, knn_distance};
use super::settings::{ComfortConfig, ThresholdConfig};
use crate::data::event::CyclistEvent;
use crate::onnx::export_mlp;
use crate::reach::{Encounter, ValueFunction};

/// Name of the model's input.
pub const INPUT: &str = "features";
/// Name of the model's output.
pub const OUTPUT: &str = "reconstruction";

/// How the threshold on the reconstruction error is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ThresholdRule {
    /// The threshold with the best F1 of the outlier (dangerous) class.
    BestF1,
    /// The threshold that calls a given share of the safe states outliers.
    FalsePositiveRate,
}

/// Which validation states the threshold rule sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ThresholdStates {
    /// The observed states only (those the map is for).
    Observed,
    /// Observed and synthetic states.
    All,
}

/// A detector's figures on the test split.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectorMetrics {
    /// `autoencoder`, `knn-distance (k = 5)` or `isolation-forest`.
    pub name: String,
    /// At the detector's own threshold (chosen by the same rule on the same validation states).
    pub test_observed: ClassifierMetrics,
    /// The same on the synthetic test states.
    pub test_synthetic: ClassifierMetrics,
}

/// What training measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingReport {
    /// Observed training states (before mirroring).
    pub balance_observed: ClassBalance,
    /// Observed plus synthetic training states (before mirroring).
    pub balance_augmented: ClassBalance,
    /// Safe states the autoencoder was trained on (mirror images included when a feature is
    /// odd in `dy`).
    pub trained_on: usize,
    /// The seed of the network kept among the restarts.
    #[serde(default)]
    pub chosen_seed: u64,
    /// The rule that chose the threshold, and on which validation states.
    pub threshold_rule: (ThresholdRule, ThresholdStates),
    /// The states the threshold was chosen on.
    pub validation: ClassifierMetrics,
    /// Autoencoder on the test states (observed and synthetic).
    pub test: ClassifierMetrics,
    /// Autoencoder on the observed test states only.
    pub test_observed: ClassifierMetrics,
    /// Autoencoder on the synthetic test states only.
    pub test_synthetic: ClassifierMetrics,
    /// The autoencoder and the reference detectors, side by side.
    pub detectors: Vec<DetectorMetrics>,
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
    /// The trained network (for parity checks with ONNX Runtime).
    pub autoencoder: Autoencoder,
    /// The exported model.
    pub onnx: Vec<u8>,
    /// How samples become the network's rows.
    pub inputs: InputMap,
    /// The outlier threshold on the reconstruction error.
    pub threshold: f32,
    /// The measurements.
    pub report: TrainingReport,
}

/// The labelled states of one split: observed and synthetic.
struct Split {
    observed: Vec<LabelledState>,
    synthetic: Vec<LabelledState>,
}

impl Split {
    fn of(events: &[&CyclistEvent], nominal: &ValueFunction, aug: &Augmentation, seed: u64) -> Self {
        let observed = observed_states(events.iter().copied(), nominal);
        let synthetic = augment(&observed, nominal, aug, seed);
        Self { observed, synthetic }
    }

    fn all(&self) -> Vec<LabelledState> {
        self.observed.iter().chain(&self.synthetic).copied().collect()
    }
}

fn samples(states: &[LabelledState]) -> Vec<Sample> {
    states.iter().map(|s| s.sample).collect()
}

fn labels(states: &[LabelledState]) -> Vec<bool> {
    states.iter().map(|s| s.dangerous).collect()
}

/// The threshold chosen by `rule` on validation `scores`.
fn choose_threshold(t: &ThresholdConfig, scores: &[f64], actual: &[bool]) -> f64 {
    match t.rule {
        ThresholdRule::BestF1 => best_f1_threshold(scores, actual),
        ThresholdRule::FalsePositiveRate => false_positive_rate_threshold(scores, actual, t.false_positive_rate),
    }
}

/// A score over samples (larger: more anomalous).
type Scorer<'a> = Box<dyn Fn(&[Sample]) -> Vec<f64> + 'a>;

/// Trains `restarts` autoencoders from consecutive seeds on `train_rows` and keeps the one
/// whose threshold does best (F1) on the validation states `val`; returns its seed, the
/// network and its loss curve.
fn best_of_restarts(
    c: &ComfortConfig,
    inputs: &InputMap,
    train_rows: &ndarray::Array2<f32>,
    val_safe_rows: &ndarray::Array2<f32>,
    val: &[LabelledState],
    val_actual: &[bool],
    progress: &mut impl FnMut(usize, usize, f64),
) -> (u64, Autoencoder, LossCurve) {
    let seed = c.autoencoder.seed;
    let mut best: Option<(f64, u64, Autoencoder, LossCurve)> = None;
    let restarts = c.autoencoder.restarts.max(1);
    for r in 0..restarts {
        let seed = seed + r as u64;
        let settings = TrainSettings {
            encoder: c.autoencoder.encoder.clone(),
            epochs: c.autoencoder.epochs,
            batch_size: c.autoencoder.batch_size,
            learning_rate: c.autoencoder.learning_rate,
            seed,
        };
        let mut ae = Autoencoder::new(c.features.len(), &settings.encoder, seed);
        let epochs = settings.epochs;
        let loss = ae.train(train_rows.view(), val_safe_rows.view(), &settings, |e, l| {
            progress(r * epochs + e, restarts * epochs, l)
        });
        let scores = inputs.score(&samples(val), |rows| ae.errors(rows));
        let f1 = evaluate(&scores, val_actual, choose_threshold(&c.threshold, &scores, val_actual)).f1;
        if best.as_ref().is_none_or(|b| f1 > b.0) {
            best = Some((f1, seed, ae, loss));
        }
    }
    let (_, chosen_seed, ae, loss) = best.expect("at least one restart");
    (chosen_seed, ae, loss)
}

/// Trains, thresholds, evaluates and exports. `progress` sees (epoch, epochs, loss), the
/// epochs of every restart counted together.
pub fn train_comfort(
    config: &ComfortConfig,
    nominal: &ValueFunction,
    train: &[&CyclistEvent],
    validation: &[&CyclistEvent],
    test: &[&CyclistEvent],
    mut progress: impl FnMut(usize, usize, f64),
) -> anyhow::Result<TrainedComfort> {
    let started = Instant::now();
    let c = config;
    let aug = Augmentation {
        copies: c.augmentation.copies,
        ttc_scale: (c.augmentation.ttc_scale.lo, c.augmentation.ttc_scale.hi),
        accel: (c.augmentation.accel.lo, c.augmentation.accel.hi),
    };
    let data_seed = c.augmentation.seed;
    let train_split = Split::of(train, nominal, &aug, data_seed);
    anyhow::ensure!(!train_split.observed.is_empty(), "no observed training states");
    let train_all = train_split.all();
    // Mirror images only matter when a feature sees the sign of dy (otherwise they are
    // copies, which would double every state for the nearest-neighbour reference).
    let symmetric_features = !c.features.iter().any(|f| f.is_odd_in_dy());
    let fit_on = if c.mirror && !symmetric_features { with_mirrors(&train_all) } else { train_all.clone() };
    let safe: Vec<Sample> = fit_on.iter().filter(|s| !s.dangerous).map(|s| s.sample).collect();
    anyhow::ensure!(!safe.is_empty(), "no safe training states");
    let raw = feature_rows(&c.features, &safe);
    // A state a feature cannot be computed at (far outside any road) would turn every
    // weight into NaN: refused, with where it came from.
    if let Some(row) = raw.rows().into_iter().position(|r| r.iter().any(|v| !v.is_finite())) {
        anyhow::bail!(
            "a training state's features are not finite: (dx, dv, dy, da) = {:?}; the store holds a state no import \
             should have let through (data.bounds)",
            safe[row]
        );
    }
    let inputs = InputMap::new(c.features.clone(), Normalisation::fit(raw.view()), c.mirror);
    let train_rows = inputs.rows(&safe);

    let val_split = Split::of(validation, nominal, &aug, data_seed + 1);
    let val = match c.threshold.states {
        ThresholdStates::Observed => val_split.observed.clone(),
        ThresholdStates::All => val_split.all(),
    };
    anyhow::ensure!(!val.is_empty(), "no validation states");
    let val_safe: Vec<Sample> = val_split.all().iter().filter(|s| !s.dangerous).map(|s| s.sample).collect();

    // `restarts` networks from consecutive seeds; the one whose threshold does best on the
    // validation states is kept (an autoencoder's worth as a detector varies a lot with its
    // initial weights, and the validation split is there to choose).
    let val_actual = labels(&val);
    let val_safe_rows = inputs.rows(&val_safe);
    let (chosen_seed, ae, loss) =
        best_of_restarts(c, &inputs, &train_rows, &val_safe_rows, &val, &val_actual, &mut progress);

    let test_split = Split::of(test, nominal, &aug, data_seed + 2);
    anyhow::ensure!(!test_split.observed.is_empty(), "no observed test states");
    let test_all = test_split.all();

    let ae_scorer: Scorer<'_> = Box::new(|s: &[Sample]| inputs.score(s, |rows| ae.errors(rows)));
    let knn_scorer: Scorer<'_> =
        Box::new(|s: &[Sample]| inputs.score(s, |rows| knn_distance(train_rows.view(), rows, 5)));
    let forest = IsolationForest::fit(train_rows.view(), 100, 256, data_seed ^ 0x1f0e);
    let forest_scorer: Scorer<'_> = Box::new(|s: &[Sample]| inputs.score(s, |rows| forest.scores(rows)));

    let mut detectors = Vec::new();
    let mut ae_threshold = 0.0;
    for (name, scorer) in
        [("autoencoder", &ae_scorer), ("knn-distance (k = 5)", &knn_scorer), ("isolation-forest", &forest_scorer)]
    {
        let threshold = choose_threshold(&c.threshold, &scorer(&samples(&val)), &val_actual);
        if name == "autoencoder" {
            ae_threshold = threshold;
        }
        let on = |states: &[LabelledState]| evaluate(&scorer(&samples(states)), &labels(states), threshold);
        detectors.push(DetectorMetrics {
            name: name.to_owned(),
            test_observed: on(&test_split.observed),
            test_synthetic: on(&test_split.synthetic),
        });
    }

    let test_scores = ae_scorer(&samples(&test_all));
    let test_actual = labels(&test_all);
    // The rule's score: -V_nominal, so that larger means more dangerous; threshold 0.
    let rule_scores: Vec<f64> = test_all
        .iter()
        .map(|s| {
            let state = [s.sample[0], s.sample[1], s.sample[2]].map(f64::from);
            -nominal.at(&Encounter::with_speed(state, f64::from(s.speed))).map_or(0.0, |v| v.value)
        })
        .collect();
    let report = TrainingReport {
        balance_observed: ClassBalance::of(&train_split.observed),
        balance_augmented: ClassBalance::of(&train_all),
        trained_on: train_rows.nrows(),
        chosen_seed,
        threshold_rule: (c.threshold.rule, c.threshold.states),
        validation: evaluate(&ae_scorer(&samples(&val)), &val_actual, ae_threshold),
        test: evaluate(&test_scores, &test_actual, ae_threshold),
        test_observed: detectors[0].test_observed,
        test_synthetic: detectors[0].test_synthetic,
        detectors,
        test_rule_nominal: evaluate(&rule_scores, &test_actual, -1e-12),
        test_errors: test_scores.iter().zip(&test_actual).map(|(&e, &d)| (e as f32, d)).collect(),
        loss,
        wall_time_s: started.elapsed().as_secs_f64(),
    };
    drop((ae_scorer, knn_scorer, forest_scorer));
    let onnx = export_mlp(&ae.dense_layers(), INPUT, OUTPUT, "cyclesafe-comfort-autoencoder");
    Ok(TrainedComfort { autoencoder: ae, onnx, inputs, threshold: ae_threshold as f32, report })
}
