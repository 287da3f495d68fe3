//! The evaluation of MODEL.md section 6 (the paper's Table I): the human driver, `fisac19`,
//! `ours` and `ours` with the HJ safety filter on held-out events, every trajectory scored by
//! one value function, with 95 % bootstrap confidence intervals over events.
//!
//! Conventions (stated with every table):
//! - a trajectory's states are its initial state and the state after every step (for the
//!   human driver: every recorded sample);
//! - a state off the value function's grid is scored by first-order extrapolation from the
//!   nearest grid point ([`value_extrapolated`]); such states are counted;
//! - time: the time to reach the goal; an episode that does not reach it counts with its
//!   time limit (so failing is never faster than arriving);
//! - collisions: states within the collision disc; a policy's episode ends at its first,
//!   the logged human trajectory goes on (so a human event may count several).

pub mod table;

use std::ops::ControlFlow;

use serde::{Deserialize, Serialize};

use crate::config::ValueFunctionName;
use crate::nav::env::value_extrapolated;
use crate::nav::rollout::{EpisodeResult, run_greedy};
use crate::nav::{Ending, NavSettings, PolicyName, QFunction, SafetyFilter, Scenario};
use crate::reach::ValueFunction;
pub use table::{Difference, Interval, TableRow, Tables, bootstrap_table, markdown_table};

/// The rows of Table I.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
pub enum EvalPolicy {
    /// The logged trajectory.
    #[serde(rename = "human")]
    Human,
    /// DQN with `V_nominal`.
    #[serde(rename = "fisac19")]
    Fisac19,
    /// DQN with `V_comfort`.
    #[serde(rename = "ours")]
    Ours,
    /// `ours` through the HJ safety filter (with `V_comfort`).
    #[serde(rename = "ours+filter")]
    OursFiltered,
}

impl EvalPolicy {
    /// Every row, in the table's order.
    pub const ALL: [EvalPolicy; 4] = [Self::Human, Self::Fisac19, Self::Ours, Self::OursFiltered];

    /// The name in tables, files and the store.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Human => "human",
            Self::Fisac19 => "fisac19",
            Self::Ours => "ours",
            Self::OursFiltered => "ours+filter",
        }
    }

    /// The name as stored.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.as_str() == s)
    }

    /// The trained policy it runs, if any.
    pub fn policy(self) -> Option<PolicyName> {
        match self {
            Self::Human => None,
            Self::Fisac19 => Some(PolicyName::Fisac19),
            Self::Ours | Self::OursFiltered => Some(PolicyName::Ours),
        }
    }
}

/// How the error of a cancelled evaluation begins.
pub const CANCELLED: &str = "the evaluation was cancelled";

/// One point of a trajectory: `[t, x, y, cyclist x, cyclist y, V]` in the road frame.
pub type TrajectoryPoint = [f64; 6];

/// One event under one policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct EventRow {
    /// The store's event id.
    pub event_id: i64,
    /// The policy.
    pub policy: EvalPolicy,
    /// Mean scored value along the trajectory [m].
    pub safety_factor: f64,
    /// States with `V <= 0`.
    pub unsafe_steps: usize,
    /// States scored.
    pub steps: usize,
    /// Time to the goal, or `None` when it was not reached [s].
    pub time_to_goal_s: Option<f64>,
    /// The time counted in the table: `time_to_goal_s`, or the time limit [s].
    pub time_counted_s: f64,
    /// States within the collision disc.
    pub collisions: usize,
    /// Whether the goal was reached.
    pub goal_reached: bool,
    /// How the episode ended.
    pub ending: Ending,
    /// Steps at which the safety filter replaced the action.
    pub filter_interventions: usize,
    /// States off the grid (scored at the nearest grid point).
    pub outside_steps: usize,
    /// The trajectory.
    #[schema(value_type = Vec<Vec<f64>>)]
    pub trajectory: Vec<TrajectoryPoint>,
}

