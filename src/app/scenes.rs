//! What a scene's value answers, for every door (`POST /v1/scenes/value`, `cyclesafe scene`,
//! the Python package): the critical cyclist, the scene's value and whether the cyclists'
//! escapes conflict, by the safety filter with the road open (docs/model.md section 5a).

use super::inputs::RANGE_BOUND;
use super::recommend::safety_filter;
use crate::config::Config;
use crate::nav::NavSettings;
use crate::nav::env::RawObservation;
use crate::reach::{Encounter, StateError, TimedQuery, ValueFunction};

/// What a conflict flag covers, said with every scene answer.
pub const CONFLICT_SCOPE: &str = "A conflict is looked for one step ahead (with the filter's lookahead): a conflict that \
     comes later is not flagged, so its absence is no certificate; the scene's value is optimistic wherever the \
     cyclists' pairwise escapes differ.";

pub use crate::nav::filter::critical;

/// Whether the escapes of `cyclists` (each `[dx, dv, dy]`) conflict for the vehicle at
/// `speed`: every cyclist's value above the filter's margin, yet no action keeps them all
/// above it, by the safety filter on `value` at its full horizon with the road left open
/// (no lanes given). `None` where the filter cannot be built on `value`.
pub fn open_road_conflict(
    config: &Config,
    nav: &NavSettings,
    value: &ValueFunction,
    speed: f64,
    cyclists: &[[f64; 3]],
) -> Option<bool> {
    let filter = safety_filter(config, nav, value).ok()?;
    let scene: Vec<RawObservation> = cyclists
        .iter()
        .map(|&[dx, dv, dy]| RawObservation {
            dx,
            dv,
            dy,
            speed,
            lane_left: RANGE_BOUND,
            lane_right: RANGE_BOUND,
            goal_distance: 0.0,
            yaw: 0.0,
        })
        .collect();
    Some(filter.decide_scene(&scene, nav.actions.get(0), &nav.actions).conflict)
}

/// A scene's value: each cyclist's answer in order, the critical one, the scene's value and
/// the conflict flag (none without the vehicle's speed, which the filter's prediction needs).
#[derive(Clone, Debug)]
pub struct SceneValue {
    /// Each cyclist's answer.
    pub answers: Vec<TimedQuery>,
    /// The critical cyclist.
    pub critical: usize,
    /// The smallest value [m].
    pub value: f64,
    /// Whether the cyclists' escapes conflict, with the road open (when asked).
    pub conflict: Option<bool>,
}

/// Values a scene of `cyclists` (checked states sharing the vehicle's speed) at `horizon`
/// (checked to lie in `(0, T]`), and with `conflict` looks for a conflict (one filter
/// decision over the scene, about 35 k predicted values); an error names the cyclist whose
/// state cannot be valued.
pub fn value_scene(
    config: &Config,
    value: &ValueFunction,
    cyclists: &[Encounter],
    horizon: Option<f64>,
    conflict: bool,
) -> Result<SceneValue, (usize, StateError)> {
    let answers = cyclists
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let answer = value.query_timed(e, horizon).map_err(|err| (i, err))?;
            Ok(answer.expect("a horizon checked to lie in (0, T]"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let values: Vec<f64> = answers.iter().map(|t| t.query.value).collect();
    let critical = critical(&values);
    let relative: Vec<[f64; 3]> = cyclists.iter().map(|e| [e.dx, e.dv, e.dy]).collect();
    let conflict = cyclists
        .first()
        .and_then(|e| e.speed)
        .filter(|_| conflict)
        .and_then(|speed| open_road_conflict(config, &NavSettings::from_config(config), value, speed, &relative));
    Ok(SceneValue { value: values.get(critical).copied().unwrap_or(f64::INFINITY), answers, critical, conflict })
}
