//! The evaluation of docs/model.md, "The evaluation" (the paper's Table I): the human driver
//! and every training run of `fisac19` and `ours`, each also through the HJ safety filter,
//! on held-out events, every trajectory scored by every value function (`V_nominal` and
//! `V_comfort`), with 95 % bootstrap intervals over events and seeds. A filtered row is run
//! once per yardstick, with the filter deciding by that yardstick's value function: the
//! table scored by `V` shows the filter that keeps `V` up.
//!
//! Conventions (stated with every table):
//! - a trajectory's states are its initial state and the state after every step (for the
//!   human driver: every recorded sample);
//! - a state off the value function's grid is scored by the value function's one off-grid
//!   rule ([`ValueFunction::at`]: first-order extrapolation from the nearest grid point,
//!   clamped to `[-r, g(s)]`); such states are counted;
//! - time: the time to reach the goal; an episode that does not reach it counts with its
//!   time limit (so failing is never faster than arriving);
//! - collisions: states within the collision disc; a policy's episode ends at its first,
//!   the logged human trajectory goes on (so a human event may count several).

pub mod settings;
pub mod table;

use std::ops::ControlFlow;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use crate::nav::env::AvState;
use crate::nav::rollout::{EpisodeResult, run_greedy};
use crate::nav::{Ending, FilterSettings, NavSettings, PolicyId, PolicyName, QFunction, SafetyFilter, Scenario};
use crate::reach::ValueFunctionName;
use crate::reach::{Encounter, TimeToUnsafe, ValueFunction};
pub use settings::EvaluationConfig;
pub use table::{Difference, Estimate, TableRow, TableSettings, Tables, bootstrap_table, markdown_table};

/// The name of a policy brought by a user (docs/model.md, "Anyone's policy"): 1 to 32
/// characters of `a-z`, `0-9`, `_` and `-`, starting with a letter, and none of the
/// built-in rows' names. Kept inline so that [`EvalPolicy`] stays `Copy`.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PolicyLabel {
    len: u8,
    bytes: [u8; PolicyLabel::MAX],
}

impl PolicyLabel {
    /// The longest name.
    pub const MAX: usize = 32;

    /// The label `name`, or what is wrong with it.
    pub fn new(name: &str) -> Result<Self, String> {
        let ok = |c: char| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-';
        if name.is_empty() || name.len() > Self::MAX {
            return Err(format!("a policy name has 1 to {} characters, not {} ({name:?})", Self::MAX, name.len()));
        }
        if !name.starts_with(|c: char| c.is_ascii_lowercase()) || !name.chars().all(ok) {
            return Err(format!(
                "policy name {name:?}: use a-z, 0-9, `_` and `-`, starting with a letter (for example `my-dqn`)"
            ));
        }
        if EvalPolicy::BUILT_IN.iter().any(|p| p.as_str() == name) {
            return Err(format!("policy name {name:?} is taken by a built-in row of Table I; choose another"));
        }
        let mut bytes = [0; Self::MAX];
        bytes[..name.len()].copy_from_slice(name.as_bytes());
        Ok(Self { len: name.len() as u8, bytes })
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).expect("built from a str of ASCII")
    }
}

impl std::fmt::Debug for PolicyLabel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// The rows of Table I: the built-in ones and any policy a user brings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum EvalPolicy {
    /// The logged trajectory (`human`).
    Human,
    /// DQN with `V_nominal` (`fisac19`).
    Fisac19,
    /// `fisac19` through the HJ safety filter (deciding by the yardstick's value function;
    /// `fisac19+filter`).
    Fisac19Filtered,
    /// DQN with `V_comfort` (`ours`).
    Ours,
    /// `ours` through the HJ safety filter (deciding by the yardstick's value function;
    /// `ours+filter`).
    OursFiltered,
    /// A user's ONNX policy, by its name (run without the filter).
    Custom(PolicyLabel),
}

impl TryFrom<String> for EvalPolicy {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        Self::parse(&s)
    }
}

impl From<EvalPolicy> for String {
    fn from(p: EvalPolicy) -> String {
        p.as_str().to_owned()
    }
}

impl utoipa::PartialSchema for EvalPolicy {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        utoipa::openapi::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::String)
            .description(Some(
                "A row of Table I: `human`, `fisac19`, `fisac19+filter`, `ours`, `ours+filter`, or the name of a \
                 policy the evaluation was given (1 to 32 of a-z, 0-9, `_`, `-`, starting with a letter)",
            ))
            .pattern(Some("^(fisac19\\+filter|ours\\+filter|[a-z][a-z0-9_-]{0,31})$"))
            .examples([serde_json::json!("ours")])
            .into()
    }
}

impl utoipa::ToSchema for EvalPolicy {}

impl EvalPolicy {
    /// Every built-in row, in the table's order (a user's policies follow them).
    pub const BUILT_IN: [EvalPolicy; 5] =
        [Self::Human, Self::Fisac19, Self::Fisac19Filtered, Self::Ours, Self::OursFiltered];

    /// The name in tables, files and the store.
    pub fn as_str(&self) -> &str {
        match self {
            Self::Human => "human",
            Self::Fisac19 => "fisac19",
            Self::Fisac19Filtered => "fisac19+filter",
            Self::Ours => "ours",
            Self::OursFiltered => "ours+filter",
            Self::Custom(label) => label.as_str(),
        }
    }

