//! The navigation episode: a recorded cyclist event replayed around an AV driven by the
//! discrete actions, with the observation, reward and endings of docs/model.md section 4.

use serde::{Deserialize, Serialize};

use super::actions::{Action, ActionSet};
use super::settings::{NavigationConfig, RewardConfig};
use crate::data::event::{CyclistEvent, Sample};
use crate::reach::DynamicsConfig;
use crate::reach::dynamics::speed::saturated_step;
use crate::reach::{Encounter, ValueFunction};

/// Width of the observation vector.
pub const OBSERVATION: usize = 7;

/// What the observation's entries are divided by, in order: `dx` [m], `dv` [m/s], `dy` [m],
/// AV speed [m/s], distance to the left lane line [m], distance to the right lane line [m],
/// distance to the goal [m]. Recorded in every policy artifact.
pub const OBSERVATION_SCALE: [f64; OBSERVATION] = [20.0, 5.0, 2.0, 15.0, 2.0, 2.0, 50.0];

/// The navigation settings of a configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct NavSettings {
    /// Step [s].
    pub dt: f64,
    /// The actions.
    pub actions: ActionSet,
    /// Reward weights.
    pub reward: RewardConfig,
    /// Collision radius `r` [m].
    pub collision_radius: f64,
    /// Largest AV speed [m/s].
    pub max_speed: f64,
    /// Largest speed of a driven cyclist [m/s] (the game's: `dynamics.cyclist_max_speed`).
    pub cyclist_max_speed: f64,
    /// Time limit = factor * human duration + extra.
    pub time_limit: (f64, f64),
    /// Road left of the left lane line [m].
    pub overtaking_width: f64,
    /// Lane width without usable lane lines [m].
    pub default_lane_width: f64,
}

impl NavSettings {
    /// The settings of `navigation` in the game `dynamics`.
    pub fn new(navigation: &NavigationConfig, dynamics: &DynamicsConfig) -> Self {
        let n = navigation;
        Self {
            dt: n.dt,
            actions: ActionSet::new(n, dynamics.vehicle.accel, dynamics.vehicle.max_yaw),
            reward: n.reward.clone(),
            collision_radius: dynamics.collision_radius,
            max_speed: dynamics.vehicle.max_speed,
            cyclist_max_speed: dynamics.cyclist_max_speed,
            time_limit: (n.time_limit_factor, n.time_limit_extra),
            overtaking_width: n.overtaking_width,
            default_lane_width: n.default_lane_width,
        }
    }
}

/// The road in the road frame (y left of the lane centre).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Road {
    /// The left lane line [m].
    pub left_line: f64,
    /// The right lane line [m].
    pub right_line: f64,
    /// Leaving `[right_line, left_line + overtaking_width]` is leaving the road.
    pub left_limit: f64,
}

/// The AV's state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AvState {
    /// Along the road [m].
    pub x: f64,
    /// Left of the lane centre [m].
    pub y: f64,
    /// Speed [m/s].
    pub v: f64,
    /// Yaw angle to the road [rad].
    pub yaw: f64,
}

impl AvState {
    /// The state one step of `dt` [s] after `action`: kinematic unicycle motion along the
    /// action's yaw, the speed changing at the action's acceleration and kept in
    /// `[0, max_speed]`, integrated exactly over the step, as the game with speed models it
    /// (the simulator's one step, which the safety filter's prediction shares). So the game's
    /// vehicle stops, speeds up and moves sideways exactly as this one does: no better.
    pub fn advanced(&self, action: Action, dt: f64, max_speed: f64) -> Self {
        let (distance, v) = saturated_step(self.v, action.accel, dt, max_speed);
        Self { x: self.x + distance * action.yaw.cos(), y: self.y + distance * action.yaw.sin(), v, yaw: action.yaw }
    }
}

/// A cyclist moved by inputs rather than replaying a track: the game's worst case (the HJ
/// optimal disturbance), or any other. A point in the road frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CyclistState {
    /// Along the road [m].
    pub x: f64,
    /// Left of the lane centre [m].
    pub y: f64,
    /// Longitudinal speed [m/s].
    pub v: f64,
}

impl CyclistState {
    /// The state one step of `dt` [s] after holding the disturbance `(a_c [m/s^2], w_c [m/s])`,
    /// its speed kept in `[0, max_speed]`: the game's dynamics integrated exactly over the
    /// step (the speed stops at an end of its interval and stays there for the rest of it).
    pub fn advanced(&self, [accel, lateral]: [f64; 2], dt: f64, max_speed: f64) -> Self {
        let (distance, v) = saturated_step(self.v, accel, dt, max_speed);
        Self { x: self.x + distance, y: self.y + lateral * dt, v }
    }
}

/// The relative state `(x_c - x, v_c - v cos(yaw), y_c - y)` of a cyclist and the AV.
pub fn relative_state(av: &AvState, cyclist: [f64; 3]) -> [f64; 3] {
    [cyclist[0] - av.x, cyclist[2] - av.v * av.yaw.cos(), cyclist[1] - av.y]
}

/// The state of a cyclist `(x, y, speed)` and the AV as a value function takes it: the
/// relative state with the AV's speed and yaw.
pub fn encounter(av: &AvState, cyclist: [f64; 3]) -> Encounter {
    let [dx, dv, dy] = relative_state(av, cyclist);
    Encounter { dx, dv, dy, speed: Some(av.v), yaw: av.yaw }
}

/// A cyclist's recorded track in a scenario: its `(x, y, longitudinal speed)` at sample
/// times from the scenario's start. It takes part from its first sample on (docs/model.md
/// section 8: a cyclist enters a scene when it is first seen).
#[derive(Clone, Debug, PartialEq)]
struct Track {
    times: Vec<f64>,
    states: Vec<[f64; 3]>,
}

