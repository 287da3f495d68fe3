//! One off-grid rule (docs/model.md section 2): the reward, the safety filter and the evaluation
//! value off-grid states exactly as `ValueFunction::at` does (first-order extrapolation from
//! the nearest grid point, clamped to `[-r, g(s)]`). The API's answer is checked against the
//! same function in `tests/service.rs`.

use std::ops::ControlFlow;

use cyclesafe::config::Config;
use cyclesafe::eval::{EvalInputs, EvalPolicy, PassSettings, evaluate};
use cyclesafe::nav::env::{AvState, Road};
use cyclesafe::nav::{Episode, NavSettings, PolicyId, PolicyName, QFunction, SafetyFilter, Scenario};
use cyclesafe::reach::ValueFunctionName;
use cyclesafe::reach::grid::{Axis, Grid};
use cyclesafe::reach::{Encounter, Model, ValueFunction, ValueRule};
use ndarray::{Array2, ArrayView2};

/// A value function of the paper's game on a grid far smaller than the episodes: most of
/// their states are off it. On the grid `V = 0.5 (sqrt(dx^2 + dy^2) - 1) + 0.3 dv`, so that
/// the extrapolation has a slope in every direction and the clamp to `g` matters.
fn small_value() -> ValueFunction {
    let grid = Grid::new(vec![Axis::new(-6.0, 6.0, 25), Axis::new(-3.0, 3.0, 13), Axis::new(-2.0, 2.0, 9)]);
    let values = grid.map_states(|s| (0.5 * (s[0].hypot(s[2]) - 1.0) + 0.3 * s[1]) as f32);
    let model = Model::Paper { vehicle: Config::defaults().dynamics.vehicle.input_box() };
    ValueFunction::new(grid, model, values, 1.0, 3.0)
        .with_cyclist(cyclesafe::reach::DisturbanceField::Uniform(Config::defaults().dynamics.cyclist_nominal))
}

/// The cyclist at 4 m/s from 20 m ahead, 0.5 m to the left; the human at 12 m/s.
fn scenario() -> Scenario {
    let times: Vec<f64> = (0..=40).map(|i| i as f64 * 0.1).collect();
    let cyclist = times.iter().map(|&t| [20.0 + 4.0 * t, 0.5, 4.0]).collect();
    let human = times.iter().map(|&t| AvState { x: 12.0 * t, y: 0.0, v: 12.0, yaw: 0.0 }).collect();
    let road = Road { left_line: 1.75, right_line: -1.75, left_limit: 5.25 };
    let mut s = Scenario::from_tracks(times, cyclist, human, road, 18.0);
    s.event_id = Some(1);
    s
}

/// Always the same action.
struct Always(usize, usize);

impl QFunction for Always {
    fn q_values(&self, x: ArrayView2<'_, f32>) -> anyhow::Result<Array2<f32>> {
        Ok(Array2::from_shape_fn((x.nrows(), self.1), |(_, j)| if j == self.0 { 1.0 } else { 0.0 }))
    }
}

#[test]
fn the_rule_is_bounded_by_minus_r_and_the_target() {
    let vf = small_value();
    let mut off = 0;
    for dx in [-40.0, -7.0, 0.0, 3.0, 7.0, 40.0] {
        for dv in [-25.0, -4.0, 0.0, 4.0, 25.0] {
            for dy in [-5.0, -2.5, 0.0, 0.7, 2.5, 5.0] {
                let s = [dx, dv, dy];
                let v = vf.at(&Encounter::relative(s)).unwrap();
                if v.rule == ValueRule::Extrapolated {
                    off += 1;
                    assert!((-1.0..=vf.target_at(&s)).contains(&v.value), "{s:?}: {v:?}");
                }
            }
        }
    }
    assert!(off > 100, "the probe is mostly off the grid ({off})");
}

#[test]
fn reward_filter_and_evaluation_use_the_value_functions_rule() {
    let config = Config::defaults();
    let nav = NavSettings::from_config(&config);
    let vf = small_value();
    let scenario = scenario();
    let w = &config.navigation.reward;

    // The reward: the safety term of every step is w * clip(V(s')) with V from `at`.
    let straight = nav.actions.all().find(|a| a.accel == 0.0 && a.yaw == 0.0).unwrap();
    let mut ep = Episode::new(&scenario, &nav, &vf);
    let mut off_grid_steps = 0;
    while ep.ending().is_none() {
        let record = ep.step(straight);
        let v = vf.at(&Encounter::relative(record.relative)).unwrap();
        off_grid_steps += usize::from(!v.inside());
        let want = w.safety_weight * v.value.clamp(-w.safety_clip, w.safety_clip);
        assert_eq!(record.reward.safety, want, "{:?}", record.relative);
    }
    assert!(off_grid_steps > 10, "the episode runs off the grid ({off_grid_steps} steps)");

    // The filter: its predicted value is `at` of its predicted state, and says it is off the grid.
    let settings = cyclesafe::app::recommend::filter_settings(&config, &nav);
    let filter = SafetyFilter::new(&vf, settings).unwrap();
    let ep = Episode::new(&scenario, &nav, &vf);
    let obs = ep.raw_observation();
    for action in nav.actions.all() {
        let d = filter.decide(&obs, action, &nav.actions);
        let predicted = filter.predict(&obs, action, d.cyclist);
        assert_eq!(vf.at(&predicted).unwrap().rule, ValueRule::Extrapolated);
        assert_eq!(d.predicted_value, vf.at(&predicted).unwrap().value);
        assert_eq!(d.predicted_rule, Some(ValueRule::Extrapolated));
    }

    // The evaluation: the human's trajectory is scored with `at`, and its off-grid states
    // are counted.
    let q = Always(straight.index, nav.actions.len());
    let inputs = EvalInputs {
        scenarios: std::slice::from_ref(&scenario),
        nav: &nav,
        yardsticks: vec![(ValueFunctionName::Nominal, &vf)],
        policies: vec![(PolicyId { name: PolicyName::Fisac19, seed: 1 }, &q, &vf)],
        custom: Vec::new(),
        filter: settings,
        passes: PassSettings::from_config(&config.evaluation),
    };
    let e = evaluate(&inputs, |_, _| ControlFlow::Continue(())).unwrap();
    let human = e.rows.iter().find(|r| r.policy == EvalPolicy::Human).unwrap();
    let states: Vec<[f64; 3]> = scenario.human().map(|(_, _, s)| s[0]).collect();
    assert_eq!(human.trajectory.len(), states.len());
    for (p, s) in human.trajectory.iter().zip(&states) {
        assert_eq!(p[5], vf.at(&Encounter::relative(*s)).unwrap().value, "{s:?}");
    }
    let off = states.iter().filter(|s| !vf.at(&Encounter::relative(**s)).unwrap().inside()).count();
    assert!(off > 0);
    let score = human.score(ValueFunctionName::Nominal).unwrap();
    assert_eq!(score.outside_steps, off);
    let mean = states.iter().map(|s| vf.at(&Encounter::relative(*s)).unwrap().value).sum::<f64>() / states.len() as f64;
    assert!((score.safety_factor - mean).abs() < 1e-12);
}
