//! The safety filter's promise, measured (docs/model.md, "The safety filter"): from states
//! with `V > margin`, the filtered AV, whatever policy is underneath, driven in the
//! simulator's own step against a worst-case cyclist or against the recorded cyclists of
//! events; how many runs ever reach `V <= 0`, how many collide, how many leave the grid, and
//! for each run that reached `V <= 0` what explains it.
//!
//! **The promise.** A value function of the game with speed, solved until it no longer
//! changes, promises that no cyclist within the boxes can force a collision *at any time*
//! from a state with `V > 0`: a run breaks it when it reaches `V <= 0`. A value function solved
//! to a fixed horizon `T` (the paper's game, or one that did not converge) promises `T`: at
//! time `t` of the run the state must have `V_{T-t} > 0` (the remaining horizon, from the
//! tube); reaching `V_T <= 0` later while keeping it is the finite horizon at work, not a
//! broken promise.
//!
//! **The adversaries.** The worst case the filter predicts is one cyclist: `d*(s)`, the HJ
//! optimal disturbance at the state, held over the step. The check also plays a cyclist that
//! answers the action taken: of the corners of its box at the state, the one that makes the
//! value one step ahead smallest (its best reply, one step ahead). Against `d*` the filter's
//! prediction is the next state exactly; against the best reply it is not.
//!
//! **What the paper's game lacks.** Its vehicle moves sideways at up to `w_v` at any speed,
//! brakes at rest and speeds up at its top speed; the simulator's does none of these (its
//! lateral speed is `v sin(yaw)`). For that game a run that reached `V_T <= 0` is put down to
//! the first of these it met, or to leaving the grid, or else to the discretisation (the step
//! and the discrete actions). The game with speed has none of these gaps.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::actions::Action;
use super::env::{AvState, CyclistState, Ending, Episode, NavSettings, RawObservation, Road, Scenario};
use super::filter::SafetyFilter;
use super::policy::{QFunction, greedy};
use crate::reach::sets::{InputBox, Interval};
use crate::reach::{Encounter, Model, ValueFunction};

/// The policy under the filter.
#[derive(Clone, Copy)]
pub enum Underneath<'a> {
    /// Uniformly random actions, seeded per run.
    Random {
        /// Seed of the first run (run `k` uses `seed + k`).
        seed: u64,
    },
    /// The greedy action of a Q-function.
    Greedy(&'a dyn QFunction),
}

impl Underneath<'_> {
    pub(crate) fn choose(
        &self,
        obs: &RawObservation,
        nav: &NavSettings,
        rng: &mut ChaCha8Rng,
    ) -> anyhow::Result<Action> {
        Ok(match self {
            Self::Random { .. } => nav.actions.get(rng.random_range(0..nav.actions.len())),
            Self::Greedy(q) => {
                let x = ndarray::Array2::from_shape_vec((1, super::OBSERVATION), obs.normalised().to_vec())?;
                let scores = q.q_values(x.view())?;
                nav.actions.get(greedy(scores.row(0).as_slice().unwrap_or(&[])))
            }
        })
    }

    pub(crate) fn seed(&self, k: usize) -> u64 {
        match self {
            Self::Random { seed } => seed + k as u64,
            Self::Greedy(_) => 0,
        }
    }
}

/// How the cyclist plays in a worst-case run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Adversary {
    /// `d*(s)`, the HJ optimal disturbance at the state: what the filter predicts.
    WorstCase,
    /// The best reply to the action taken: the corner of its box at the state that makes the
    /// value one step ahead smallest.
    BestReply,
}

impl Adversary {
    /// Both.
    pub const ALL: [Self; 2] = [Self::WorstCase, Self::BestReply];

    /// Its name in tables.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::WorstCase => "worst case d*(s)",
            Self::BestReply => "best reply to the action",
        }
    }
}

/// Where worst-case runs start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Starts {
    /// Uniformly over the grid's box, where `V > margin`.
    Uniform,
    /// Uniformly over the grid's box, where `margin < V <= margin + 0.5 m`: the edge of what
    /// the filter keeps.
    NearMargin,
    /// With the vehicle or the cyclist at or near rest (within 1 m/s of 0) or near the top of
    /// its speeds, or near the grid's `dx` and `dy` edges (within a tenth of their extent),
    /// where `V > margin`.
    Edges,
}

