//! Event extraction's and the synthetic generator's settings (the configuration's `[data]`
//! and `[generator]` sections; docs/model.md section 6).

use serde::{Deserialize, Serialize};

use crate::settings::{SettingError, non_negative, positive};

/// Sign convention of SPMD's `Transversal` column.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TransversalSign {
    /// Positive to the right (Mobileye's native frame).
    RightPositive,
    /// Positive to the left (the model's frame).
    LeftPositive,
}

/// Event extraction and filters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Drop events whose maximum longitudinal range exceeds this [m].
    pub max_range: f64,
    /// Drop events shorter than this [s].
    pub min_duration: f64,
    /// Split a track at time gaps longer than this [s].
    pub track_gap: f64,
    /// Sign of `Transversal`.
    pub transversal_sign: TransversalSign,
    /// Margin beyond the right lane line [m].
    pub right_side_margin: f64,
    /// Savitzky-Golay window for derived accelerations [s].
    pub smoothing_window: f64,
    /// Lane lines of at least this quality (0-3) are used.
    pub usable_lane_quality: u8,
    /// Seed of the train / validation / test assignment.
    pub split_seed: u64,
    /// Fraction of the non-test kept events assigned to validation.
    pub validation_fraction: f64,
    /// Longest line an imported table may hold [bytes]; a longer one stops the import.
    pub max_line_bytes: usize,
    /// Longest field an imported table may hold [bytes]; a longer one stops the import.
    pub max_field_bytes: usize,
    /// What an imported value may be: a row with a value outside its bounds is counted as
    /// malformed and left out.
    pub bounds: ImportBounds,
    /// Which tracks of a trip make one scene (docs/model.md section 6).
    pub scenes: super::scene::SceneRule,
}

/// Physical bounds on imported values (`data.bounds`), each `[lo, hi]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImportBounds {
    /// `Range` [m].
    pub range: [f64; 2],
    /// `Rangerate` [m/s].
    pub range_rate: [f64; 2],
    /// `Transversal` [m].
    pub transversal: [f64; 2],
    /// The host's speed, `SpeedWsu / 3.6` [m/s].
    pub speed: [f64; 2],
    /// The host's acceleration `AxWsu` [m/s^2].
    pub accel: [f64; 2],
    /// `LaneDistanceLeft` and `LaneDistanceRight` [m].
    pub lane_distance: [f64; 2],
}

impl ImportBounds {
    /// Each bound with its key.
    pub fn named(&self) -> [(&'static str, [f64; 2]); 6] {
        [
            ("range", self.range),
            ("range_rate", self.range_rate),
            ("transversal", self.transversal),
            ("speed", self.speed),
            ("accel", self.accel),
            ("lane_distance", self.lane_distance),
        ]
    }
}

/// Whether `v` lies in `[lo, hi]`.
pub fn within(v: f64, [lo, hi]: [f64; 2]) -> bool {
    (lo..=hi).contains(&v)
}

/// The synthetic event generator.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorConfig {
    /// Cyclist tracks to generate.
    pub events: usize,
    /// Seed.
    pub seed: u64,
    /// Share of the encounters that are scenes of several cyclists (docs/model.md section 5a).
    pub scene_share: f64,
}

impl DataConfig {
    /// Checks every value against its allowed range; errors name the key within `[data]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let data = self;
        positive("max_range", data.max_range)?;
        non_negative("min_duration", data.min_duration)?;
        positive("track_gap", data.track_gap)?;
        non_negative("right_side_margin", data.right_side_margin)?;
        positive("smoothing_window", data.smoothing_window)?;
        if data.usable_lane_quality > 3 {
            return Err(SettingError::new("usable_lane_quality", data.usable_lane_quality, "must be in [0, 3]"));
        }
        if !(0.0..1.0).contains(&data.validation_fraction) {
            return Err(SettingError::new("validation_fraction", data.validation_fraction, "must be in [0, 1)"));
        }
        if !(256..=1 << 30).contains(&data.max_line_bytes) {
            return Err(SettingError::new("max_line_bytes", data.max_line_bytes, "must be in [256, 1073741824]"));
        }
        if !(16..=data.max_line_bytes).contains(&data.max_field_bytes) {
            return Err(SettingError::new(
                "max_field_bytes",
                data.max_field_bytes,
                "must be in [16, data.max_line_bytes]",
            ));
        }
        data.scenes.validate().map_err(|e| e.within("scenes"))?;
        for (key, [lo, hi]) in data.bounds.named() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(SettingError::new(
                    &format!("bounds.{key}"),
                    format!("[{lo}, {hi}]"),
                    "must be finite with lo < hi",
                ));
            }
        }
        Ok(())
    }
}

impl GeneratorConfig {
    /// `events` encounters from `seed`, without scenes.
    pub const fn plain(events: usize, seed: u64) -> Self {
        Self { events, seed, scene_share: 0.0 }
    }

    /// Checks every value against its allowed range; errors name the key within `[generator]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        if !(1..=10_000_000).contains(&self.events) {
            return Err(SettingError::new("events", self.events, "must be in [1, 10000000]"));
        }
        crate::settings::number("scene_share", self.scene_share, crate::settings::Range::closed(0.0, 1.0))
    }
}