impl Track {
    /// The state at `t`: linear between samples, at its last speed and line after the last.
    fn at(&self, t: f64) -> [f64; 3] {
        let n = self.times.len();
        let last = self.times[n - 1];
        if t >= last {
            let c = self.states[n - 1];
            return [c[0] + c[2] * (t - last), c[1], c[2]];
        }
        let i = self.times.partition_point(|&x| x <= t).clamp(1, n - 1);
        let (ta, tb) = (self.times[i - 1], self.times[i]);
        let w = if tb > ta { ((t - ta) / (tb - ta)).clamp(0.0, 1.0) } else { 0.0 };
        let (a, b) = (self.states[i - 1], self.states[i]);
        std::array::from_fn(|d| a[d] + w * (b[d] - a[d]))
    }

    /// Whether the cyclist has been seen by `t`.
    fn present(&self, t: f64) -> bool {
        t >= self.times[0] - 1e-9
    }
}

/// A cyclist event, or a scene of several (docs/model.md section 5a), prepared for
/// simulation.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// The store's id of the event (of a scene: its first event), if it has one.
    pub event_id: Option<i64>,
    /// The human driver's sample times from the first [s].
    times: Vec<f64>,
    /// The cyclists' tracks: one for an event, the first the earliest seen.
    cyclists: Vec<Track>,
    /// The human driver at the samples.
    human: Vec<AvState>,
    /// The human's relative states to the one cyclist at the samples (as recorded); empty
    /// for a scene of several, whose relative states are computed from the tracks.
    human_relative: Vec<[f64; 3]>,
    /// The road.
    pub road: Road,
    /// The human driver's last longitudinal position [m].
    pub goal_x: f64,
    /// The episode's time limit [s].
    pub time_limit: f64,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// The road of recorded samples: the median lane lines seen (one line seen: the other a
/// default lane width away; none: a default lane around the first sample).
fn road_of<'a>(samples: impl IntoIterator<Item = &'a Sample> + Clone, nav: &NavSettings) -> Road {
    let s = samples.clone().into_iter();
    let left = median(s.filter_map(|x| x.lane_left.map(|l| x.host_y + l)).collect());
    let right = median(samples.clone().into_iter().filter_map(|x| x.lane_right.map(|r| x.host_y - r)).collect());
    let half = nav.default_lane_width / 2.0;
    let first_y = samples.into_iter().next().map_or(0.0, |x| x.host_y);
    let (left_line, right_line) = match (left, right) {
        (Some(l), Some(r)) if l > r => (l, r),
        (Some(l), None) => (l, l - 2.0 * half),
        (None, Some(r)) => (r + 2.0 * half, r),
        _ => (first_y + half, first_y - half),
    };
    Road { left_line, right_line, left_limit: left_line + nav.overtaking_width }
}

impl Scenario {
    /// The scenario of a recorded event; `None` for an event with fewer than two samples.
    pub fn from_event(event: &CyclistEvent, event_id: Option<i64>, nav: &NavSettings) -> Option<Self> {
        let s = &event.samples;
        if s.len() < 2 {
            return None;
        }
        let t0 = s[0].t;
        let times: Vec<f64> = s.iter().map(|x| x.t - t0).collect();
        let cyclist = s.iter().map(|x| [x.host_x + x.dx, x.host_y + x.dy, x.host_speed + x.dv]).collect();
        let human = s.iter().map(|x| AvState { x: x.host_x, y: x.host_y, v: x.host_speed, yaw: 0.0 }).collect();
        let human_relative = s.iter().map(|x| [x.dx, x.dv, x.dy]).collect();
        let duration = *times.last().expect("two samples");
        Some(Self {
            event_id,
            cyclists: vec![Track { times: times.clone(), states: cyclist }],
            times,
            human,
            human_relative,
            road: road_of(s, nav),
            goal_x: s[s.len() - 1].host_x,
            time_limit: nav.time_limit.0 * duration + nav.time_limit.1,
        })
    }

    /// The scenario of a scene (docs/model.md section 5a): its events, each one cyclist's
    /// track with the store's id, in any order; `None` when no event has two samples.
    ///
    /// The events are laid on one clock by their first detections, the earliest first. The
    /// human driver's track is the earliest event's, continued by each later event's host
    /// samples past its end; a later event's positions are shifted to where the host was
    /// when it began (between samples: linear; past the end: at the last speed). Each
    /// cyclist takes part from its first detection; the road is the median of every
    /// event's lane lines. A scene of one event is exactly that event's scenario.
    pub fn from_scene(events: &[(&CyclistEvent, i64)], nav: &NavSettings) -> Option<Self> {
        let mut tracked: Vec<(&CyclistEvent, i64)> =
            events.iter().copied().filter(|(e, _)| e.samples.len() >= 2).collect();
        // A track's first sample on the trip's clock [s]: its first detection, plus the time
        // to its first kept sample (detections without the host's row are not kept).
        let first_seen = |e: &CyclistEvent| e.start_time_cs as f64 / 100.0 + e.samples[0].t;
        tracked.sort_by(|(a, i), (b, j)| first_seen(a).total_cmp(&first_seen(b)).then(i.cmp(j)));
        let (&(first, first_id), rest) = tracked.split_first()?;
        let mut scenario = Self::from_event(first, Some(first_id), nav)?;
        if rest.is_empty() {
            return Some(scenario);
        }
        for (e, _) in rest {
            let s = &e.samples;
            let (begin, t0) = (first_seen(e) - first_seen(first), s[0].t);
            let shift = scenario.human_x_at(begin) - s[0].host_x;
            let end = scenario.duration();
            for x in s.iter().filter(|x| begin + x.t - t0 > end + 1e-9) {
                scenario.times.push(begin + x.t - t0);
                scenario.human.push(AvState { x: x.host_x + shift, y: x.host_y, v: x.host_speed, yaw: 0.0 });
            }
            scenario.cyclists.push(Track {
                times: s.iter().map(|x| begin + x.t - t0).collect(),
                states: s.iter().map(|x| [x.host_x + shift + x.dx, x.host_y + x.dy, x.host_speed + x.dv]).collect(),
            });
        }
        scenario.human_relative.clear();
        scenario.road = road_of(tracked.iter().flat_map(|(e, _)| &e.samples), nav);
        scenario.goal_x = scenario.human.last().expect("two samples").x;
        scenario.time_limit = nav.time_limit.0 * scenario.duration() + nav.time_limit.1;
        Some(scenario)
    }

