//! The least-restrictive HJ safety filter (MODEL.md section 4, beyond the paper): the
//! policy's action stands unless it would take the AV to a state with `V <= epsilon`; then
//! it is replaced by the discrete action closest to the HJ optimal safe control `u*(s)`.
//!
//! The next state is predicted one step ahead from the observation alone (nothing of the
//! cyclist's future is used): the cyclist keeps its speed and line, the AV moves as in the
//! simulator.

use serde::Serialize;

use super::actions::{Action, ActionSet};
use super::env::RawObservation;
use crate::reach::ValueFunction;
use crate::reach::sets::InputBox;

/// The filter around a value function.
#[derive(Clone, Copy, Debug)]
pub struct SafetyFilter<'a> {
    value: &'a ValueFunction,
    vehicle: InputBox,
    epsilon: f64,
    dt: f64,
    max_speed: f64,
}

/// What the filter decided for one observation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FilterDecision {
    /// The action to take.
    pub action: Action,
    /// Whether the policy's action was replaced.
    pub replaced: bool,
    /// The predicted `V` after the policy's action.
    pub predicted_value: f64,
}

impl<'a> SafetyFilter<'a> {
    /// A filter replacing actions that lead to `V <= epsilon`, with `vehicle` the control box
    /// of `u*`, for steps of `dt` and speeds up to `max_speed`.
    pub fn new(value: &'a ValueFunction, vehicle: InputBox, epsilon: f64, dt: f64, max_speed: f64) -> Self {
        Self { value, vehicle, epsilon, dt, max_speed }
    }

    /// The relative state one step after `action`.
    pub fn predict(&self, obs: &RawObservation, action: Action) -> [f64; 3] {
        let dt = self.dt;
        let cyclist_speed = obs.dv + obs.speed * obs.yaw.cos();
        let v_next = (obs.speed + action.accel * dt).clamp(0.0, self.max_speed);
        [
            obs.dx + (cyclist_speed - obs.speed * action.yaw.cos()) * dt,
            cyclist_speed - v_next * action.yaw.cos(),
            obs.dy - obs.speed * action.yaw.sin() * dt,
        ]
    }

    /// The HJ optimal safe control `(a_v, w_v)` at the observation's state (from the
    /// gradient at the nearest grid point off the grid; hardest braking, straight, for a
    /// state that is not finite).
    pub fn optimal_control(&self, obs: &RawObservation) -> [f64; 2] {
        self.value.query(obs.relative(), &self.vehicle).map_or([self.vehicle.accel.lo, 0.0], |q| q.optimal_control)
    }