/// What the evaluation needs.
pub struct EvalInputs<'a> {
    /// The held-out scenarios.
    pub scenarios: &'a [Scenario],
    /// Navigation settings.
    pub nav: &'a NavSettings,
    /// The value function that scores every row, and its name.
    pub scored_by: (ValueFunctionName, &'a ValueFunction),
    /// Each trained policy with its Q-function and its own value function (reward, filter).
    pub policies: Vec<(PolicyName, &'a dyn QFunction, &'a ValueFunction)>,
    /// The filter's settings: the vehicle's control box and epsilon.
    pub filter: (crate::reach::sets::InputBox, f64),
}

/// A whole evaluation: per-event rows, ready for the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Which value function scored it.
    pub scored_by: ValueFunctionName,
    /// Rows, event by event, in the order of [`EvalPolicy::ALL`].
    pub rows: Vec<EventRow>,
    /// Rows of Table I that could not be run (a policy that is not trained).
    pub missing: Vec<EvalPolicy>,
}

/// What a row is about, besides its states.
struct RowHead {
    event_id: i64,
    policy: EvalPolicy,
    ending: Ending,
    time_limit: f64,
    interventions: usize,
}

/// A trajectory's states: time, AV position, cyclist position, relative state.
type Points = Vec<(f64, [f64; 2], [f64; 2], [f64; 3])>;

fn score(head: RowHead, points: Points, value: &ValueFunction, radius: f64) -> EventRow {
    let RowHead { event_id, policy, ending, time_limit, interventions } = head;
    let mut trajectory = Vec::with_capacity(points.len());
    let (mut sum, mut unsafe_steps, mut collisions, mut outside) = (0.0, 0, 0, 0);
    for (t, av, cyclist, s) in &points {
        let v = value_extrapolated(value, *s);
        outside += usize::from(!value.grid().contains(*s));
        sum += v;
        unsafe_steps += usize::from(v <= 0.0);
        collisions += usize::from(s[0].hypot(s[2]) - radius <= 0.0);
        trajectory.push([*t, av[0], av[1], cyclist[0], cyclist[1], v]);
    }
    let goal_reached = ending == Ending::Goal;
    let end_time = points.last().map_or(0.0, |p| p.0);
    EventRow {
        event_id,
        policy,
        safety_factor: sum / points.len().max(1) as f64,
        unsafe_steps,
        steps: points.len(),
        time_to_goal_s: goal_reached.then_some(end_time),
        time_counted_s: if goal_reached { end_time } else { time_limit },
        collisions,
        goal_reached,
        ending,
        filter_interventions: interventions,
        outside_steps: outside,
        trajectory,
    }
}

fn human_row(scenario: &Scenario, value: &ValueFunction, radius: f64) -> EventRow {
    let points = scenario
        .human()
        .map(|(t, av, s)| {
            let c = [av.x + s[0], av.y + s[2]];
            (t, [av.x, av.y], c, s)
        })
        .collect();
    // The human's last position is the goal: the logged drive reaches it by definition.
    let head = RowHead {
        event_id: scenario.event_id.unwrap_or(-1),
        policy: EvalPolicy::Human,
        ending: Ending::Goal,
        time_limit: scenario.time_limit,
        interventions: 0,
    };
    score(head, points, value, radius)
}

fn policy_row(
    scenario: &Scenario,
    policy: EvalPolicy,
    result: &EpisodeResult,
    value: &ValueFunction,
    radius: f64,
) -> EventRow {
    let start = scenario.start();
    let c0 = scenario.cyclist_at(0.0);
    let mut points =
        vec![(0.0, [start.x, start.y], [c0[0], c0[1]], [c0[0] - start.x, c0[2] - start.v, c0[1] - start.y])];
    for r in &result.records {
        let c = scenario.cyclist_at(r.t);
        points.push((r.t, [r.av.x, r.av.y], [c[0], c[1]], r.relative));
    }
    let head = RowHead {
        event_id: scenario.event_id.unwrap_or(-1),
        policy,
        ending: result.ending,
        time_limit: scenario.time_limit,
        interventions: result.interventions,
    };
    score(head, points, value, radius)
}

