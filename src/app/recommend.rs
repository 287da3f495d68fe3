//! Recommendations: the greedy action of a policy's Q-values and, with the HJ safety filter,
//! the filter's decision; the same for the service and the command line.

use crate::config::Config;
use crate::nav::actions::Action;
use crate::nav::env::RawObservation;
use crate::nav::filter::{FilterDecision, NoGame};
use crate::nav::policy::greedy;
use crate::nav::{FilterSettings, NavSettings, SafetyFilter};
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
    /// With the filter: what it predicted and decided.
    pub filter: Option<FilterDecision>,
}

/// The filter settings of the configuration.
pub fn filter_settings(config: &Config, nav: &NavSettings) -> FilterSettings {
    FilterSettings::of(nav, config.navigation.filter.margin, config.navigation.filter.lookahead)
}

/// The safety filter of the configuration over `value` (which must know its game).
pub fn safety_filter<'a>(
    config: &Config,
    nav: &NavSettings,
    value: &'a ValueFunction,
) -> Result<SafetyFilter<'a>, NoGame> {
    SafetyFilter::new(value, filter_settings(config, nav))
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
            let decision = filter.map(|f| f.decide(o, chosen, &nav.actions));
            let (action, filtered) = decision.map_or((chosen, false), |d| (d.action, d.replaced));
            Decision {
                action,
                lateral_velocity: o.speed * action.yaw.sin(),
                policy_action: chosen,
                filtered,
                filter: decision,
            }
        })
        .collect()
}