impl Starts {
    /// Every kind.
    pub const ALL: [Self; 3] = [Self::Uniform, Self::NearMargin, Self::Edges];

    /// Its name in tables.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Uniform => "across the grid",
            Self::NearMargin => "near V = margin",
            Self::Edges => "at rest, top speed, grid edges",
        }
    }
}

/// Why a run reached `V <= 0`, in the order a run is put down to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cause {
    /// The run kept its start's promise (`V_{T-t} > 0` all along): a finite-horizon value
    /// is not invariant there.
    FiniteHorizon,
    /// A state of the run lay off the grid, where the value is extrapolated.
    OffGrid,
    /// The AV was at speed 0: it cannot brake, as the paper's game lets it.
    Stopped,
    /// The AV was at its largest speed: it cannot accelerate.
    TopSpeed,
    /// The AV was slower than `w_v / sin(max_yaw)`: its largest lateral speed was below the
    /// paper's game's.
    LateralAuthority,
    /// None of the above: one step of `dt`, the discrete actions and the interpolation.
    Discretisation,
}

impl Cause {
    /// Every cause, in order.
    pub const ALL: [Self; 6] = [
        Self::FiniteHorizon,
        Self::OffGrid,
        Self::Stopped,
        Self::TopSpeed,
        Self::LateralAuthority,
        Self::Discretisation,
    ];

    /// What it means, for a reader.
    pub fn describe(self) -> &'static str {
        match self {
            Self::FiniteHorizon => {
                "the start's promise was kept (V_{T-t} > 0 all along): a finite-horizon value is not invariant there"
            }
            Self::OffGrid => "left the grid (the value there is extrapolated)",
            Self::Stopped => "the AV stood still (it cannot brake as the paper's game assumes)",
            Self::TopSpeed => "the AV was at its top speed (it cannot accelerate)",
            Self::LateralAuthority => "the AV was too slow to move sideways at the game's w_v (v sin(max_yaw) < w_v)",
            Self::Discretisation => "none of these: the 0.1 s step, the discrete actions and the interpolation",
        }
    }
}

/// One run of the check.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Run {
    /// The relative state it started from.
    pub start: [f64; 3],
    /// The AV's speed at the start [m/s].
    pub speed: f64,
    /// The smallest `V` along the run [m].
    pub min_value: f64,
    /// The first step after which `V <= 0`, if any.
    pub first_unsafe: Option<usize>,
    /// Whether it collided (`g <= 0`).
    pub collided: bool,
    /// Whether a state of it lay off the grid.
    pub left_grid: bool,
    /// The smallest promised value along the run [m]: `V_{T-t}` at time `t` for a
    /// finite-horizon value, `V` itself for a converged one. The promise holds while it is
    /// positive.
    pub min_promise: f64,
    /// Steps at which the filter replaced the policy's action.
    pub interventions: usize,
    /// For a run that reached `V <= 0`: what explains it.
    pub cause: Option<Cause>,
    /// States of the run whose recorded cyclist rode outside the game's boxes (runs against
    /// events; 0 otherwise).
    pub outside_boxes: usize,
    /// States of the run.
    pub states: usize,
}

/// How the check drives each run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CheckSettings {
    /// Steps per run.
    pub steps: usize,
    /// The largest yaw angle of the actions [rad] (for the paper's game's lateral authority).
    pub max_yaw: f64,
    /// The simulator's step [s].
    pub dt: f64,
}

/// The worst-case runs' start: states drawn over the grid's box as `starts` says, with
/// `V > margin`; in the paper's game the AV's speed uniformly over `speed` (at least `-dv`, so
/// that the cyclist's speed is not negative), in the game with speed the grid's own speeds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StartSampling {
    /// Runs.
    pub runs: usize,
    /// Runs start where `V` exceeds this [m] (the filter's margin).
    pub margin: f64,
    /// AV speeds of the paper's game [m/s].
    pub speed: Interval,
    /// Where.
    pub starts: Starts,
    /// Seed.
    pub seed: u64,
}