/// Runs every row of Table I on every scenario. `progress` sees the fraction done and may
/// stop the evaluation (between policies) by returning `Break`.
pub fn evaluate(
    inputs: &EvalInputs<'_>,
    mut progress: impl FnMut(f64, &str) -> ControlFlow<()>,
) -> anyhow::Result<Evaluation> {
    let (scored_by, value) = inputs.scored_by;
    let radius = inputs.nav.collision_radius;
    let refs: Vec<&Scenario> = inputs.scenarios.iter().collect();
    let mut rows: Vec<EventRow> = inputs.scenarios.iter().map(|s| human_row(s, value, radius)).collect();
    let mut missing = Vec::new();
    let runs = EvalPolicy::ALL.len() as f64;
    for (k, policy) in EvalPolicy::ALL.into_iter().enumerate().skip(1) {
        if progress(k as f64 / runs, policy.as_str()).is_break() {
            anyhow::bail!("{CANCELLED} before {}", policy.as_str());
        }
        let name = policy.policy().expect("trained policies after the human row");
        let Some((_, q, own)) = inputs.policies.iter().find(|(n, _, _)| *n == name) else {
            missing.push(policy);
            continue;
        };
        let filter = (policy == EvalPolicy::OursFiltered)
            .then(|| SafetyFilter::new(own, inputs.filter.0, inputs.filter.1, inputs.nav.dt, inputs.nav.max_speed));
        let results = run_greedy(*q, &refs, inputs.nav, own, filter.as_ref(), true, |_| {})?;
        rows.extend(refs.iter().zip(&results).map(|(s, r)| policy_row(s, policy, r, value, radius)));
    }
    let _ = progress(1.0, "done");
    Ok(Evaluation { scored_by, rows, missing })
}

/// Runs the evaluation and makes its summary (Table I with bootstrap intervals, Markdown,
/// wall time).
pub fn evaluate_with_table(
    inputs: &EvalInputs<'_>,
    bootstrap: usize,
    seed: u64,
    progress: impl FnMut(f64, &str) -> ControlFlow<()>,
) -> anyhow::Result<(Evaluation, crate::store::evaluations::RunSummary)> {
    let started = std::time::Instant::now();
    let evaluation = evaluate(inputs, progress)?;
    let tables = bootstrap_table(&evaluation.rows, bootstrap, seed);
    let markdown = markdown_table(&tables, evaluation.scored_by, bootstrap);
    let summary = crate::store::evaluations::RunSummary {
        table: tables.rows,
        differences: tables.differences,
        missing: evaluation.missing.clone(),
        bootstrap,
        events: inputs.scenarios.len(),
        wall_time_s: started.elapsed().as_secs_f64(),
        markdown,
    };
    Ok((evaluation, summary))
}

#[cfg(test)]
mod tests {
    use ndarray::{Array2, ArrayView2};

    use super::*;
    use crate::config::Config;
    use crate::nav::env::{AvState, Road};
    use crate::reach::grid::{Axis, Grid};

    /// A Q-function preferring one fixed action.
    struct Always(usize, usize);

    impl QFunction for Always {
        fn q_values(&self, x: ArrayView2<'_, f32>) -> anyhow::Result<Array2<f32>> {
            Ok(Array2::from_shape_fn((x.nrows(), self.1), |(_, j)| if j == self.0 { 1.0 } else { 0.0 }))
        }
    }

    fn clearance() -> ValueFunction {
        let grid = Grid::new([Axis::new(-20.0, 40.0, 61), Axis::new(-10.0, 10.0, 21), Axis::new(-4.0, 4.0, 17)]);
        ValueFunction::new(grid, grid.map_states(|s| (s[0].hypot(s[2]) - 1.0) as f32))
    }

