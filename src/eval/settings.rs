//! The evaluation's settings (the configuration's `[evaluation]` section; docs/model.md
//! section 7).

use serde::{Deserialize, Serialize};

use crate::reach::ValueFunctionName;
use crate::reach::sets::Interval;
use crate::reach::settings::ordered;
use crate::settings::{Range, SettingError, choice, count, non_negative, positive};

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationConfig {
    /// Number of held-out events.
    pub test_events: usize,
    /// The value function listed first and drawn along trajectories (every configured value
    /// function scores every row).
    pub scored_by: ValueFunctionName,
    /// The vehicle is alongside the cyclist while `dx` lies in this range [m] (the range is
    /// measured from the vehicle's front: from its rear to just ahead of it).
    pub alongside: Interval,
    /// Centre-to-centre lateral range minus edge-to-edge clearance: half the car's and half
    /// the bicycle's width [m].
    pub width_offset: f64,
    /// A pass closer than this clearance is a close pass (the common legal minimum) [m].
    pub close_pass: f64,
    /// Bootstrap resamples for the confidence intervals.
    pub bootstrap: usize,
    /// Seed of the resampling.
    pub seed: u64,
}

impl EvaluationConfig {
    /// Checks every value against its allowed range; errors name the key within `[evaluation]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let e = self;
        ordered("alongside", e.alongside)?;
        non_negative("width_offset", e.width_offset)?;
        positive("close_pass", e.close_pass)?;
        count("test_events", e.test_events, Range::at_least(1.0))?;
        count("bootstrap", e.bootstrap, Range::closed(10.0, 1_000_000.0))?;
        choice("scored_by", &e.scored_by);
        Ok(())
    }
}