    /// Whether the row runs through the safety filter.
    pub fn is_filtered(self) -> bool {
        matches!(self, Self::Fisac19Filtered | Self::OursFiltered)
    }

    /// The same policy without the filter (itself for an unfiltered row).
    pub fn unfiltered(self) -> Self {
        match self {
            Self::Fisac19Filtered => Self::Fisac19,
            Self::OursFiltered => Self::Ours,
            other => other,
        }
    }

    /// A built-in row by name, or a user's policy by a valid name.
    pub fn parse(s: &str) -> Result<Self, String> {
        match Self::BUILT_IN.into_iter().find(|p| p.as_str() == s) {
            Some(p) => Ok(p),
            None => PolicyLabel::new(s).map(Self::Custom),
        }
    }

    /// The row of a trained policy run without the filter.
    pub fn from(name: PolicyName) -> Self {
        match name {
            PolicyName::Fisac19 => Self::Fisac19,
            PolicyName::Ours => Self::Ours,
        }
    }

    /// The trained policy it runs, if any.
    pub fn policy(self) -> Option<PolicyName> {
        match self {
            Self::Human | Self::Custom(_) => None,
            Self::Fisac19 | Self::Fisac19Filtered => Some(PolicyName::Fisac19),
            Self::Ours | Self::OursFiltered => Some(PolicyName::Ours),
        }
    }

    /// Its place in the table: the built-in rows in order, then a user's policies by name.
    pub fn order(&self) -> (usize, &str) {
        match Self::BUILT_IN.iter().position(|p| p == self) {
            Some(k) => (k, ""),
            None => (Self::BUILT_IN.len(), self.as_str()),
        }
    }

    /// The policies of `rows`, in the table's order.
    pub fn present_in(rows: &[EventRow]) -> Vec<EvalPolicy> {
        let mut present: Vec<EvalPolicy> = Vec::new();
        for r in rows {
            if !present.contains(&r.policy) {
                present.push(r.policy);
            }
        }
        present.sort_by(|a, b| a.order().cmp(&b.order()));
        present
    }
}

/// The error of an evaluation stopped by its progress callback (a cancelled job).
#[derive(Debug, thiserror::Error)]
#[error("the evaluation was cancelled before {0}")]
pub struct Cancelled(pub String);

/// One point of a trajectory: `[t, x, y, cyclist x, cyclist y, V]` in the road frame, `V`
/// by the first yardstick.
pub type TrajectoryPoint = [f64; 6];

/// A trajectory scored by one value function.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Score {
    /// The value function.
    pub scored_by: ValueFunctionName,
    /// Mean value along the trajectory [m].
    pub safety_factor: f64,
    /// Mean of `min(V, 0)` along the trajectory [m] (sign-comparable with the paper's
    /// negative safety factors); absent in runs stored before it was measured.
    pub shortfall: Option<f64>,
    /// States with `V <= 0`.
    pub unsafe_steps: usize,
    /// States whose time to unsafe is under [`URGENT`] (docs/model.md section 2); absent in
    /// runs stored before it was measured.
    #[serde(default)]
    pub urgent_steps: Option<usize>,
    /// States off the grid (valued by the extrapolation rule).
    pub outside_steps: usize,
}

/// The closest moment of a pass: the vehicle alongside the cyclist (`dx` in `alongside`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Pass {
    /// The smallest edge-to-edge lateral clearance while alongside [m].
    pub clearance: f64,
    /// The vehicle's speed minus the cyclist's at that moment [m/s].
    pub speed_difference: f64,
}

/// One event under one policy (and, for a learned policy, one training run).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct EventRow {
    /// The store's event id.
    pub event_id: i64,
    /// The policy.
    pub policy: EvalPolicy,
    /// The training run (seed) of a learned policy; none for the human driver.
    pub seed: Option<u64>,
    /// For a filtered row: the value function the filter decided by (the yardstick whose
    /// table the row belongs to).
    #[serde(default)]
    pub filtered_by: Option<ValueFunctionName>,
    /// The trajectory scored by each value function.
    pub scores: Vec<Score>,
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
    /// The pass, when the vehicle came alongside the cyclist.
    pub pass: Option<Pass>,
    /// The trajectory.
    #[schema(value_type = Vec<Vec<f64>>)]
    pub trajectory: Vec<TrajectoryPoint>,
}

impl EventRow {
    /// The score by `name`, if that value function scored the row.
    pub fn score(&self, name: ValueFunctionName) -> Option<&Score> {
        self.scores.iter().find(|s| s.scored_by == name)
    }
}

/// How passes are measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PassSettings {
    /// Alongside: `dx` in `[lo, hi]` [m].
    pub alongside: (f64, f64),
    /// Centre-to-centre lateral range minus clearance [m].
    pub width_offset: f64,
}

impl PassSettings {
    /// From the configuration.
    pub fn from_config(e: &settings::EvaluationConfig) -> Self {
        Self { alongside: (e.alongside.lo, e.alongside.hi), width_offset: e.width_offset }
    }
}

