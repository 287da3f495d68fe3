//! The comfort map's and the comfort model's settings (the configuration's `[comfort]`
//! section; docs/model.md section 3).

use serde::{Deserialize, Serialize};

use crate::reach::sets::{Interval, Region};
use crate::reach::settings::{ordered, region_ordered};
use crate::settings::{Range, SettingError, choice, count, counts, number};

/// Source of the comfort map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ComfortMapSource {
    /// No comfort map: only the nominal value function.
    None,
    /// Explicit discomfort boxes from the configuration.
    Boxes,
    /// The learned comfort model.
    Learned,
}

/// The comfort map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComfortConfig {
    /// Where the map comes from.
    pub map: ComfortMapSource,
    /// Cyclist accelerations sampled per node for the learned map.
    pub da_samples: usize,
    /// The interaction zone: only here can the learned map startle the cyclist.
    pub zone: Region,
    /// Regions where the cyclist is uncomfortable (used when `map = "boxes"`).
    pub discomfort_boxes: Vec<Region>,
    /// The model's inputs, computed from `(dx, dv, dy, da)`.
    pub features: Vec<crate::comfort::Feature>,
    /// Train on the data and its mirror image in `dy`, and score a state as the mean of its
    /// and its mirror's errors, so that the map is symmetric.
    pub mirror: bool,
    /// How the outlier threshold is chosen on the validation split.
    pub threshold: ThresholdConfig,
    /// The autoencoder.
    pub autoencoder: AutoencoderConfig,
    /// Synthetic training states.
    pub augmentation: AugmentationConfig,
}

/// How the outlier threshold is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdConfig {
    /// The rule.
    pub rule: crate::comfort::ThresholdRule,
    /// For `rule = "false-positive-rate"`: the share of safe validation states called outliers.
    pub false_positive_rate: f64,
    /// Which validation states the rule sees.
    pub states: crate::comfort::ThresholdStates,
}

/// The comfort autoencoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutoencoderConfig {
    /// Encoder widths after the input; the decoder mirrors them.
    pub encoder: Vec<usize>,
    /// Passes over the training data.
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Networks trained from consecutive seeds; the best on the validation split is kept.
    pub restarts: usize,
    /// Seed of the first network.
    pub seed: u64,
}

/// Synthetic comfort-training states.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentationConfig {
    /// Synthetic states per observed closing state.
    pub copies: usize,
    /// Range of the factor on the time to collision.
    pub ttc_scale: Interval,
    /// Range of the synthetic cyclist acceleration [m/s^2].
    pub accel: Interval,
    /// Seed of the synthetic states (of the training split; the validation and test splits
    /// use the next two), apart from the networks' seeds so that every detector sees the
    /// same states.
    pub seed: u64,
}

impl ComfortConfig {
    /// Checks every value against its allowed range; errors name the key within `[comfort]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let c = self;
        if c.map == ComfortMapSource::Boxes && c.discomfort_boxes.is_empty() {
            return Err(SettingError::new(
                "discomfort_boxes",
                "[]",
                "must hold at least one box when comfort.map = \"boxes\"",
            ));
        }
        choice("map", &c.map);
        count("da_samples", c.da_samples, Range::closed(1.0, 64.0))?;
        region_ordered("zone", &c.zone)?;
        crate::settings::names::<crate::comfort::Feature>("features", 1, 16);
        let mut seen = std::collections::HashSet::new();
        if c.features.is_empty() || c.features.len() > 16 || !c.features.iter().all(|f| seen.insert(*f)) {
            return Err(SettingError::new(
                "features",
                format!("{:?}", c.features.iter().map(|f| f.as_str()).collect::<Vec<_>>()),
                "needs 1 to 16 distinct features among dx, dv, dy, abs-dy, da, range, closing-rate",
            ));
        }
        choice("threshold.rule", &c.threshold.rule);
        choice("threshold.states", &c.threshold.states);
        number("threshold.false_positive_rate", c.threshold.false_positive_rate, Range::open(0.0, 1.0))?;
        let ae = &c.autoencoder;
        counts("autoencoder.encoder", &ae.encoder, 1, Range::closed(1.0, 1024.0), "widths")?;
        count("autoencoder.batch_size", ae.batch_size, Range::closed(1.0, 100_000.0))?;
        number("autoencoder.learning_rate", ae.learning_rate, Range::open(0.0, 1.0))?;
        count("autoencoder.restarts", ae.restarts, Range::closed(1.0, 100.0))?;
        count("autoencoder.epochs", ae.epochs, Range::at_most(100_000.0))?;
        let aug = &c.augmentation;
        ordered("augmentation.ttc_scale", aug.ttc_scale)?;
        ordered("augmentation.accel", aug.accel)?;
        if !(aug.ttc_scale.lo > 0.0 && aug.ttc_scale.lo < aug.ttc_scale.hi) {
            return Err(SettingError::new("augmentation.ttc_scale", aug.ttc_scale, "needs 0 < lo < hi"));
        }
        if aug.accel.lo >= aug.accel.hi {
            return Err(SettingError::new("augmentation.accel", aug.accel, "needs lo < hi"));
        }
        crate::settings::regions("discomfort_boxes", &crate::reach::sets::REGION_AXES);
        for (i, b) in c.discomfort_boxes.iter().enumerate() {
            region_ordered(&format!("discomfort_boxes[{i}]"), b)?;
        }
        Ok(())
    }
}
