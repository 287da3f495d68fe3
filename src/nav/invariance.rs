//! The safety filter's promise, measured (docs/model.md, "The safety filter"): from states
//! with `V > margin`, the filtered AV, whatever policy is underneath, driven for the horizon
//! in the simulator's own step against the worst-case cyclist (the HJ optimal disturbance)
//! or against the recorded cyclists of events; how many runs ever reach `V <= 0`, and for
//! each such run what the game assumes that the simulator does not give.
//!
//! Two promises are told apart. `V_T(s_0) > 0` promises that no collision can be forced
//! within `T` of the start: at time `t` of the run the state must have `V_{T-t} > 0` (the
//! remaining horizon, read from the tube). That is what HJ reachability guarantees, and the
//! check counts the runs that break it. Reaching `V_T <= 0` later in the run is something
//! else: the `T`-horizon tube is not invariant where it has not converged (the unsafe set
//! still grows at `T`, as when a faster cyclist closes from behind), so a state safe for
//! `T` can be one from which, a second later, a collision can be forced within `T` more.
//!
//! The game also gives the AV a lateral velocity up to `w_v` and an acceleration over its
//! whole box at every instant; the simulator's vehicle steers by a yaw angle (its lateral
//! speed is `v sin(yaw)`, below `w_v` at low speed), stops at speed 0 and tops out at its
//! largest speed, and off the grid the value is extrapolated. A run that reaches `V_T <= 0`
//! is put down to the finite horizon when it kept its start's promise, else to the first of
//! these it met, or else to the discretisation (the step and the discrete actions).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::actions::Action;
use super::env::{AvState, CyclistState, Episode, NavSettings, RawObservation, Road, Scenario};
use super::filter::SafetyFilter;
use super::policy::{QFunction, greedy};
use crate::reach::ValueFunction;
use crate::reach::sets::{InputBox, Interval};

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
    fn choose(&self, obs: &RawObservation, nav: &NavSettings, rng: &mut ChaCha8Rng) -> anyhow::Result<Action> {
        Ok(match self {
            Self::Random { .. } => nav.actions.get(rng.random_range(0..nav.actions.len())),
            Self::Greedy(q) => {
                let x = ndarray::Array2::from_shape_vec((1, super::OBSERVATION), obs.normalised().to_vec())?;
                let scores = q.q_values(x.view())?;
                nav.actions.get(greedy(scores.row(0).as_slice().unwrap_or(&[])))
            }
        })
    }
}

/// Why a run reached `V_T <= 0`, in the order a run is put down to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cause {
    /// The run kept its start's promise (`V_{T-t} > 0` all along): the `T`-horizon tube is
    /// not invariant there.
    FiniteHorizon,
    /// A state of the run lay off the grid, where the value is extrapolated.
    OffGrid,
    /// The AV was at speed 0: it cannot brake, as the game lets it.
    Stopped,
    /// The AV was at its largest speed: it cannot accelerate.
    TopSpeed,
    /// The AV was slower than `w_v / sin(max_yaw)`: its largest lateral speed was below the
    /// game's.
    LateralAuthority,
    /// None of the above: one step of `dt` and the discrete actions.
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
                "the start's promise was kept (V_{T-t} > 0 all along): the T-horizon tube is not invariant there"
            }
            Self::OffGrid => "left the grid (the value there is extrapolated)",
            Self::Stopped => "the AV stood still (it cannot brake as the game assumes)",
            Self::TopSpeed => "the AV was at its top speed (it cannot accelerate)",
            Self::LateralAuthority => "the AV was too slow to move sideways at the game's w_v (v sin(max_yaw) < w_v)",
            Self::Discretisation => "none of these: the 0.1 s step and the discrete actions",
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
    /// The first step after which `V_T <= 0`, if any.
    pub first_unsafe: Option<usize>,
    /// The smallest `V_{T-t}` at time `t` of the run [m] (the start's promise holds while it
    /// is positive); `+inf` without a tube.
    pub min_promise: f64,
    /// Steps at which the filter replaced the policy's action.
    pub interventions: usize,
    /// For a run that reached `V <= 0`: what the simulator lacked first.
    pub cause: Option<Cause>,
}

/// How the check drives each run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CheckSettings {
    /// Steps per run (the horizon over the step).
    pub steps: usize,
    /// The vehicle's control box of the game (for the lateral authority).
    pub vehicle: InputBox,
    /// The largest yaw angle of the actions [rad].
    pub max_yaw: f64,
    /// The simulator's step [s].
    pub dt: f64,
}

/// The worst-case runs' start: states drawn uniformly over the grid with `V > margin`, and
/// the AV's speed uniformly over `speed` (at least `-dv`, so that the cyclist's speed is not
/// negative).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StartSampling {
    /// Runs.
    pub runs: usize,
    /// Runs start where `V` exceeds this [m] (the filter's margin).
    pub margin: f64,
    /// AV speeds [m/s].
    pub speed: Interval,
    /// Seed.
    pub seed: u64,
}