    /// A cyclist at 3 m/s 20 m ahead on a narrow lane; the human slows behind it and stops
    /// at 30 m after 3 s.
    fn scenario(id: i64) -> Scenario {
        let times: Vec<f64> = (0..=30).map(|i| i as f64 * 0.1).collect();
        let cyclist = times.iter().map(|&t| [20.0 + 3.0 * t, 0.0, 3.0]).collect();
        let human = times.iter().map(|&t| AvState { x: 10.0 * t, y: 0.0, v: 10.0, yaw: 0.0 }).collect();
        let road = Road { left_line: 0.9, right_line: -0.9, left_limit: 0.9 };
        let mut s = Scenario::from_tracks(times, cyclist, human, road, 16.0);
        s.event_id = Some(id);
        s
    }

    #[test]
    fn rows_score_collisions_time_and_the_filter() {
        let config = Config::defaults();
        let nav = NavSettings::from_config(&config);
        let vf = clearance();
        let floor = nav.actions.all().find(|a| a.accel == 2.0 && a.yaw == 0.0).unwrap().index;
        let reckless = Always(floor, nav.actions.len());
        // The policies' own value function: a headway rule, V = dx + 2 dv - 1 (braking raises
        // it), so that u* brakes.
        let grid = *vf.grid();
        let headway = ValueFunction::new(grid, grid.map_states(|s| (s[0] + 2.0 * s[1] - 1.0) as f32));
        let scenarios = [scenario(1), scenario(2)];
        let inputs = EvalInputs {
            scenarios: &scenarios,
            nav: &nav,
            scored_by: (ValueFunctionName::Nominal, &vf),
            policies: vec![(PolicyName::Fisac19, &reckless, &headway), (PolicyName::Ours, &reckless, &headway)],
            filter: (crate::reach::ReachProblem::from_config(&config).vehicle, 0.5),
        };
        let e = evaluate(&inputs, |_, _| ControlFlow::Continue(())).unwrap();
        assert!(e.missing.is_empty());
        assert_eq!(e.rows.len(), 8);
        let human = &e.rows[0];
        assert_eq!((human.policy, human.steps, human.goal_reached), (EvalPolicy::Human, 31, true));
        assert_eq!(human.time_to_goal_s, Some(3.0));
        // In this made-up event the human's gap shrinks from 20 m to -1 m (it drives through
        // the cyclist), so its last states are collisions.
        let gaps: Vec<f64> = human.trajectory.iter().map(|p| p[3] - p[1]).collect();
        assert_eq!(human.collisions, gaps.iter().filter(|g| g.abs() <= 1.0).count());
        let fisac = e.rows.iter().find(|r| r.policy == EvalPolicy::Fisac19).unwrap();
        assert_eq!(fisac.ending, Ending::Collision);
        assert!(fisac.collisions >= 1 && !fisac.goal_reached);
        assert_eq!(fisac.time_counted_s, 16.0, "a missed goal counts the time limit");
        let filtered = e.rows.iter().find(|r| r.policy == EvalPolicy::OursFiltered).unwrap();
        assert!(filtered.filter_interventions > 0);
        assert_eq!(filtered.collisions, 0, "{filtered:?}");
        // The safety factor is the mean of the trajectory's values.
        let mean = filtered.trajectory.iter().map(|p| p[5]).sum::<f64>() / filtered.steps as f64;
        assert!((filtered.safety_factor - mean).abs() < 1e-12);
        // Cancelling between policies stops the evaluation.
        let mut calls = 0;
        let err = evaluate(&inputs, |_, _| {
            calls += 1;
            if calls > 1 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        })
        .unwrap_err();
        assert!(err.to_string().contains("cancelled before ours"), "{err}");
        let table = bootstrap_table(&e.rows, 100, 1).rows;
        assert_eq!(table.len(), 4);
        assert_eq!(table[1].collisions.estimate, (fisac.collisions * 2) as f64);
    }
}