impl TableSettings {
    /// From the configuration.
    pub fn from_config(e: &settings::EvaluationConfig) -> Self {
        Self {
            resamples: e.bootstrap,
            seed: e.seed,
            close_pass: e.close_pass,
            alongside: (e.alongside.lo, e.alongside.hi),
        }
    }
}

/// The yardsticks: every configured value function, `first` first; an error when `first`
/// is not configured.
pub fn yardsticks<'a>(
    first: ValueFunctionName,
    nominal: &'a ValueFunction,
    comfort: Option<&'a ValueFunction>,
) -> anyhow::Result<Vec<(ValueFunctionName, &'a ValueFunction)>> {
    let mut all = vec![(ValueFunctionName::Nominal, nominal)];
    if let Some(c) = comfort {
        all.push((ValueFunctionName::Comfort, c));
    }
    let k = all.iter().position(|(n, _)| *n == first).ok_or_else(|| {
        anyhow::anyhow!(
            "scoring by the {} value function needs it configured (comfort.map is \"none\")",
            first.as_str()
        )
    })?;
    all.swap(0, k);
    Ok(all)
}

/// A training run to evaluate: its id, Q-function and own value function (its reward).
pub type TrainedRun<'a> = (PolicyId, &'a dyn QFunction, &'a ValueFunction);

/// A user's policy to evaluate: its name and Q-function (scores per action; the greedy
/// action is taken).
pub type CustomRun<'a> = (PolicyLabel, &'a dyn QFunction);

/// What the evaluation needs.
pub struct EvalInputs<'a> {
    /// The held-out scenarios.
    pub scenarios: &'a [Scenario],
    /// Navigation settings.
    pub nav: &'a NavSettings,
    /// The value functions that score every row, the first drawn along trajectories.
    pub yardsticks: Vec<(ValueFunctionName, &'a ValueFunction)>,
    /// Each trained run with its Q-function and its own value function (its reward).
    pub policies: Vec<TrainedRun<'a>>,
    /// Users' policies, each run once without the filter.
    pub custom: Vec<CustomRun<'a>>,
    /// The safety filter's settings.
    pub filter: FilterSettings,
    /// How passes are measured.
    pub passes: PassSettings,
}

/// A whole evaluation: per-event rows, ready for the tables.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// The value functions that scored it, in order.
    pub yardsticks: Vec<ValueFunctionName>,
    /// Rows, policy by policy (in the order of [`EvalPolicy::BUILT_IN`], then the users'
    /// policies), run by run, event by event.
    pub rows: Vec<EventRow>,
    /// Rows of Table I that could not be run (a policy that is not trained).
    pub missing: Vec<EvalPolicy>,
}

/// What a row is about, besides its states.
struct RowHead {
    event_id: i64,
    policy: EvalPolicy,
    seed: Option<u64>,
    filtered_by: Option<ValueFunctionName>,
    ending: Ending,
    time_limit: f64,
    interventions: usize,
}

/// A trajectory's states: time, AV position, the (first) cyclist's position, and the states
/// as value functions take them (the relative state with the AV's speed and yaw), one per
/// cyclist seen by then: one for an event, several for a scene.
type Points = Vec<(f64, [f64; 2], [f64; 2], Vec<Encounter>)>;

/// A state is urgent when the cyclist can force a collision within this time [s]: Table I's
/// "time to unsafe under 1 s".
pub const URGENT: f64 = 1.0;

/// The trajectory scored by `value`.
fn score_by(name: ValueFunctionName, value: &ValueFunction, points: &Points) -> (Score, Vec<f64>) {
    let (mut sum, mut shortfall, mut unsafe_steps, mut outside) = (0.0, 0.0, 0, 0);
    let mut urgent = value.times_to_unsafe().map(|_| 0usize);
    let mut values = Vec::with_capacity(points.len());
    for (_, _, _, states) in points {
        // Trajectory states are finite (simulated, or imported through a parser that
        // rejects non-finite numbers). A scene's value is the smallest of its cyclists'
        // (docs/model.md section 5a), the critical cyclist's, the first among equals.
        let Some((s, valued)) = states
            .iter()
            .filter_map(|s| value.at(s).ok().map(|v| (s, v)))
            .reduce(|a, b| if b.1.value < a.1.value { b } else { a })
        else {
            continue;
        };
        let v = valued.value;
        outside += usize::from(!valued.inside());
        sum += v;
        shortfall += v.min(0.0);
        unsafe_steps += usize::from(v <= 0.0);
        if let (Some(n), Ok(Some(TimeToUnsafe::Within(t)))) = (urgent.as_mut(), value.time_to_unsafe(s)) {
            *n += usize::from(t < URGENT);
        }
        values.push(v);
    }
    let n = points.len().max(1) as f64;
    let score = Score {
        scored_by: name,
        safety_factor: sum / n,
        shortfall: Some(shortfall / n),
        unsafe_steps,
        urgent_steps: urgent,
        outside_steps: outside,
    };
    (score, values)
}

/// The closest moment while alongside.
fn pass_of(points: &Points, settings: PassSettings) -> Option<Pass> {
    points
        .iter()
        .flat_map(|(_, _, _, states)| states)
        .filter(|s| (settings.alongside.0..=settings.alongside.1).contains(&s.dx))
        .map(|s| Pass { clearance: s.dy.abs() - settings.width_offset, speed_difference: -s.dv })
        .min_by(|a, b| a.clearance.total_cmp(&b.clearance))
}