struct Tracker<'a> {
    value: &'a ValueFunction,
    settings: CheckSettings,
    max_speed: f64,
    run: Run,
    seen: [bool; 4],
}

impl<'a> Tracker<'a> {
    fn new(value: &'a ValueFunction, settings: CheckSettings, max_speed: f64, start: [f64; 3], speed: f64) -> Self {
        let run = Run {
            start,
            speed,
            min_value: f64::INFINITY,
            first_unsafe: None,
            min_promise: f64::INFINITY,
            interventions: 0,
            cause: None,
        };
        let mut t = Self { value, settings, max_speed, run, seen: [false; 4] };
        t.observe(start, speed, None);
        t
    }

    /// Notes the state after `step` (none: the start) with the AV at `speed`.
    fn observe(&mut self, s: [f64; 3], speed: f64, step: Option<usize>) {
        let v = self.value.at(s);
        let value = v.map_or(f64::NEG_INFINITY, |v| v.value);
        if let Some(horizon) = self.value.tube().map(|t| t.horizons[t.horizons.len() - 1]) {
            let t = step.map_or(0.0, |k| (k + 1) as f64 * self.settings.dt);
            let remaining = self.value.query_at_horizon(s, (horizon - t).max(0.0), &self.settings.vehicle);
            self.run.min_promise = self.run.min_promise.min(remaining.map_or(f64::NEG_INFINITY, |q| q.value));
        }
        let lateral = self.settings.vehicle.lateral_velocity.hi.max(-self.settings.vehicle.lateral_velocity.lo);
        let flags = [
            !v.is_some_and(|v| v.inside()),
            speed <= 0.0,
            speed >= self.max_speed,
            speed * self.settings.max_yaw.sin() < lateral,
        ];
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
            self.run.cause = Some(if self.run.min_promise > 0.0 {
                Cause::FiniteHorizon
            } else {
                first.map_or(Cause::Discretisation, |k| Cause::ALL[k + 1])
            });
        }
        self.run
    }
}

fn drive(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: Underneath<'_>,
    settings: CheckSettings,
    mut ep: Episode<'_>,
    worst_case: bool,
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<Run> {
    let value = filter.value();
    let mut tracker = Tracker::new(value, settings, nav.max_speed, ep.relative(), ep.av().v);
    for step in 0..settings.steps {
        if ep.ending().is_some() {
            break;
        }
        let obs = ep.raw_observation();
        let chosen = underneath.choose(&obs, nav, rng)?;
        let decision = filter.decide(&obs, chosen, &nav.actions);
        tracker.run.interventions += usize::from(decision.replaced);
        let cyclist = if worst_case { value.worst_disturbance(ep.relative()).unwrap_or([0.0, 0.0]) } else { [0.0; 2] };
        let record = ep.step_against(decision.action, cyclist);
        tracker.observe(record.relative, record.av.v, Some(step));
    }
    Ok(tracker.finish())
}

/// A road without edges and a goal out of reach: the game has neither.
fn open_road(horizon: f64) -> Scenario {
    let human = vec![AvState { x: 0.0, y: 0.0, v: 0.0, yaw: 0.0 }, AvState { x: 1e9, y: 0.0, v: 0.0, yaw: 0.0 }];
    let road = Road { left_line: 1e6, right_line: -1e6, left_limit: 1e6 };
    Scenario::from_tracks(vec![0.0, 1.0], vec![[0.0; 3]; 2], human, road, horizon + 1.0)
}

/// Runs from states drawn across the grid with `V > margin` against the worst-case cyclist
/// (`d*(s)` at every step, from the startled box where the game's comfort map says so).
pub fn against_worst_case(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: Underneath<'_>,
    settings: CheckSettings,
    sampling: StartSampling,
) -> anyhow::Result<Vec<Run>> {
    let value = filter.value();
    let grid = *value.grid();
    let margin = sampling.margin;
    let scenario = open_road(settings.steps as f64 * nav.dt);
    let mut starts = ChaCha8Rng::seed_from_u64(sampling.seed);
    let mut runs = Vec::with_capacity(sampling.runs);
    let mut attempts = 0usize;
    while runs.len() < sampling.runs {
        attempts += 1;
        anyhow::ensure!(
            attempts <= 1000 * sampling.runs.max(1),
            "too few states with V > {margin} and an admissible speed to sample from"
        );
        let s: [f64; 3] = std::array::from_fn(|d| {
            let a = grid.axes[d];
            starts.random_range(a.min..=a.max)
        });
        let lo = sampling.speed.lo.max(-s[1]);
        if lo > sampling.speed.hi || value.at(s).is_none_or(|v| v.value <= margin) {
            continue;
        }
        let speed = starts.random_range(lo..=sampling.speed.hi);
        let av = AvState { x: 0.0, y: 0.0, v: speed, yaw: 0.0 };
        let cyclist = CyclistState { x: s[0], y: s[2], v: speed + s[1] };
        let ep = Episode::against(&scenario, nav, value, av, cyclist);
        let seed = match underneath {
            Underneath::Random { seed } => seed + runs.len() as u64,
            Underneath::Greedy(_) => 0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        runs.push(drive(filter, nav, underneath, settings, ep, true, &mut rng)?);
    }
    Ok(runs)
}

/// Runs from the start of every scenario whose first state has `V > margin`, against its
/// recorded cyclist, for the horizon (or until the episode ends).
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
        if value.at(ep.relative()).is_none_or(|v| v.value <= margin) {
            continue;
        }
        let seed = match underneath {
            Underneath::Random { seed } => seed + k as u64,
            Underneath::Greedy(_) => 0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        runs.push(drive(filter, nav, underneath, settings, ep, false, &mut rng)?);
    }
    Ok(runs)
}

/// What a set of runs shows.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Runs.
    pub runs: usize,
    /// Runs that reached `V_T <= 0`.
    pub unsafe_runs: usize,
    /// Runs that broke their start's promise (`V_{T-t} <= 0` at some time `t`).
    pub broken_promises: usize,
    /// Of those, how many per cause (every cause, in [`Cause::ALL`]'s order).
    pub by_cause: Vec<(Cause, usize)>,
    /// Mean interventions per run.
    pub interventions_per_run: f64,
    /// The smallest `V` over every run [m].
    pub min_value: f64,
}

