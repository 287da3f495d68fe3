//! Recommendations: the greedy action of a policy's Q-values and, with the HJ safety filter,
//! the filter's decision; the same for the service and the command line.

use crate::config::Config;
use crate::nav::actions::Action;
use crate::nav::env::RawObservation;
use crate::nav::policy::greedy;
use crate::nav::{NavSettings, SafetyFilter};
use crate::reach::ValueFunction;

/// What to do for one observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The action to take.
    pub action: Action,
    /// Its lateral velocity at the observed speed [m/s], left > 0.
    pub lateral_velocity: f64,
    /// The policy's own (greedy) choice.
    pub policy_action: Action,
    /// Whether the filter replaced the policy's choice.
    pub filtered: bool,
    /// With the filter: the predicted `V` one step after the policy's choice [m].
    pub predicted_value: Option<f64>,
}

/// The safety filter of the configuration over `value`.
pub fn safety_filter<'a>(config: &Config, nav: &NavSettings, value: &'a ValueFunction) -> SafetyFilter<'a> {
    SafetyFilter::new(value, config.dynamics.vehicle, config.navigation.filter.epsilon, nav.dt, nav.max_speed)
}

/// The decision for each observation from its Q-values (same order), through `filter` when
/// given.
pub fn decide(
    nav: &NavSettings,
    filter: Option<&SafetyFilter<'_>>,
    observations: &[RawObservation],
    q: &[Vec<f32>],
) -> Vec<Decision> {
    observations
        .iter()
        .zip(q)
        .map(|(o, q_values)| {
            let chosen = nav.actions.get(greedy(q_values));
            let (action, filtered, predicted_value) = match filter {
                Some(f) => {
                    let d = f.decide(o, chosen, &nav.actions);
                    (d.action, d.replaced, Some(d.predicted_value))
                }
                None => (chosen, false, None),
            };
            Decision {
                action,
                lateral_velocity: o.speed * action.yaw.sin(),
                policy_action: chosen,
                filtered,
                predicted_value,
            }
        })
        .collect()
}