fn row(head: RowHead, points: Points, inputs: &EvalInputs<'_>) -> EventRow {
    let RowHead { event_id, policy, seed, filtered_by, ending, time_limit, interventions } = head;
    let radius = inputs.nav.collision_radius;
    let mut scores = Vec::with_capacity(inputs.yardsticks.len());
    let mut drawn = Vec::new();
    for (k, (name, value)) in inputs.yardsticks.iter().enumerate() {
        let (score, values) = score_by(*name, value, &points);
        scores.push(score);
        if k == 0 {
            drawn = values;
        }
    }
    let collisions =
        points.iter().filter(|(_, _, _, states)| states.iter().any(|s| s.dx.hypot(s.dy) - radius <= 0.0)).count();
    let trajectory = points
        .iter()
        .zip(&drawn)
        .map(|((t, av, cyclist, _), v)| [*t, av[0], av[1], cyclist[0], cyclist[1], *v])
        .collect();
    let goal_reached = ending == Ending::Goal;
    let end_time = points.last().map_or(0.0, |p| p.0);
    EventRow {
        event_id,
        policy,
        seed,
        filtered_by,
        scores,
        steps: points.len(),
        time_to_goal_s: goal_reached.then_some(end_time),
        time_counted_s: if goal_reached { end_time } else { time_limit },
        collisions,
        goal_reached,
        ending,
        filter_interventions: interventions,
        pass: pass_of(&points, inputs.passes),
        trajectory,
    }
}

fn human_row(scenario: &Scenario, inputs: &EvalInputs<'_>) -> EventRow {
    let points = scenario
        .human()
        .map(|(t, av, relative)| {
            let c = [av.x + relative[0][0], av.y + relative[0][2]];
            let states =
                relative.into_iter().map(|s| Encounter { speed: Some(av.v), yaw: av.yaw, ..Encounter::relative(s) });
            (t, [av.x, av.y], c, states.collect())
        })
        .collect();
    // The human's last position is the goal: the logged drive reaches it by definition.
    let head = RowHead {
        event_id: scenario.event_id.unwrap_or(-1),
        policy: EvalPolicy::Human,
        seed: None,
        filtered_by: None,
        ending: Ending::Goal,
        time_limit: scenario.time_limit,
        interventions: 0,
    };
    row(head, points, inputs)
}

fn policy_row(
    scenario: &Scenario,
    (policy, seed, filtered_by): (EvalPolicy, Option<u64>, Option<ValueFunctionName>),
    result: &EpisodeResult,
    inputs: &EvalInputs<'_>,
) -> EventRow {
    let start = scenario.start();
    let c0 = scenario.cyclist_at(0.0);
    let scene = |t: f64, av: &AvState| scenario.cyclists_at(t).map(|c| crate::nav::env::encounter(av, c)).collect();
    let mut points = vec![(0.0, [start.x, start.y], [c0[0], c0[1]], scene(0.0, &start))];
    for r in &result.records {
        let c = scenario.cyclist_at(r.t);
        let states = match scenario.cyclist_count() {
            1 => vec![Encounter { speed: Some(r.av.v), yaw: r.av.yaw, ..Encounter::relative(r.relative) }],
            _ => scene(r.t, &r.av),
        };
        points.push((r.t, [r.av.x, r.av.y], [c[0], c[1]], states));
    }
    let head = RowHead {
        event_id: scenario.event_id.unwrap_or(-1),
        policy,
        seed,
        filtered_by,
        ending: result.ending,
        time_limit: scenario.time_limit,
        interventions: result.interventions,
    };
    row(head, points, inputs)
}