impl Summary {
    /// The summary of `runs`.
    pub fn of(runs: &[Run]) -> Self {
        let unsafe_runs = runs.iter().filter(|r| r.first_unsafe.is_some()).count();
        let by_cause = Cause::ALL.map(|c| (c, runs.iter().filter(|r| r.cause == Some(c)).count())).to_vec();
        Self {
            runs: runs.len(),
            unsafe_runs,
            broken_promises: runs.iter().filter(|r| r.min_promise <= 0.0).count(),
            by_cause,
            interventions_per_run: runs.iter().map(|r| r.interventions as f64).sum::<f64>() / runs.len().max(1) as f64,
            min_value: runs.iter().map(|r| r.min_value).fold(f64::INFINITY, f64::min),
        }
    }

    /// Share of runs that reached `V <= 0` [%].
    pub fn unsafe_percent(&self) -> f64 {
        100.0 * self.unsafe_runs as f64 / self.runs.max(1) as f64
    }

    /// Unsafe runs neither the finite horizon nor the simulator's departures from the game
    /// explain.
    pub fn unexplained(&self) -> usize {
        self.by_cause.iter().filter(|(c, _)| *c == Cause::Discretisation).map(|(_, n)| n).sum()
    }
}

/// How far `V` can fall in one step under the best action against the worst-case cyclist:
/// `V(s) - max_a V(s'_a)` over the grid's nodes with `0 < V <= band` and the AV at each of
/// `speeds` (straight, the cyclist's speed not negative). The margin must cover it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OneStepDrop {
    /// Node-and-speed pairs measured.
    pub measured: usize,
    /// The largest drop [m] (negative: `V` never falls).
    pub max: f64,
    /// The 99th percentile [m].
    pub p99: f64,
    /// Where the largest drop is: the state and the speed.
    pub at: ([f64; 3], f64),
}

/// Measures [`OneStepDrop`] for `filter` at `speeds`.
pub fn one_step_drop(filter: &SafetyFilter<'_>, nav: &NavSettings, speeds: &[f64], band: f64) -> OneStepDrop {
    let value = filter.value();
    let grid = value.grid();
    let [n0, n1, n2] = grid.shape();
    let mut drops: Vec<(f64, [f64; 3], f64)> = Vec::new();
    for i in 0..n0 {
        for j in 0..n1 {
            for k in 0..n2 {
                let v = f64::from(value.values()[[i, j, k]]);
                if !(v > 0.0 && v <= band) {
                    continue;
                }
                let s = grid.state([i, j, k]);
                for &speed in speeds.iter().filter(|&&speed| speed + s[1] >= 0.0) {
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
                        .filter_map(|a| value.at(filter.predict(&obs, a, d)))
                        .map(|x| x.value)
                        .fold(f64::NEG_INFINITY, f64::max);
                    drops.push((v - best, s, speed));
                }
            }
        }
    }
    drops.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (max, at_s, at_v) = drops.last().copied().unwrap_or((f64::NEG_INFINITY, [0.0; 3], 0.0));
    let p99 = drops.get((drops.len() as f64 * 0.99) as usize).map_or(f64::NEG_INFINITY, |d| d.0);
    OneStepDrop { measured: drops.len(), max, p99, at: (at_s, at_v) }
}