    /// The human driver's longitudinal position at `t` (linear between samples, at the
    /// last speed after the last).
    fn human_x_at(&self, t: f64) -> f64 {
        let n = self.times.len();
        let last = self.human[n - 1];
        if t >= self.times[n - 1] {
            return last.x + last.v * (t - self.times[n - 1]);
        }
        let i = self.times.partition_point(|&x| x <= t).clamp(1, n - 1);
        let (ta, tb) = (self.times[i - 1], self.times[i]);
        let w = if tb > ta { ((t - ta) / (tb - ta)).clamp(0.0, 1.0) } else { 0.0 };
        self.human[i - 1].x + w * (self.human[i].x - self.human[i - 1].x)
    }

    /// A scenario from explicit tracks (for tests and what-if runs): the cyclist's and the
    /// human's states at `times`, the road's lines.
    pub fn from_tracks(
        times: Vec<f64>,
        cyclist: Vec<[f64; 3]>,
        human: Vec<AvState>,
        road: Road,
        time_limit: f64,
    ) -> Self {
        let human_relative = cyclist.iter().zip(&human).map(|(c, h)| [c[0] - h.x, c[2] - h.v, c[1] - h.y]).collect();
        let goal_x = human.last().map_or(0.0, |h| h.x);
        let cyclists = vec![Track { times: times.clone(), states: cyclist }];
        Self { event_id: None, times, cyclists, human, human_relative, road, goal_x, time_limit }
    }

    /// The human driver's duration [s].
    pub fn duration(&self) -> f64 {
        *self.times.last().unwrap_or(&0.0)
    }

    /// The AV's initial state: the human driver's.
    pub fn start(&self) -> AvState {
        self.human[0]
    }

    /// The (first) cyclist's `(x, y, speed)` at time `t`: linear between samples, at its
    /// last speed and line after the last.
    pub fn cyclist_at(&self, t: f64) -> [f64; 3] {
        self.cyclists[0].at(t)
    }

    /// How many cyclists the scenario has (one for an event).
    pub fn cyclist_count(&self) -> usize {
        self.cyclists.len()
    }

    /// The cyclists seen by `t` (the first always is), their `(x, y, speed)` at `t`.
    pub fn cyclists_at(&self, t: f64) -> impl Iterator<Item = [f64; 3]> + '_ {
        self.cyclists.iter().filter(move |c| c.present(t)).map(move |c| c.at(t))
    }

    /// Every cyclist's track as `(t, x, y)` at its samples (for pictures).
    pub fn tracks(&self) -> Vec<Vec<(f64, f64, f64)>> {
        self.cyclists.iter().map(|c| c.times.iter().zip(&c.states).map(|(&t, s)| (t, s[0], s[1])).collect()).collect()
    }

    /// The human driver's trajectory as recorded: times, states, and the relative states to
    /// the cyclists seen by then (of an event: its one cyclist, as recorded).
    pub fn human(&self) -> impl Iterator<Item = (f64, AvState, Vec<[f64; 3]>)> + '_ {
        self.times.iter().zip(&self.human).enumerate().map(|(i, (&t, &h))| {
            let relative = match self.human_relative.get(i) {
                Some(&r) => vec![r],
                None => self.cyclists_at(t).map(|c| relative_state(&h, c)).collect(),
            };
            (t, h, relative)
        })
    }
}

/// The scenarios of `(event, id)` pairs (events with fewer than two samples are skipped).
pub fn scenarios<'a>(events: impl IntoIterator<Item = (&'a CyclistEvent, i64)>, nav: &NavSettings) -> Vec<Scenario> {
    events.into_iter().filter_map(|(e, id)| Scenario::from_event(e, Some(id), nav)).collect()
}

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Ending {
    /// The AV reached the goal.
    Goal,
    /// `g(s) <= 0`.
    Collision,
    /// The AV left the road.
    OffRoad,
    /// The time limit passed (a truncation, not a terminal state).
    TimeLimit,
}

impl Ending {
    /// Every ending.
    pub const ALL: [Self; 4] = [Self::Goal, Self::Collision, Self::OffRoad, Self::TimeLimit];

    /// The name in the store, CSV and the API.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Goal => "goal",
            Self::Collision => "collision",
            Self::OffRoad => "off-road",
            Self::TimeLimit => "time-limit",
        }
    }

    /// The ending of a name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.as_str() == s)
    }

    /// Whether the state is terminal for bootstrapping (the time limit is not).
    pub fn is_terminal(self) -> bool {
        self != Self::TimeLimit
    }
}

/// The reward of one step, term by term.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardTerms {
    /// The time penalty.
    pub time: f64,
    /// Progress toward the goal.
    pub progress: f64,
    /// `w_s * clip(V(s'), -c, c)`.
    pub safety: f64,
    /// The goal bonus.
    pub goal: f64,
    /// The collision penalty.
    pub collision: f64,
    /// The off-road penalty.
    pub off_road: f64,
}

impl RewardTerms {
    /// The reward.
    pub fn total(&self) -> f64 {
        self.time + self.progress + self.safety + self.goal + self.collision + self.off_road
    }
}