/// Runs every row of Table I on every scenario: the human driver once, each learned policy
/// once per training run, each filtered one once per training run and yardstick (the
/// filter deciding by that yardstick's value function), and each user's policy once.
/// `progress` sees the fraction done and may stop the evaluation (between runs) by
/// returning `Break`.
pub fn evaluate(
    inputs: &EvalInputs<'_>,
    mut progress: impl FnMut(f64, &str) -> ControlFlow<()>,
) -> anyhow::Result<Evaluation> {
    anyhow::ensure!(!inputs.yardsticks.is_empty(), "no value function to score with");
    let refs: Vec<&Scenario> = inputs.scenarios.iter().collect();
    let mut rows: Vec<EventRow> = inputs.scenarios.iter().map(|s| human_row(s, inputs)).collect();
    let mut missing = Vec::new();
    // Each run: the row, the training run, and for a filtered row the yardstick it filters by.
    type Yardstick<'a> = (ValueFunctionName, &'a ValueFunction);
    let mut runs: Vec<(EvalPolicy, &TrainedRun<'_>, Option<Yardstick<'_>>)> = Vec::new();
    for policy in EvalPolicy::BUILT_IN.into_iter().skip(1) {
        let name = policy.policy().expect("trained policies after the human row");
        let before = runs.len();
        for p in inputs.policies.iter().filter(|(id, _, _)| id.name == name) {
            if policy.is_filtered() {
                runs.extend(inputs.yardsticks.iter().map(|&(n, v)| (policy, p, Some((n, v)))));
            } else {
                runs.push((policy, p, None));
            }
        }
        if runs.len() == before {
            missing.push(policy);
        }
    }
    let total = (runs.len() + inputs.custom.len()).max(1) as f64;
    for (k, (policy, (id, q, own), by)) in runs.iter().enumerate() {
        let what = match by {
            Some((name, _)) => format!("{} seed {} (filtered by V_{})", policy.as_str(), id.seed, name.as_str()),
            None => format!("{} seed {}", policy.as_str(), id.seed),
        };
        if progress(k as f64 / total, &what).is_break() {
            return Err(Cancelled(what).into());
        }
        let filter = by.map(|(_, v)| SafetyFilter::new(v, inputs.filter)).transpose()?;
        let results = run_greedy(*q, &refs, inputs.nav, own, filter.as_ref(), true, |_| {})?;
        let head = (*policy, Some(id.seed), by.map(|(n, _)| n));
        rows.extend(refs.iter().zip(&results).map(|(s, r)| policy_row(s, head, r, inputs)));
    }
    // A user's policy has no reward of its own here; the episode's reward terms (not part
    // of any score) use the first yardstick.
    let own = inputs.yardsticks[0].1;
    for (k, (label, q)) in inputs.custom.iter().enumerate() {
        let policy = EvalPolicy::Custom(*label);
        if progress((runs.len() + k) as f64 / total, policy.as_str()).is_break() {
            return Err(Cancelled(policy.as_str().to_owned()).into());
        }
        let results = run_greedy(*q, &refs, inputs.nav, own, None, true, |_| {})
            .with_context(|| format!("running the policy {}", policy.as_str()))?;
        rows.extend(refs.iter().zip(&results).map(|(s, r)| policy_row(s, (policy, None, None), r, inputs)));
    }
    let _ = progress(1.0, "done");
    Ok(Evaluation { yardsticks: inputs.yardsticks.iter().map(|(n, _)| *n).collect(), rows, missing })
}

/// Runs the evaluation and makes its summary (Table I under every yardstick with bootstrap
/// intervals over events and seeds, Markdown, wall time). `progress` may also stop it before
/// each yardstick's bootstrap.
pub fn evaluate_with_table(
    inputs: &EvalInputs<'_>,
    settings: &TableSettings,
    mut progress: impl FnMut(f64, &str) -> ControlFlow<()>,
) -> anyhow::Result<(Evaluation, RunSummary)> {
    let started = std::time::Instant::now();
    let evaluation = evaluate(inputs, &mut progress)?;
    let wall_time_s = started.elapsed().as_secs_f64();
    let summary = summary_of_rows_until(&evaluation.rows, settings, wall_time_s, |y| {
        progress(1.0, &format!("bootstrap intervals under V_{}", y.as_str())).is_continue()
    });
    match summary {
        Some(summary) => Ok((evaluation, summary)),
        None => Err(Cancelled("before the bootstrap intervals".into()).into()),
    }
}

/// Table I under every yardstick the rows were scored by (in the order of the first row's
/// scores), the per-seed rows, the differences and the Markdown of `rows`; `wall_time_s` is
/// what producing the rows took.
pub fn summary_of_rows(rows: &[EventRow], settings: &TableSettings, wall_time_s: f64) -> RunSummary {
    summary_of_rows_until(rows, settings, wall_time_s, |_| true).expect("never stopped")
}

/// [`summary_of_rows`], asking `go_on` before each yardstick's bootstrap; `None` if it said no.
fn summary_of_rows_until(
    rows: &[EventRow],
    settings: &TableSettings,
    wall_time_s: f64,
    mut go_on: impl FnMut(ValueFunctionName) -> bool,
) -> Option<RunSummary> {
    let yardsticks: Vec<ValueFunctionName> =
        rows.first().map(|r| r.scores.iter().map(|s| s.scored_by).collect()).unwrap_or_default();
    let mut tables: Vec<Tables> = Vec::with_capacity(yardsticks.len());
    for &y in &yardsticks {
        if !go_on(y) {
            return None;
        }
        tables.push(bootstrap_table(rows, y, settings));
    }
    let markdown = tables.iter().map(|t| markdown_table(t, settings)).collect::<Vec<_>>().join("\n");
    let present = |p: EvalPolicy| rows.iter().any(|r| r.policy == p);
    let count = |f: &dyn Fn(&EventRow) -> Option<i64>| {
        rows.iter().filter_map(f).collect::<std::collections::BTreeSet<_>>().len()
    };
    Some(RunSummary {
        tables,
        missing: EvalPolicy::BUILT_IN.into_iter().filter(|p| !present(*p)).collect(),
        bootstrap: settings.resamples,
        events: count(&|r| Some(r.event_id)),
        seeds: count(&|r| r.seed.map(|s| s as i64)),
        wall_time_s,
        markdown,
    })
}