/// What the paper's game assumes that the simulator's vehicle lacks, in [`Cause`]'s order.
struct Gaps {
    lateral: f64,
    max_yaw: f64,
    max_speed: f64,
}

struct Tracker<'a> {
    value: &'a ValueFunction,
    settings: CheckSettings,
    gaps: Option<Gaps>,
    /// The horizon promised, for a finite-horizon value.
    promised: Option<f64>,
    run: Run,
    seen: [bool; 4],
}

impl<'a> Tracker<'a> {
    fn new(value: &'a ValueFunction, settings: CheckSettings, nav: &NavSettings, start: Encounter) -> Self {
        let gaps = match value.model() {
            Model::Paper { vehicle } => Some(Gaps {
                lateral: vehicle.lateral_velocity.hi.max(-vehicle.lateral_velocity.lo),
                max_yaw: settings.max_yaw,
                max_speed: nav.max_speed,
            }),
            Model::Speed { .. } => None,
        };
        let promised = (value.converged() != Some(true)).then(|| value.horizon());
        let run = Run {
            start: start.state(),
            speed: start.speed.unwrap_or(0.0),
            min_value: f64::INFINITY,
            first_unsafe: None,
            collided: false,
            left_grid: false,
            min_promise: f64::INFINITY,
            interventions: 0,
            cause: None,
            outside_boxes: 0,
            states: 0,
        };
        let mut t = Self { value, settings, gaps, promised, run, seen: [false; 4] };
        t.observe(start, None);
        t
    }

    /// Notes the state after `step` (none: the start).
    fn observe(&mut self, e: Encounter, step: Option<usize>) {
        let v = self.value.at(&e);
        let value = v.map_or(f64::NEG_INFINITY, |v| v.value);
        let inside = v.is_ok_and(|v| v.inside());
        let promise = match self.promised {
            None => value,
            Some(horizon) => {
                let t = step.map_or(0.0, |k| (k + 1) as f64 * self.settings.dt);
                let remaining = self.value.query_at_horizon(&e, (horizon - t).max(0.0));
                remaining.ok().flatten().map_or(f64::NEG_INFINITY, |q| q.value)
            }
        };
        self.run.min_promise = self.run.min_promise.min(promise);
        self.run.left_grid |= !inside;
        self.run.states += 1;
        let speed = e.speed.unwrap_or(0.0);
        let flags = match &self.gaps {
            Some(g) => [!inside, speed <= 0.0, speed >= g.max_speed, speed * g.max_yaw.sin() < g.lateral],
            None => [!inside, false, false, false],
        };
        if self.run.first_unsafe.is_none() {
            for (seen, now) in self.seen.iter_mut().zip(flags) {
                *seen |= now;
            }
        }
        self.run.min_value = self.run.min_value.min(value);
        if value <= 0.0 && self.run.first_unsafe.is_none() {
            self.run.first_unsafe = Some(step.map_or(0, |k| k + 1));
        }
    }

    /// The run, its cause settled (whether the promise held is known only at the end).
    fn finish(mut self) -> Run {
        if self.run.first_unsafe.is_some() {
            let first = self.seen.iter().position(|&s| s);
            self.run.cause = Some(if self.promised.is_some() && self.run.min_promise > 0.0 {
                Cause::FiniteHorizon
            } else {
                first.map_or(Cause::Discretisation, |k| Cause::ALL[k + 1])
            });
        }
        self.run
    }
}

/// The corners of a cyclist's box.
fn corners(b: &InputBox) -> [[f64; 2]; 4] {
    let (a, w) = (b.accel, b.lateral_velocity);
    [[a.lo, w.lo], [a.lo, w.hi], [a.hi, w.lo], [a.hi, w.hi]]
}

/// The cyclist's input this step: `d*(s)`, or its best reply to `action`.
fn cyclist_input(filter: &SafetyFilter<'_>, ep: &Episode<'_>, action: Action, adversary: Adversary) -> [f64; 2] {
    reply(filter, &ep.raw_observation(), &ep.encounter(), action, adversary)
}