/// What the policy sees, in physical units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RawObservation {
    /// Longitudinal range, cyclist ahead > 0 [m].
    pub dx: f64,
    /// Longitudinal relative speed `v_c - v cos(yaw)`, closing < 0 [m/s].
    pub dv: f64,
    /// Lateral range, cyclist to the left > 0 [m].
    pub dy: f64,
    /// AV speed [m/s].
    pub speed: f64,
    /// Distance from the AV to the left lane line (positive inside the lane) [m].
    pub lane_left: f64,
    /// Distance from the AV to the right lane line (positive inside the lane) [m].
    pub lane_right: f64,
    /// Distance along the road to the goal [m].
    pub goal_distance: f64,
    /// The AV's yaw angle to the road [rad] (default 0). Not a network input: the safety
    /// filter uses it to tell the cyclist's speed from `dv`.
    #[serde(default)]
    pub yaw: f64,
}

impl RawObservation {
    /// The relative state `(dx, dv, dy)`.
    pub fn relative(&self) -> [f64; 3] {
        [self.dx, self.dv, self.dy]
    }

    /// The state as a value function takes it: the relative state, the speed and the yaw.
    pub fn encounter(&self) -> Encounter {
        Encounter { dx: self.dx, dv: self.dv, dy: self.dy, speed: Some(self.speed), yaw: self.yaw }
    }

    /// The network's input: each entry over its [`OBSERVATION_SCALE`].
    pub fn normalised(&self) -> [f32; OBSERVATION] {
        let raw = [self.dx, self.dv, self.dy, self.speed, self.lane_left, self.lane_right, self.goal_distance];
        std::array::from_fn(|i| (raw[i] / OBSERVATION_SCALE[i]) as f32)
    }
}

/// One step's record.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Time after the step [s].
    pub t: f64,
    /// The AV after the step.
    pub av: AvState,
    /// The relative state after the step.
    pub relative: [f64; 3],
    /// The action taken.
    pub action: usize,
    /// The reward.
    pub reward: RewardTerms,
}

/// What changes as an episode runs, apart from what it borrows: for a caller that owns the
/// scenario and settings and keeps the state between steps (the Python simulator).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeState {
    av: AvState,
    driven: Option<CyclistState>,
    t: f64,
    steps: usize,
    ending: Option<Ending>,
}

impl EpisodeState {
    /// How the episode ended, once it has.
    pub fn ending(&self) -> Option<Ending> {
        self.ending
    }
}

/// A running episode.
#[derive(Clone, Debug)]
pub struct Episode<'a> {
    scenario: &'a Scenario,
    nav: &'a NavSettings,
    value: &'a ValueFunction,
    av: AvState,
    /// A cyclist moved by inputs ([`Episode::step_against`]) instead of the scenario's track.
    driven: Option<CyclistState>,
    t: f64,
    steps: usize,
    ending: Option<Ending>,
}

impl<'a> Episode<'a> {
    /// Starts `scenario` with the reward's safety term from `value`.
    pub fn new(scenario: &'a Scenario, nav: &'a NavSettings, value: &'a ValueFunction) -> Self {
        Self { scenario, nav, value, av: scenario.start(), driven: None, t: 0.0, steps: 0, ending: None }
    }

    /// Starts `scenario`'s road, goal and time limit with the AV at `av` and a cyclist moved
    /// by the disturbances [`Episode::step_against`] is given (its track is not replayed).
    pub fn against(
        scenario: &'a Scenario,
        nav: &'a NavSettings,
        value: &'a ValueFunction,
        av: AvState,
        cyclist: CyclistState,
    ) -> Self {
        Self { scenario, nav, value, av, driven: Some(cyclist), t: 0.0, steps: 0, ending: None }
    }

    /// Its state, to [`Episode::resume`] it later.
    pub fn state(&self) -> EpisodeState {
        EpisodeState { av: self.av, driven: self.driven, t: self.t, steps: self.steps, ending: self.ending }
    }

    /// The episode of `scenario` in `state` (taken from an episode of the same scenario and
    /// settings).
    pub fn resume(scenario: &'a Scenario, nav: &'a NavSettings, value: &'a ValueFunction, state: EpisodeState) -> Self {
        let EpisodeState { av, driven, t, steps, ending } = state;
        Self { scenario, nav, value, av, driven, t, steps, ending }
    }