/// What a run's summary holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RunSummary {
    /// Table I under each value function (yardstick), the run's `scored_by` first: the
    /// policies over all seeds, the per-seed rows and the paired differences.
    pub tables: Vec<Tables>,
    /// Rows that could not be run (an untrained policy).
    pub missing: Vec<EvalPolicy>,
    /// Bootstrap resamples of the intervals.
    pub bootstrap: usize,
    /// Test events evaluated.
    pub events: usize,
    /// Training runs (seeds) per learned policy.
    pub seeds: usize,
    /// Wall time of the evaluation [s].
    pub wall_time_s: f64,
    /// Table I as Markdown.
    pub markdown: String,
}

/// The rows as CSV (no trajectories): one line per event, policy and seed, with a
/// safety factor, shortfall, unsafe, urgent (time to unsafe under [`URGENT`]) and off-grid
/// count per value function.
pub fn to_csv(rows: &[EventRow]) -> Result<String, csv::Error> {
    let mut yardsticks: Vec<ValueFunctionName> =
        rows.iter().flat_map(|r| r.scores.iter().map(|s| s.scored_by)).collect();
    yardsticks.dedup();
    yardsticks.sort_by_key(|y| y.as_str());
    yardsticks.dedup();
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = ["event_id", "policy", "seed", "filtered_by"].map(String::from).to_vec();
    for y in &yardsticks {
        for what in ["safety_factor", "shortfall", "unsafe_steps", "urgent_steps", "outside_steps"] {
            header.push(format!("{what}_{}", y.as_str()));
        }
    }
    header.extend(
        [
            "steps",
            "time_to_goal_s",
            "time_counted_s",
            "collisions",
            "goal_reached",
            "ending",
            "filter_interventions",
            "pass_clearance_m",
            "pass_speed_difference_mps",
        ]
        .map(String::from),
    );
    w.write_record(&header)?;
    for r in rows {
        let mut line = vec![
            r.event_id.to_string(),
            r.policy.as_str().to_owned(),
            r.seed.map_or(String::new(), |s| s.to_string()),
            r.filtered_by.map_or(String::new(), |f| f.as_str().to_owned()),
        ];
        for y in &yardsticks {
            match r.score(*y) {
                Some(s) => line.extend([
                    format!("{:.6}", s.safety_factor),
                    s.shortfall.map_or(String::new(), |v| format!("{v:.6}")),
                    s.unsafe_steps.to_string(),
                    s.urgent_steps.map_or(String::new(), |n| n.to_string()),
                    s.outside_steps.to_string(),
                ]),
                None => line.extend(std::iter::repeat_n(String::new(), 5)),
            }
        }
        line.extend([
            r.steps.to_string(),
            r.time_to_goal_s.map_or(String::new(), |t| format!("{t:.2}")),
            format!("{:.2}", r.time_counted_s),
            r.collisions.to_string(),
            u8::from(r.goal_reached).to_string(),
            r.ending.as_str().to_owned(),
            r.filter_interventions.to_string(),
            r.pass.map_or(String::new(), |p| format!("{:.3}", p.clearance)),
            r.pass.map_or(String::new(), |p| format!("{:.3}", p.speed_difference)),
        ]);
        w.write_record(&line)?;
    }
    let bytes = w.into_inner().map_err(|e| e.into_error())?;
    Ok(String::from_utf8(bytes).expect("CSV of UTF-8 fields is UTF-8"))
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

    /// A tube in which the clearance falls at 2 m/s: `V_tau = g - 2 tau` at
    /// `tau = 0.5, 1, ..., 3 s` (`V = V_3 = g - 6`), so the time to unsafe is `g / 2` (under
    /// 1 s where `g < 2`, that is `V < -4`).
    fn clearance() -> ValueFunction {
        let grid = Grid::new(vec![Axis::new(-20.0, 40.0, 61), Axis::new(-10.0, 10.0, 21), Axis::new(-4.0, 4.0, 17)]);
        let g = grid.map_states(|s| (s[0].hypot(s[2]) - 1.0) as f32);
        let horizons: Vec<f64> = (1..=6).map(|k| 0.5 * f64::from(k)).collect();
        let shape = grid.shape();
        let tube = ndarray::Array4::from_shape_fn((horizons.len(), shape[0], shape[1], shape[2]), |(k, i, j, l)| {
            g[[i, j, l]] - 2.0 * horizons[k] as f32
        })
        .into_dyn();
        // The time the tube's clearance reaches 0: g / 2, beyond the 3 s horizon: safe.
        let times = g.mapv(|g| {
            if g <= 0.0 {
                0.0
            } else if g / 2.0 <= 3.0 {
                g / 2.0
            } else {
                f32::INFINITY
            }
        });
        ValueFunction::paper_for_tests(grid, g.mapv(|g| g - 6.0), 1.0)
            .with_time_to_unsafe(times, None)
            .with_cyclist(crate::reach::DisturbanceField::Uniform(Config::defaults().dynamics.cyclist_nominal))
            .with_tube(horizons, tube)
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
    fn a_scene_is_scored_on_its_smallest_value_and_collides_with_any_cyclist() {
        let config = Config::defaults();
        let nav = NavSettings::from_config(&config);
        let vf = clearance();
        // A cyclist 35 m ahead at 9 m/s and, from 1 s on, one 12 m ahead at 3 m/s, whom the
        // recorded human drives through.
        let recorded = |start, dx0, speed| crate::nav::env::tests::recorded(start, 4.0, dx0, speed, 0.0);
        let (far, near) = (recorded(0, 35.0, 9.0), recorded(100, 12.0, 3.0));
        let scenarios = [
            Scenario::from_event(&far, Some(1), &nav).unwrap(),
            Scenario::from_scene(&[(&far, 1), (&near, 2)], &nav).unwrap(),
        ];
        let inputs = EvalInputs {
            scenarios: &scenarios,
            nav: &nav,
            yardsticks: vec![(ValueFunctionName::Nominal, &vf)],
            policies: Vec::new(),
            custom: Vec::new(),
            filter: crate::app::recommend::filter_settings(&config, &nav),
            passes: PassSettings { alongside: (-4.5, 0.5), width_offset: 1.2 },
        };
        let e = evaluate(&inputs, |_, _| ControlFlow::Continue(())).unwrap();
        let [alone, scene] = &e.rows[..] else { panic!("{:?}", e.rows.len()) };
        assert_eq!((alone.steps, scene.steps), (41, 51));
        // The value is |dx| - 7 here (V = g - 6, on the lane centre); the scene's the smaller
        // of the two cyclists', the second counted once seen.
        let (mut unsafe_steps, mut collisions, mut sum) = (0, 0, 0.0);
        for p in &scene.trajectory {
            let t = p[0];
            let mut gap = (35.0 + 9.0 * t - 10.0 * t).abs();
            if t >= 1.0 - 1e-9 {
                gap = gap.min((12.0 + 3.0 * (t - 1.0) - 10.0 * (t - 1.0)).abs());
            }
            unsafe_steps += usize::from(gap - 7.0 <= 0.0);
            collisions += usize::from(gap <= 1.0);
            sum += gap - 7.0;
        }
        assert!(unsafe_steps > 10 && collisions > 0, "{unsafe_steps} {collisions}");
        let score = &scene.scores[0];
        assert_eq!((score.unsafe_steps, scene.collisions), (unsafe_steps, collisions));
        assert!((score.safety_factor - sum / 51.0).abs() < 1e-4, "{} vs {}", score.safety_factor, sum / 51.0);
        assert_eq!((alone.scores[0].unsafe_steps, alone.collisions), (0, 0));
        // The pass is the closest alongside any cyclist: the second, driven through.
        assert!(scene.pass.is_some_and(|p| p.clearance < 0.0) && alone.pass.is_none());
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
        let grid = vf.grid().clone();
        let headway =
            ValueFunction::paper_for_tests(grid.clone(), grid.map_states(|s| (s[0] + 2.0 * s[1] - 1.0) as f32), 1.0)
                .with_cyclist(crate::reach::DisturbanceField::Uniform(config.dynamics.cyclist_nominal));
        let scenarios = [scenario(1), scenario(2)];
        let id = |name, seed| PolicyId { name, seed };
        let inputs = EvalInputs {
            scenarios: &scenarios,
            nav: &nav,
            yardsticks: vec![(ValueFunctionName::Nominal, &vf), (ValueFunctionName::Comfort, &headway)],
            policies: vec![
                (id(PolicyName::Fisac19, 5), &reckless, &headway),
                (id(PolicyName::Ours, 5), &reckless, &headway),
                (id(PolicyName::Ours, 6), &reckless, &headway),
            ],
            custom: vec![(PolicyLabel::new("mine").unwrap(), &reckless)],
            filter: crate::app::recommend::filter_settings(&config, &nav),
            passes: PassSettings { alongside: (-4.5, 0.5), width_offset: 1.2 },
        };
        let e = evaluate(&inputs, |_, _| ControlFlow::Continue(())).unwrap();
        assert!(e.missing.is_empty());
        // The human once per event; fisac19 once per event and seed, fisac19+filter once per
        // event, seed and yardstick; ours twice (two seeds) and ours+filter four times; the
        // user's policy once per event.
        assert_eq!(e.rows.len(), 2 * (1 + 1 + 2 + 2 + 4 + 1));
        for policy in [EvalPolicy::Fisac19Filtered, EvalPolicy::OursFiltered] {
            for by in ValueFunctionName::ALL {
                let n = e.rows.iter().filter(|r| r.policy == policy && r.filtered_by == Some(by)).count();
                assert_eq!(n, if policy == EvalPolicy::OursFiltered { 4 } else { 2 }, "{policy:?} by {by:?}");
            }
        }
        assert!(e.rows.iter().all(|r| r.policy.is_filtered() == r.filtered_by.is_some()));
        let seedless = |p: EvalPolicy| matches!(p, EvalPolicy::Human | EvalPolicy::Custom(_));
        assert!(e.rows.iter().all(|r| r.scores.len() == 2 && (r.seed.is_none() == seedless(r.policy))));
        // The user's policy drives like the same network under a built-in name.
        let mine = EvalPolicy::parse("mine").unwrap();
        let custom: Vec<&EventRow> = e.rows.iter().filter(|r| r.policy == mine).collect();
        let same: Vec<&EventRow> = e.rows.iter().filter(|r| r.policy == EvalPolicy::Fisac19).collect();
        assert_eq!(custom.len(), 2);
        for (c, f) in custom.iter().zip(&same) {
            assert_eq!((c.trajectory.clone(), c.collisions, c.ending), (f.trajectory.clone(), f.collisions, f.ending));
        }
        let human = &e.rows[0];
        assert_eq!((human.policy, human.steps, human.goal_reached), (EvalPolicy::Human, 31, true));
        // Urgent states (time to unsafe under 1 s): by the tube, those with V = g < 2 m; the
        // yardstick without a tube counts none (absent, not zero).
        let urgent = human.trajectory.iter().filter(|p| p[5] < -4.0).count();
        assert!(urgent > 0 && urgent < human.steps, "{urgent}");
        assert_eq!(human.scores[0].urgent_steps, Some(urgent));
        assert_eq!(human.scores[1].urgent_steps, None);
        assert_eq!(human.time_to_goal_s, Some(3.0));
        // In this made-up event the human's gap shrinks from 20 m to -1 m (it drives through
        // the cyclist), so its last states are collisions.
        let gaps: Vec<f64> = human.trajectory.iter().map(|p| p[3] - p[1]).collect();
        assert_eq!(human.collisions, gaps.iter().filter(|g| g.abs() <= 1.0).count());
        let fisac = e.rows.iter().find(|r| r.policy == EvalPolicy::Fisac19).unwrap();
        assert_eq!(fisac.ending, Ending::Collision);
        assert!(fisac.collisions >= 1 && !fisac.goal_reached);
        assert_eq!(fisac.time_counted_s, 16.0, "a missed goal counts the time limit");
        // Filtered by the headway rule (under which braking is safe), nothing collides.
        let by_headway =
            |r: &&EventRow| r.policy == EvalPolicy::OursFiltered && r.filtered_by == Some(ValueFunctionName::Comfort);
        let filtered = e.rows.iter().find(by_headway).unwrap();
        assert!(filtered.filter_interventions > 0);
        assert_eq!(filtered.collisions, 0, "{filtered:?}");
        // The safety factor is the mean of the trajectory's values (drawn by the first
        // yardstick), the shortfall the mean of their negative parts.
        let mean = filtered.trajectory.iter().map(|p| p[5]).sum::<f64>() / filtered.steps as f64;
        let first = &filtered.scores[0];
        assert_eq!(first.scored_by, ValueFunctionName::Nominal, "every row is scored by every yardstick");
        assert!((first.safety_factor - mean).abs() < 1e-12);
        let shortfall = filtered.trajectory.iter().map(|p| p[5].min(0.0)).sum::<f64>() / filtered.steps as f64;
        assert!((first.shortfall.unwrap() - shortfall).abs() < 1e-12);
        // The human drives through the cyclist: a pass with negative clearance at the moment
        // closest alongside.
        let pass = human.pass.expect("the human comes alongside");
        assert!(pass.clearance < 0.0 && (pass.speed_difference - 7.0).abs() < 1e-9, "{pass:?}");
        // Cancelling between policies stops the evaluation.
        let mut calls = 0;
        let err = evaluate(&inputs, |_, _| {
            calls += 1;
            if calls > 1 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        })
        .unwrap_err();
        assert!(err.to_string().contains("cancelled before fisac19+filter seed 5 (filtered by V_nominal)"), "{err}");
        let settings = TableSettings { resamples: 100, seed: 1, close_pass: 1.5, alongside: (-4.5, 0.5) };
        let tables = bootstrap_table(&e.rows, ValueFunctionName::Nominal, &settings);
        let table = tables.rows;
        assert_eq!(table.len(), 6);
        assert_eq!((table[5].policy, table[5].seeds), (mine, 0), "a user's policy follows the built-in rows");
        // It is compared with the human driver and both learned policies; it drives like
        // fisac19, so that difference is zero.
        let against: Vec<EvalPolicy> = tables.differences.iter().filter(|d| d.a == mine).map(|d| d.b).collect();
        assert_eq!(against, [EvalPolicy::Human, EvalPolicy::Fisac19, EvalPolicy::Ours]);
        let d = tables.differences.iter().find(|d| d.a == mine && d.b == EvalPolicy::Fisac19).unwrap();
        assert_eq!((d.unsafe_percent.estimate, d.time_s.estimate), (0.0, 0.0));
        // Adding a user's policy leaves the built-in rows and their intervals as they were.
        let built_in: Vec<EventRow> = e.rows.iter().filter(|r| r.policy != mine).cloned().collect();
        assert_eq!(bootstrap_table(&built_in, ValueFunctionName::Nominal, &settings).rows, table[..5]);
        assert_eq!(table[1].collisions.estimate, (fisac.collisions * 2) as f64);
        // Each yardstick's table holds the rows its own filter made.
        for by in ValueFunctionName::ALL {
            let t = bootstrap_table(&e.rows, by, &settings);
            let row = t.rows.iter().find(|r| r.policy == EvalPolicy::OursFiltered).unwrap();
            let mine: Vec<&EventRow> =
                e.rows.iter().filter(|r| r.policy == EvalPolicy::OursFiltered && r.filtered_by == Some(by)).collect();
            let interventions = mine.iter().map(|r| r.filter_interventions).sum::<usize>() as f64 / 2.0;
            assert_eq!(row.filter_interventions, interventions, "per run, by {by:?}");
        }
    }
}
