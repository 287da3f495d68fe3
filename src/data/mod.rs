//! Cyclist events: the SPMD importer, the synthetic generator and the shared types, and the
//! settings of extraction (the configuration's `[data]` section).

use serde::{Deserialize, Serialize};

pub mod event;
pub mod smoothing;
pub mod spmd;
pub mod synthetic;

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
}