    /// The scenario.
    pub fn scenario(&self) -> &'a Scenario {
        self.scenario
    }

    /// The AV.
    pub fn av(&self) -> AvState {
        self.av
    }

    /// Time since the start [s].
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Steps taken.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// How the episode ended, once it has.
    pub fn ending(&self) -> Option<Ending> {
        self.ending
    }

    /// The `(x, y, speed)` now of the cyclists seen by now: the driven one, the one of an
    /// event, or those of a scene.
    pub fn cyclists(&self) -> Vec<[f64; 3]> {
        match self.driven {
            Some(c) => vec![[c.x, c.y, c.v]],
            None => self.scenario.cyclists_at(self.t).collect(),
        }
    }

    /// The cyclist's `(x, y, speed)` now; in a scene of several, the critical one's: the
    /// smallest value of the episode's value function (docs/model.md section 5a; the first
    /// among equals, a state it cannot value counting as `-inf`).
    pub fn cyclist(&self) -> [f64; 3] {
        match self.driven {
            Some(c) => [c.x, c.y, c.v],
            None if self.scenario.cyclist_count() == 1 => self.scenario.cyclist_at(self.t),
            None => {
                let cyclists = self.cyclists();
                let values: Vec<f64> = cyclists
                    .iter()
                    .map(|&c| self.value.at(&encounter(&self.av, c)).map_or(f64::NEG_INFINITY, |v| v.value))
                    .collect();
                cyclists[super::filter::critical(&values)]
            }
        }
    }

    /// The relative state now (to the critical cyclist of a scene).
    pub fn relative(&self) -> [f64; 3] {
        relative_state(&self.av, self.cyclist())
    }

    /// The state now as a value function takes it (of the critical cyclist of a scene).
    pub fn encounter(&self) -> Encounter {
        encounter(&self.av, self.cyclist())
    }

    /// The observation now, in physical units (of the critical cyclist of a scene: the one
    /// the policy acts on).
    pub fn raw_observation(&self) -> RawObservation {
        self.observation_of(self.cyclist())
    }

    /// The observations now of every cyclist seen by now (the vehicle's own fields alike in
    /// all): what the safety filter decides a scene by.
    pub fn scene_observations(&self) -> Vec<RawObservation> {
        self.cyclists().into_iter().map(|c| self.observation_of(c)).collect()
    }

    /// The policy's observation (the critical cyclist's, [`OBSERVATION`] entries) followed by
    /// the `nearest - 1` other cyclists nearest the vehicle (by the distance between centres),
    /// nearest first, each as `(seen, dx, dv, dy)`, the relative state over its scale, and
    /// `(0, 0, 0, 0)` where the scene has fewer: `OBSERVATION + 4 (nearest - 1)` entries (the
    /// Gymnasium environment's `nearest` option).
    pub fn observation_with_nearest(&self, nearest: usize) -> Vec<f32> {
        let critical = self.cyclist();
        let mut out = self.observation_of(critical).normalised().to_vec();
        let mut others: Vec<[f64; 3]> = self.cyclists();
        if let Some(i) = others.iter().position(|c| *c == critical) {
            others.remove(i);
        }
        let mut relative: Vec<[f64; 3]> = others.into_iter().map(|c| relative_state(&self.av, c)).collect();
        relative.sort_by(|a, b| a[0].hypot(a[2]).total_cmp(&b[0].hypot(b[2])));
        for k in 0..nearest.saturating_sub(1) {
            match relative.get(k) {
                Some(r) => out.extend(
                    [1.0, r[0] / OBSERVATION_SCALE[0], r[1] / OBSERVATION_SCALE[1], r[2] / OBSERVATION_SCALE[2]]
                        .map(|x| x as f32),
                ),
                None => out.extend([0.0; 4]),
            }
        }
        out
    }

    fn observation_of(&self, cyclist: [f64; 3]) -> RawObservation {
        let [dx, dv, dy] = relative_state(&self.av, cyclist);
        let road = &self.scenario.road;
        RawObservation {
            dx,
            dv,
            dy,
            speed: self.av.v,
            lane_left: road.left_line - self.av.y,
            lane_right: self.av.y - road.right_line,
            goal_distance: self.scenario.goal_x - self.av.x,
            yaw: self.av.yaw,
        }
    }

    /// Takes `action` (a driven cyclist holds its speed and line); panics if the episode
    /// has ended.
    pub fn step(&mut self, action: Action) -> StepRecord {
        self.step_against(action, [0.0, 0.0])
    }

    /// Takes `action` while a driven cyclist holds the disturbance `(a_c [m/s^2], w_c [m/s])`
    /// over the step (a replayed cyclist follows its track whatever `disturbance` says);
    /// panics if the episode has ended.
    pub fn step_against(&mut self, action: Action, disturbance: [f64; 2]) -> StepRecord {
        assert!(self.ending.is_none(), "step after the episode ended");
        let nav = self.nav;
        let w = &nav.reward;
        let dt = nav.dt;
        let before = self.av;
        let av = before.advanced(action, dt, nav.max_speed);
        self.t += dt;
        self.steps += 1;
        self.av = av;
        if let Some(c) = &mut self.driven {
            *c = c.advanced(disturbance, dt, nav.cyclist_max_speed);
        }
        // The critical cyclist once (in a scene it takes a value per cyclist).
        let critical = self.cyclist();
        let s = relative_state(&self.av, critical);
        // A collision with any cyclist of a scene ends the episode.
        let g = match self.scenario.cyclist_count() {
            1 => s[0].hypot(s[2]) - nav.collision_radius,
            _ => self.cyclists().iter().fold(f64::INFINITY, |g, &c| {
                let [dx, _, dy] = relative_state(&av, c);
                g.min(dx.hypot(dy) - nav.collision_radius)
            }),
        };
        let road = &self.scenario.road;
        let goal_x = self.scenario.goal_x;
        let mut r = RewardTerms {
            time: w.time,
            progress: w.progress * ((goal_x - before.x) - (goal_x - av.x)),
            // The simulated state is finite, so the value function answers (off the grid by its
            // one extrapolation rule).
            safety: w.safety_weight
                * self
                    .value
                    .at(&encounter(&self.av, critical))
                    .map_or(-w.safety_clip, |v| v.value)
                    .clamp(-w.safety_clip, w.safety_clip),
            ..RewardTerms::default()
        };
        self.ending = if g <= 0.0 {
            r.collision = w.collision;
            Some(Ending::Collision)
        } else if av.y < road.right_line || av.y > road.left_limit {
            r.off_road = w.off_road;
            Some(Ending::OffRoad)
        } else if av.x >= goal_x {
            r.goal = w.goal;
            Some(Ending::Goal)
        } else if self.t >= self.scenario.time_limit - 1e-9 {
            Some(Ending::TimeLimit)
        } else {
            None
        };
        StepRecord { t: self.t, av, relative: s, action: action.index, reward: r }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::Config;
    use crate::reach::grid::{Axis, Grid};

    /// A value function equal to `g` on a small grid (the reward's safety term is then the
    /// clearance).
    fn clearance_value() -> ValueFunction {
        let grid = Grid::new(vec![Axis::new(-20.0, 40.0, 61), Axis::new(-10.0, 10.0, 21), Axis::new(-4.0, 4.0, 17)]);
        let values = grid.map_states(|s| (s[0].hypot(s[2]) - 1.0) as f32);
        ValueFunction::new(
            grid,
            crate::reach::Model::Paper { vehicle: Config::defaults().dynamics.vehicle.input_box() },
            values,
            1.0,
            3.0,
        )
    }

    #[test]
    fn the_vehicle_brakes_to_rest_within_a_step_as_the_game_does() {
        let av = AvState { x: 0.0, y: 0.0, v: 0.3, yaw: 0.0 };
        let brake = Action { index: 0, accel: -4.0, yaw: 0.1 };
        // From 0.3 m/s at 4 m/s^2 it stops after 0.075 s of the 0.1 s step, having covered
        // 0.3^2 / 8 m along its yaw.
        let next = av.advanced(brake, 0.1, 30.0);
        let d = 0.3 * 0.3 / 8.0;
        assert_eq!(next.v, 0.0);
        assert!((next.x - d * 0.1f64.cos()).abs() < 1e-12 && (next.y - d * 0.1f64.sin()).abs() < 1e-12, "{next:?}");
        // Braking from 12 m/s for 3 s in steps of 0.1 s covers 12^2 / 8 = 18 m, as the
        // continuous braking of the game does, and no more.
        let mut s = AvState { v: 12.0, ..av };
        for _ in 0..30 {
            s = s.advanced(Action { yaw: 0.0, ..brake }, 0.1, 30.0);
        }
        assert!((s.x - 18.0).abs() < 1e-9 && s.v == 0.0, "{s:?}");
        // At its top speed it goes no faster.
        let top = AvState { v: 29.9, ..av }.advanced(Action { index: 0, accel: 2.0, yaw: 0.0 }, 0.1, 30.0);
        assert!(
            (top.v - 30.0).abs() < 1e-12 && (top.x - (29.9 * 0.05 + 0.0025 + 30.0 * 0.05)).abs() < 1e-12,
            "{top:?}"
        );
    }

    #[test]
    fn a_driven_cyclist_stops_at_rest_and_at_its_top_speed_within_a_step() {
        let c = CyclistState { x: 0.0, y: 0.0, v: 1.0 };
        // Braking at 5 m/s^2 from 1 m/s stops after 0.2 s of a 0.5 s step, having ridden 0.1 m.
        let stopped = c.advanced([-5.0, 0.0], 0.5, 15.0);
        assert!((stopped.v, (stopped.x - 0.1).abs() < 1e-12) == (0.0, true), "{stopped:?}");
        let top = CyclistState { x: 0.0, y: 0.0, v: 14.9 }.advanced([1.0, 0.5], 0.2, 15.0);
        assert!((top.v - 15.0).abs() < 1e-12 && (top.x - (14.9 * 0.1 + 0.005 + 15.0 * 0.1)).abs() < 1e-12, "{top:?}");
        assert!((top.y - 0.1).abs() < 1e-12);
        // Within the interval: the exact constant-acceleration step.
        let mid = c.advanced([1.0, 0.0], 0.1, 15.0);
        assert!((mid.v - 1.1).abs() < 1e-12 && (mid.x - 0.105).abs() < 1e-12);
    }

    fn settings() -> NavSettings {
        NavSettings::from_config(&Config::defaults())
    }

    /// A cyclist riding at `speed` from `x0` on the lane centre; the human follows at the
    /// same speed from 0 for `duration`.
    fn straight(x0: f64, speed: f64, human_speed: f64, duration: f64, road: Road) -> Scenario {
        let times: Vec<f64> = (0..=(duration * 10.0) as usize).map(|i| i as f64 * 0.1).collect();
        let cyclist = times.iter().map(|&t| [x0 + speed * t, 0.0, speed]).collect();
        let human = times.iter().map(|&t| AvState { x: human_speed * t, y: 0.0, v: human_speed, yaw: 0.0 }).collect();
        Scenario::from_tracks(times, cyclist, human, road, 2.0 * duration + 10.0)
    }

    fn lane() -> Road {
        Road { left_line: 1.75, right_line: -1.75, left_limit: 1.75 }
    }

    fn run(scenario: &Scenario, nav: &NavSettings, vf: &ValueFunction, action: Action) -> (Ending, f64, usize) {
        let mut ep = Episode::new(scenario, nav, vf);
        let mut total = 0.0;
        while ep.ending().is_none() {
            total += ep.step(action).reward.total();
        }
        (ep.ending().unwrap(), total, ep.steps())
    }

    #[test]
    fn braking_is_the_only_safe_choice_behind_a_slow_cyclist_on_a_narrow_lane() {
        // The cyclist rides at 2 m/s 24 m ahead, in the middle of a lane too narrow to pass
        // in (0.9 m either side of the centre, less than the collision radius from the
        // cyclist's line); the AV comes at 15 m/s. Braking at 4 m/s^2 closes 21.8 m before
        // the speeds match, at 3 m/s^2 28.8 m: only the hardest braking avoids the collision,
        // and steering while braking leaves the lane.
        let nav = settings();
        let vf = clearance_value();
        let narrow = Road { left_line: 0.9, right_line: -0.9, left_limit: 0.9 };
        let scenario = straight(24.0, 2.0, 15.0, 8.0, narrow);
        let mut safe = Vec::new();
        for action in nav.actions.all() {
            let (ending, _, _) = run(&scenario, &nav, &vf, action);
            if ending != Ending::Collision && ending != Ending::OffRoad {
                safe.push(action);
            }
        }
        assert!(!safe.is_empty(), "some action is safe");
        assert!(safe.iter().all(|a| a.accel == -4.0), "only the hardest braking is safe: {safe:?}");
    }

    #[test]
    fn constant_speed_on_an_empty_road_reaches_the_goal_at_the_human_time() {
        let nav = settings();
        let vf = clearance_value();
        // The cyclist is 30 m ahead at the same speed: the gap never closes.
        let scenario = straight(30.0, 10.0, 10.0, 5.0, lane());
        let keep = nav.actions.all().find(|a| a.accel == 0.0 && a.yaw == 0.0).unwrap();
        let (ending, total, steps) = run(&scenario, &nav, &vf, keep);
        assert_eq!(ending, Ending::Goal);
        assert_eq!(steps, 50, "50 m at 10 m/s in 0.1 s steps");
        // time + progress + goal + safety (the clearance, 30 m, clipped to c = 5).
        let w = &nav.reward;
        let want = 50.0 * w.time + w.progress * 50.0 + w.goal + 50.0 * w.safety_weight * w.safety_clip;
        assert!((total - want).abs() < 1e-6, "{total} vs {want}");
    }

    #[test]
    fn accelerating_into_the_cyclist_collides_with_the_penalty() {
        let nav = settings();
        let vf = clearance_value();
        let scenario = straight(10.0, 3.0, 12.0, 6.0, lane());
        let floor = nav.actions.all().find(|a| a.accel == 2.0 && a.yaw == 0.0).unwrap();
        let mut ep = Episode::new(&scenario, &nav, &vf);
        let mut last = None;
        while ep.ending().is_none() {
            last = Some(ep.step(floor));
        }
        assert_eq!(ep.ending(), Some(Ending::Collision));
        let last = last.unwrap();
        assert_eq!(last.reward.collision, nav.reward.collision);
        assert!(last.relative[0].hypot(last.relative[2]) <= 1.0);
        // The previous step was still clear.
        assert!(ep.steps() > 1);
    }

    #[test]
    fn each_reward_term_is_its_weight_times_its_quantity() {
        let mut nav = settings();
        let vf = clearance_value();
        let scenario = straight(8.0, 5.0, 10.0, 5.0, lane());
        let keep = nav.actions.all().find(|a| a.accel == 0.0 && a.yaw == 0.0).unwrap();
        nav.reward = RewardConfig {
            time: -0.3,
            progress: 0.7,
            goal: 0.0,
            collision: 0.0,
            off_road: 0.0,
            safety_weight: 0.2,
            safety_clip: 2.0,
        };
        let mut ep = Episode::new(&scenario, &nav, &vf);
        let r = ep.step(keep).reward;
        assert_eq!(r.time, -0.3);
        assert!((r.progress - 0.7 * 1.0).abs() < 1e-12, "1 m at 10 m/s in 0.1 s");
        // Gap after one step: 8 + 0.5 - 1 = 7.5 m; V = 6.5 clipped to 2.
        assert!((r.safety - 0.2 * 2.0).abs() < 1e-9, "{r:?}");
        // Unclipped: a larger clip gives 0.2 * 6.5.
        nav.reward.safety_clip = 100.0;
        let mut ep = Episode::new(&scenario, &nav, &vf);
        assert!((ep.step(keep).reward.safety - 0.2 * 6.5).abs() < 1e-4);
        // Off the road: steering left across a lane with no overtaking room.
        let left = nav.actions.all().find(|a| a.accel == 0.0 && a.yaw > 0.09).unwrap();
        nav.reward.off_road = -9.0;
        let (ending, _, _) = run(&scenario, &nav, &vf, left);
        assert_eq!(ending, Ending::OffRoad);
        let mut ep = Episode::new(&scenario, &nav, &vf);
        let mut last = ep.step(left);
        while ep.ending().is_none() {
            last = ep.step(left);
        }
        assert_eq!(last.reward.off_road, -9.0);
        // The time limit truncates without a penalty: standing still never arrives.
        let stop = nav.actions.all().find(|a| a.accel == -4.0 && a.yaw == 0.0).unwrap();
        let far = straight(40.0, 5.0, 10.0, 2.0, lane());
        let (ending, _, steps) = run(&far, &nav, &vf, stop);
        assert_eq!(ending, Ending::TimeLimit);
        assert_eq!(steps, 140, "2 * 2 s + 10 s at 0.1 s");
        assert!(!ending.is_terminal());
    }

    /// A recorded track: the host at 10 m/s from x = 0, the cyclist `dx0` ahead riding at
    /// `speed` on `dy`, sampled at 10 Hz for `secs`, first seen at `start_cs`.
    pub(crate) fn recorded(start_cs: i64, secs: f64, dx0: f64, speed: f64, dy: f64) -> CyclistEvent {
        let n = (secs * 10.0) as usize;
        let samples = (0..=n)
            .map(|i| {
                let t = i as f64 / 10.0;
                Sample {
                    t,
                    dx: dx0 + (speed - 10.0) * t,
                    dv: speed - 10.0,
                    dy,
                    cyclist_accel: 0.0,
                    host_speed: 10.0,
                    host_accel: 0.0,
                    lane_left: Some(1.75),
                    lane_right: Some(1.75),
                    host_x: 10.0 * t,
                    host_y: 0.0,
                }
            })
            .collect();
        CyclistEvent {
            device: 1,
            trip: 1,
            obstacle_id: start_cs,
            start_time_cs: start_cs,
            end_time_cs: start_cs + (secs * 100.0) as i64,
            samples,
            dropped_by: None,
        }
    }

    #[test]
    fn a_scene_of_one_event_is_that_events_scenario() {
        let nav = settings();
        let e = recorded(500, 4.0, 20.0, 5.0, 0.5);
        assert_eq!(Scenario::from_scene(&[(&e, 7)], &nav), Scenario::from_event(&e, Some(7), &nav));
        assert_eq!(Scenario::from_scene(&[], &nav), None);
    }

    #[test]
    fn a_scenes_tracks_lie_on_one_clock_and_one_road() {
        let nav = settings();
        // The second cyclist is first seen 2 s after the first, 15 m ahead of the host then
        // (its own event's positions start at 0); its track runs 3 s past the first's end.
        let (a, b) = (recorded(1_000, 4.0, 20.0, 5.0, 0.0), recorded(1_200, 5.0, 15.0, 4.0, -0.5));
        let scene = Scenario::from_scene(&[(&b, 2), (&a, 1)], &nav).expect("a scene");
        assert_eq!((scene.event_id, scene.cyclist_count()), (Some(1), 2));
        // The host drives 10 m/s from x = 0 for 7 s: 70 m; the time limit is the event's rule.
        assert!((scene.duration() - 7.0).abs() < 1e-9 && (scene.goal_x - 70.0).abs() < 1e-9, "{}", scene.goal_x);
        assert!((scene.time_limit - (nav.time_limit.0 * 7.0 + nav.time_limit.1)).abs() < 1e-9);
        assert_eq!(scene.cyclists_at(1.9).count(), 1);
        let seen: Vec<[f64; 3]> = scene.cyclists_at(3.0).collect();
        // At 3 s: the first 20 + 5 * 3 = 35 m; the second 20 + 15 + 4 * 1 = 39 m, on its line.
        assert_eq!(seen.len(), 2);
        assert!((seen[0][0] - 35.0).abs() < 1e-9 && (seen[1][0] - 39.0).abs() < 1e-9, "{seen:?}");
        assert!((seen[1][1] + 0.5).abs() < 1e-12 && seen[1][2] == 4.0);
        // The human's relative states are to every cyclist seen.
        let human: Vec<_> = scene.human().collect();
        assert_eq!(human.len(), 71);
        assert_eq!(human[30].2.len(), 2);
        assert!((human[30].2[1][0] - 9.0).abs() < 1e-9, "{:?}", human[30]);
        assert_eq!(scene.road, Road { left_line: 1.75, right_line: -1.75, left_limit: 1.75 + nav.overtaking_width });
    }

    #[test]
    fn a_track_whose_first_detections_were_not_kept_lies_where_it_was_seen() {
        let nav = settings();
        // The second track was first detected 1.5 s after the first, but its samples start
        // 0.5 s later (its first detections had no host row): it is seen from 2 s on.
        let a = recorded(1_000, 4.0, 20.0, 5.0, 0.0);
        let mut b = recorded(1_150, 3.0, 15.0, 4.0, -0.5);
        for x in &mut b.samples {
            x.t += 0.5;
        }
        let scene = Scenario::from_scene(&[(&a, 1), (&b, 2)], &nav).unwrap();
        assert_eq!((scene.cyclists_at(1.95).count(), scene.cyclists_at(2.0).count()), (1, 2));
        // At 2 s the host is at 20 m, so the second cyclist is at 20 + 15 m.
        let seen: Vec<[f64; 3]> = scene.cyclists_at(2.0).collect();
        assert!((seen[1][0] - 35.0).abs() < 1e-9, "{seen:?}");
        assert!((scene.duration() - 5.0).abs() < 1e-9);
    }

    #[test]
    fn a_scene_episode_watches_the_critical_cyclist_and_ends_on_any_collision() {
        let nav = settings();
        let vf = clearance_value();
        // A slow cyclist far ahead and, from 1 s on, a nearer, slower one: constant speed runs
        // into the second, which the first's event alone never sees.
        let (far, near) = (recorded(0, 6.0, 40.0, 9.0, 0.0), recorded(100, 6.0, 12.0, 2.0, 0.0));
        let keep = nav.actions.all().find(|a| a.accel == 0.0 && a.yaw == 0.0).unwrap();
        let alone = Scenario::from_event(&far, Some(1), &nav).unwrap();
        let (ending, _, _) = run(&alone, &nav, &vf, keep);
        assert_ne!(ending, Ending::Collision);
        let scene = Scenario::from_scene(&[(&far, 1), (&near, 2)], &nav).unwrap();
        let mut ep = Episode::new(&scene, &nav, &vf);
        assert!((ep.raw_observation().dx - 40.0).abs() < 1e-9, "only the first is seen at 0 s");
        for _ in 0..11 {
            ep.step(keep);
        }
        // At 1.1 s the second is 12 - 8 * 0.1 = 11.2 m ahead, the first 40 - 1.1 = 38.9 m.
        let obs = ep.raw_observation();
        assert!((obs.dx - 11.2).abs() < 1e-9, "{obs:?}");
        assert_eq!(ep.scene_observations().len(), 2);
        // The nearest-cyclists observation: the critical one's, then the far one, then
        // padding.
        let wide = ep.observation_with_nearest(3);
        assert_eq!(wide.len(), OBSERVATION + 8);
        assert_eq!(wide[..OBSERVATION], ep.raw_observation().normalised());
        assert_eq!(wide[OBSERVATION], 1.0);
        assert!((f64::from(wide[OBSERVATION + 1]) * OBSERVATION_SCALE[0] - 38.9).abs() < 1e-4, "{wide:?}");
        assert_eq!(wide[OBSERVATION + 4..], [0.0; 4]);
        assert_eq!(ep.observation_with_nearest(1), ep.raw_observation().normalised().to_vec());
        while ep.ending().is_none() {
            ep.step(keep);
        }
        assert_eq!(ep.ending(), Some(Ending::Collision));
        assert!(ep.relative()[0].hypot(ep.relative()[2]) <= nav.collision_radius, "{:?}", ep.relative());
    }

    #[test]
    fn episodes_are_deterministic_and_the_cyclist_replays_its_track() {
        let nav = settings();
        let vf = clearance_value();
        let scenario = straight(15.0, 4.0, 9.0, 4.0, lane());
        let c = scenario.cyclist_at(0.05);
        assert!((c[0] - 15.2).abs() < 1e-9 && c[1] == 0.0 && c[2] == 4.0, "{c:?}");
        // After the track: at the last speed.
        let c = scenario.cyclist_at(5.0);
        assert!((c[0] - (15.0 + 4.0 * 5.0)).abs() < 1e-9);
        let trace = || {
            let mut ep = Episode::new(&scenario, &nav, &vf);
            (0..20).map(|i| ep.step(nav.actions.get(i % nav.actions.len()))).collect::<Vec<_>>()
        };
        assert_eq!(trace(), trace());
    }
}