/// The input of the cyclist at `here` (observed as `obs`): `d*(s)`, or its best reply to
/// `action` (the corner of its box that makes the value one step ahead smallest).
pub(crate) fn reply(
    filter: &SafetyFilter<'_>,
    obs: &RawObservation,
    here: &Encounter,
    action: Action,
    adversary: Adversary,
) -> [f64; 2] {
    let value = filter.value();
    match adversary {
        Adversary::WorstCase => value.worst_disturbance(here).ok().flatten().unwrap_or([0.0, 0.0]),
        Adversary::BestReply => {
            let Ok(c) = value.coordinates(here) else { return [0.0, 0.0] };
            let Some(b) = value.cyclist_box_at(&c[..value.grid().dim()]) else { return [0.0, 0.0] };
            corners(b)
                .into_iter()
                .map(|d| (d, value.at(&filter.predict(obs, action, d)).map_or(f64::NEG_INFINITY, |v| v.value)))
                .fold(([0.0, 0.0], f64::INFINITY), |best, (d, v)| if v < best.1 { (d, v) } else { best })
                .0
        }
    }
}

fn drive(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: Underneath<'_>,
    settings: CheckSettings,
    mut ep: Episode<'_>,
    adversary: Option<Adversary>,
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<Run> {
    let value = filter.value();
    let mut tracker = Tracker::new(value, settings, nav, ep.encounter());
    for step in 0..settings.steps {
        if ep.ending().is_some() {
            break;
        }
        let obs = ep.raw_observation();
        let chosen = underneath.choose(&obs, nav, rng)?;
        let decision = filter.decide(&obs, chosen, &nav.actions);
        tracker.run.interventions += usize::from(decision.replaced);
        let before = ep.encounter();
        let cyclist_before = ep.cyclist();
        match adversary {
            Some(a) => {
                let d = cyclist_input(filter, &ep, decision.action, a);
                ep.step_against(decision.action, d);
            }
            None => {
                ep.step(decision.action);
                // Did the recorded cyclist ride within the game's boxes over the step?
                tracker.run.outside_boxes +=
                    usize::from(!within_boxes(value, &before, cyclist_before, ep.cyclist(), nav));
            }
        }
        tracker.run.collided |= ep.ending() == Some(Ending::Collision);
        tracker.observe(ep.encounter(), Some(step));
    }
    Ok(tracker.finish())
}

/// Whether a recorded cyclist's step from `a` to `b` (`(x, y, speed)`) lies within the game's
/// box at `state` (its acceleration and lateral speed), its speed within the game's.
fn within_boxes(value: &ValueFunction, state: &Encounter, a: [f64; 3], b: [f64; 3], nav: &NavSettings) -> bool {
    let Ok(c) = value.coordinates(state) else { return false };
    let Some(bx) = value.cyclist_box_at(&c[..value.grid().dim()]) else { return true };
    let (accel, lateral) = ((b[2] - a[2]) / nav.dt, (b[1] - a[1]) / nav.dt);
    let tol = 1e-6;
    let speed_ok = match value.model() {
        Model::Speed { cyclist_max_speed, .. } => (-tol..=cyclist_max_speed + tol).contains(&b[2]),
        Model::Paper { .. } => true,
    };
    speed_ok
        && (bx.accel.lo - tol..=bx.accel.hi + tol).contains(&accel)
        && (bx.lateral_velocity.lo - tol..=bx.lateral_velocity.hi + tol).contains(&lateral)
}

/// A road without edges and a goal out of reach: the game has neither.
fn open_road(horizon: f64) -> Scenario {
    let human = vec![AvState { x: 0.0, y: 0.0, v: 0.0, yaw: 0.0 }, AvState { x: 1e9, y: 0.0, v: 0.0, yaw: 0.0 }];
    let road = Road { left_line: 1e6, right_line: -1e6, left_limit: 1e6 };
    Scenario::from_tracks(vec![0.0, 1.0], vec![[0.0; 3]; 2], human, road, horizon + 1.0)
}

/// A start of kind `starts`: the relative state, the AV's speed and the cyclist's (`None`:
/// not a start of that kind).
fn draw_start(value: &ValueFunction, sampling: &StartSampling, rng: &mut ChaCha8Rng) -> Option<(Encounter, f64)> {
    let grid = value.grid();
    let dim = grid.dim();
    let mut c = [0.0; crate::reach::MAX_DIM];
    for (x, a) in c.iter_mut().zip(&grid.axes[..dim]) {
        *x = rng.random_range(a.min..=a.max);
    }
    let e = match value.model() {
        Model::Paper { .. } => {
            let lo = sampling.speed.lo.max(-c[1]);
            if lo > sampling.speed.hi {
                return None;
            }
            Encounter::with_speed([c[0], c[1], c[2]], rng.random_range(lo..=sampling.speed.hi))
        }
        // (dx, v_c, dy, v): the range rate is v_c - v.
        Model::Speed { .. } => Encounter::with_speed([c[0], c[1] - c[3], c[2]], c[3]),
    };
    let near = |d: usize, frac: f64| {
        let a = grid.axes[d];
        let m = frac * (a.max - a.min);
        c[d] <= a.min + m || c[d] >= a.max - m
    };
    let v = value.at(&e).ok()?.value;
    let kind = match sampling.starts {
        Starts::Uniform => true,
        Starts::NearMargin => v <= sampling.margin + 0.5,
        Starts::Edges => {
            let speeds = match value.model() {
                Model::Speed { vehicle, cyclist_max_speed } => {
                    c[3] <= 1.0 || c[1] <= 1.0 || c[3] >= vehicle.max_speed - 1.0 || c[1] >= cyclist_max_speed - 1.0
                }
                Model::Paper { .. } => e.speed.is_some_and(|s| s <= sampling.speed.lo + 1.0),
            };
            speeds || near(0, 0.1) || near(2, 0.1)
        }
    };
    (kind && v > sampling.margin).then(|| {
        let cyclist = e.cyclist_speed().unwrap_or(0.0);
        (e, cyclist)
    })
}

/// Runs from states drawn as `sampling` says against a worst-case cyclist, `adversary`.
pub fn against_worst_case(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: Underneath<'_>,
    settings: CheckSettings,
    sampling: StartSampling,
    adversary: Adversary,
) -> anyhow::Result<WorstCaseRuns> {
    let value = filter.value();
    let scenario = open_road(settings.steps as f64 * nav.dt);
    let mut rng = ChaCha8Rng::seed_from_u64(sampling.seed);
    let mut starts = Vec::with_capacity(sampling.runs);
    let mut attempts = 0usize;
    let mut uncertified = 0usize;
    while starts.len() < sampling.runs {
        attempts += 1;
        anyhow::ensure!(
            attempts <= 10_000 * sampling.runs.max(1),
            "too few states of the kind `{}` with V > {} that the filter certifies to sample from \
             ({} drawn with V above it were refused for want of the certificate)",
            sampling.starts.as_str(),
            sampling.margin,
            uncertified
        );
        if let Some(start) = draw_start(value, &sampling, &mut rng) {
            // The filter's certificate: from the start itself its backup keeps the margin.
            if filter.certifies(&start_observation(&start.0), sampling.margin, &nav.actions) {
                starts.push(start);
            } else {
                uncertified += 1;
            }
        }
    }
    // The runs are independent: on every core, each with its own seed.
    use rayon::prelude::*;
    starts
        .par_iter()
        .enumerate()
        .map(|(k, &(e, cyclist_speed))| {
            one_run(filter, nav, (underneath, underneath.seed(k)), settings, &scenario, (e, cyclist_speed), adversary)
        })
        .collect::<anyhow::Result<Vec<_>>>()
        .map(|runs| WorstCaseRuns { runs, uncertified })
}

/// One run on the open road from `e` (the AV straight at the origin, the cyclist at
/// `cyclist_speed`) against `adversary`, the policy underneath seeded with `seed`.
fn one_run(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    (underneath, seed): (Underneath<'_>, u64),
    settings: CheckSettings,
    scenario: &Scenario,
    (e, cyclist_speed): (Encounter, f64),
    adversary: Adversary,
) -> anyhow::Result<Run> {
    let av = AvState { x: 0.0, y: 0.0, v: e.speed.unwrap_or(0.0), yaw: 0.0 };
    let cyclist = CyclistState { x: e.dx, y: e.dy, v: cyclist_speed };
    let ep = Episode::against(scenario, nav, filter.value(), av, cyclist);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    drive(filter, nav, underneath, settings, ep, Some(adversary), &mut rng)
}

/// [`one_run`] on an open road as long as the run: the one-cyclist run the scene check's
/// runs of one cyclist are compared with.
#[cfg(test)]
pub(crate) fn single_run(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: (Underneath<'_>, u64),
    settings: CheckSettings,
    start: (Encounter, f64),
    adversary: Adversary,
) -> anyhow::Result<Run> {
    let scenario = open_road(settings.steps as f64 * nav.dt);
    one_run(filter, nav, underneath, settings, &scenario, start, adversary)
}

/// Runs against a worst-case cyclist, and how many drawn starts with `V > margin` the
/// filter could not certify (its backup did not keep the margin from them): those are not
/// run.
#[derive(Clone, Debug, PartialEq)]
pub struct WorstCaseRuns {
    /// The runs.
    pub runs: Vec<Run>,
    /// Starts drawn with `V > margin` and refused for want of the certificate.
    pub uncertified: usize,
}

/// The observation of a drawn start on the open road (the AV straight at the origin).
fn start_observation(e: &Encounter) -> RawObservation {
    RawObservation {
        dx: e.dx,
        dv: e.dv,
        dy: e.dy,
        speed: e.speed.unwrap_or(0.0),
        lane_left: 1e6,
        lane_right: 1e6,
        goal_distance: 1e9,
        yaw: 0.0,
    }
}

/// Runs from the start of every scenario whose first state has `V > margin`, against its
/// recorded cyclist, for `settings.steps` (or until the episode ends).
pub fn against_events(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: Underneath<'_>,
    settings: CheckSettings,
    scenarios: &[Scenario],
    margin: f64,
) -> anyhow::Result<Vec<Run>> {
    let value = filter.value();
    let mut runs = Vec::new();
    for (k, scenario) in scenarios.iter().enumerate() {
        let ep = Episode::new(scenario, nav, value);
        if value.at(&ep.encounter()).map_or(true, |v| v.value <= margin) {
            continue;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(underneath.seed(k));
        runs.push(drive(filter, nav, underneath, settings, ep, None, &mut rng)?);
    }
    Ok(runs)
}

/// What a set of runs shows.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Runs.
    pub runs: usize,
    /// Runs that reached `V <= 0`.
    pub unsafe_runs: usize,
    /// Runs that broke their start's promise.
    pub broken_promises: usize,
    /// Runs that collided.
    pub collisions: usize,
    /// Runs with a state off the grid (counted apart: there the value is extrapolated).
    pub left_grid: usize,
    /// Runs that reached `V <= 0` and never left the grid.
    pub unsafe_on_grid: usize,
    /// Of the runs that reached `V <= 0`, how many per cause (every cause, in
    /// [`Cause::ALL`]'s order).
    pub by_cause: Vec<(Cause, usize)>,
    /// Mean interventions per run.
    pub interventions_per_run: f64,
    /// The smallest `V` over every run [m].
    pub min_value: f64,
    /// Runs against events whose recorded cyclist stayed within the game's boxes throughout.
    pub within_boxes: usize,
    /// Of those, how many collided.
    pub within_boxes_collisions: usize,
    /// Share of the recorded cyclist's states outside the game's boxes [%].
    pub outside_boxes_percent: f64,
}

impl Summary {
    /// The summary of `runs`.
    pub fn of(runs: &[Run]) -> Self {
        let unsafe_runs = runs.iter().filter(|r| r.first_unsafe.is_some()).count();
        let by_cause = Cause::ALL.map(|c| (c, runs.iter().filter(|r| r.cause == Some(c)).count())).to_vec();
        let within: Vec<&Run> = runs.iter().filter(|r| r.outside_boxes == 0).collect();
        let states: usize = runs.iter().map(|r| r.states.saturating_sub(1)).sum();
        let outside: usize = runs.iter().map(|r| r.outside_boxes).sum();
        Self {
            runs: runs.len(),
            unsafe_runs,
            broken_promises: runs.iter().filter(|r| r.min_promise <= 0.0).count(),
            collisions: runs.iter().filter(|r| r.collided).count(),
            left_grid: runs.iter().filter(|r| r.left_grid).count(),
            unsafe_on_grid: runs.iter().filter(|r| r.first_unsafe.is_some() && !r.left_grid).count(),
            by_cause,
            interventions_per_run: runs.iter().map(|r| r.interventions as f64).sum::<f64>() / runs.len().max(1) as f64,
            min_value: runs.iter().map(|r| r.min_value).fold(f64::INFINITY, f64::min),
            within_boxes: within.len(),
            within_boxes_collisions: within.iter().filter(|r| r.collided).count(),
            outside_boxes_percent: 100.0 * outside as f64 / states.max(1) as f64,
        }
    }

    /// Share of runs that reached `V <= 0` [%].
    pub fn unsafe_percent(&self) -> f64 {
        100.0 * self.unsafe_runs as f64 / self.runs.max(1) as f64
    }

    /// Unsafe runs neither the finite horizon, the grid nor the simulator's departures from
    /// the game explain.
    pub fn unexplained(&self) -> usize {
        self.by_cause.iter().filter(|(c, _)| *c == Cause::Discretisation).map(|(_, n)| n).sum()
    }
}

/// How far `V` can fall in one step under the best action against the worst-case cyclist:
/// `V(s) - max_a V(s'_a)` over the grid's nodes with `0 < V <= band` (in the paper's game at
/// each of `speeds`, in the game with speed at the node's own speeds), straight, the
/// cyclist's speed not negative. The margin must cover it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OneStepDrop {
    /// Node-and-speed pairs measured.
    pub measured: usize,
    /// The largest drop [m] (negative: `V` never falls).
    pub max: f64,
    /// The 99th percentile [m].
    pub p99: f64,
    /// Where the largest drop is: the relative state and the speed.
    pub at: ([f64; 3], f64),
}

/// Measures [`OneStepDrop`] for `filter` (at `speeds` in the paper's game).
pub fn one_step_drop(filter: &SafetyFilter<'_>, nav: &NavSettings, speeds: &[f64], band: f64) -> OneStepDrop {
    let value = filter.value();
    let grid = value.grid();
    let mut drops: Vec<(f64, [f64; 3], f64)> = Vec::new();
    for (n, &v) in grid.nodes().zip(value.values().iter()) {
        let v = f64::from(v);
        if !(v > 0.0 && v <= band) {
            continue;
        }
        let c = grid.state(&n);
        let cases: Vec<([f64; 3], f64)> = match value.model() {
            Model::Paper { .. } => {
                speeds.iter().filter(|&&speed| speed + c[1] >= 0.0).map(|&speed| ([c[0], c[1], c[2]], speed)).collect()
            }
            Model::Speed { .. } => vec![([c[0], c[1] - c[3], c[2]], c[3])],
        };
        for (s, speed) in cases {
            let obs = RawObservation {
                dx: s[0],
                dv: s[1],
                dy: s[2],
                speed,
                lane_left: 1e6,
                lane_right: 1e6,
                goal_distance: 1e9,
                yaw: 0.0,
            };
            let d = filter.worst_cyclist(&obs);
            let best = nav
                .actions
                .all()
                .filter_map(|a| value.at(&filter.predict(&obs, a, d)).ok())
                .map(|x| x.value)
                .fold(f64::NEG_INFINITY, f64::max);
            drops.push((v - best, s, speed));
        }
    }
    drops.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (max, at_s, at_v) = drops.last().copied().unwrap_or((f64::NEG_INFINITY, [0.0; 3], 0.0));
    let p99 = drops.get((drops.len() as f64 * 0.99) as usize).map_or(f64::NEG_INFINITY, |d| d.0);
    OneStepDrop { measured: drops.len(), max, p99, at: (at_s, at_v) }
}