    /// Keeps `chosen` or replaces it.
    pub fn decide(&self, obs: &RawObservation, chosen: Action, actions: &ActionSet) -> FilterDecision {
        // A prediction that is not finite counts as unsafe.
        let predicted_value = self.value.at(self.predict(obs, chosen)).map_or(f64::NEG_INFINITY, |v| v.value);
        if predicted_value > self.epsilon {
            return FilterDecision { action: chosen, replaced: false, predicted_value };
        }
        let [a, w] = self.optimal_control(obs);
        let spans = [
            self.vehicle.accel.hi - self.vehicle.accel.lo,
            self.vehicle.lateral_velocity.hi - self.vehicle.lateral_velocity.lo,
        ];
        let safe = actions.closest(a, w, obs.speed, spans);
        FilterDecision { action: safe, replaced: safe.index != chosen.index, predicted_value }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::nav::env::{AvState, Ending, Episode, NavSettings, Road, Scenario};

    #[test]
    fn the_filter_makes_a_reckless_policy_brake_behind_a_slow_cyclist() {
        let config = Config::defaults();
        let problem = crate::app::reach_problem(&config);
        let solution = problem.solve(&problem.nominal_game(), |_| std::ops::ControlFlow::Continue(())).unwrap();
        let vf = problem.value_function(solution.values);
        let nav = NavSettings::from_config(&config);
        // A cyclist at 3 m/s 30 m ahead on a lane too narrow to pass; the AV starts at
        // 14 m/s (the human then drives at 8 m/s to a goal beyond the cyclist) and the reckless policy floors it.
        let times: Vec<f64> = (0..=60).map(|i| i as f64 * 0.1).collect();
        let cyclist = times.iter().map(|&t| [30.0 + 3.0 * t, 0.0, 3.0]).collect();
        let human = times
            .iter()
            .map(|&t| AvState { x: 8.0 * t, y: 0.0, v: if t == 0.0 { 14.0 } else { 8.0 }, yaw: 0.0 })
            .collect();
        let road = Road { left_line: 0.9, right_line: -0.9, left_limit: 0.9 };
        let fast = Scenario::from_tracks(times, cyclist, human, road, 20.0);
        let floor = nav.actions.all().find(|a| a.accel == 2.0 && a.yaw == 0.0).unwrap();
        let filter = SafetyFilter::new(&vf, problem.vehicle, 0.5, nav.dt, nav.max_speed);
        let run = |filtered: bool| {
            let mut ep = Episode::new(&fast, &nav, &vf);
            let mut interventions = 0;
            while ep.ending().is_none() {
                let mut action = floor;
                if filtered {
                    let d = filter.decide(&ep.raw_observation(), floor, &nav.actions);
                    interventions += usize::from(d.replaced);
                    action = d.action;
                }
                ep.step(action);
            }
            (ep.ending().unwrap(), interventions)
        };
        assert_eq!(run(false).0, Ending::Collision);
        let (ending, interventions) = run(true);
        assert_ne!(ending, Ending::Collision, "the filter avoids the collision");
        assert!(interventions > 0);
        // A harmless observation is left alone.
        let far = RawObservation {
            dx: 35.0,
            dv: 0.0,
            dy: 0.0,
            speed: 10.0,
            lane_left: 1.0,
            lane_right: 1.0,
            goal_distance: 50.0,
            yaw: 0.0,
        };
        assert!(!filter.decide(&far, floor, &nav.actions).replaced);
    }

    #[test]
    fn prediction_matches_the_simulator_for_a_cyclist_at_constant_speed() {
        let config = Config::defaults();
        let nav = NavSettings::from_config(&config);
        let grid = crate::reach::grid::Grid::new([
            crate::reach::grid::Axis::new(-20.0, 40.0, 7),
            crate::reach::grid::Axis::new(-10.0, 10.0, 5),
            crate::reach::grid::Axis::new(-4.0, 4.0, 5),
        ]);
        let vf = ValueFunction::new(grid, grid.map_states(|s| s[0] as f32), 1.0);
        let times: Vec<f64> = (0..=30).map(|i| i as f64 * 0.1).collect();
        let cyclist = times.iter().map(|&t| [12.0 + 4.0 * t, 0.5, 4.0]).collect();
        let human = times.iter().map(|&t| AvState { x: 9.0 * t, y: 0.0, v: 9.0, yaw: 0.0 }).collect();
        let road = Road { left_line: 1.75, right_line: -1.75, left_limit: 5.0 };
        let scenario = Scenario::from_tracks(times, cyclist, human, road, 20.0);
        let filter = SafetyFilter::new(&vf, config.dynamics.vehicle, 0.5, nav.dt, nav.max_speed);
        // From a straight start and from a yawed one (after a step steering left).
        let left = nav.actions.all().find(|a| a.accel == 0.0 && a.yaw > 0.09).unwrap();
        for first in [None, Some(left)] {
            for action in nav.actions.all() {
                let mut ep = Episode::new(&scenario, &nav, &vf);
                if let Some(a) = first {
                    ep.step(a);
                }
                let predicted = filter.predict(&ep.raw_observation(), action);
                let actual = ep.step(action).relative;
                for d in 0..3 {
                    assert!(
                        (predicted[d] - actual[d]).abs() < 1e-9,
                        "{first:?} {action:?}: {predicted:?} vs {actual:?}"
                    );
                }
            }
        }
    }
}
