//! The navigation episode: a recorded cyclist event replayed around an AV driven by the
//! discrete actions, with the observation, reward and endings of docs/model.md section 4.

use serde::{Deserialize, Serialize};

use super::actions::{Action, ActionSet};
use super::settings::{NavigationConfig, RewardConfig};
use crate::data::event::CyclistEvent;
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

/// A cyclist event prepared for simulation.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// The store's id of the event, if it has one.
    pub event_id: Option<i64>,
    /// Sample times from the first [s].
    times: Vec<f64>,
    /// The cyclist's `(x, y, longitudinal speed)` at the samples.
    cyclist: Vec<[f64; 3]>,
    /// The human driver at the samples.
    human: Vec<AvState>,
    /// The human's relative states at the samples (as recorded).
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
        let left = median(s.iter().filter_map(|x| x.lane_left.map(|l| x.host_y + l)).collect());
        let right = median(s.iter().filter_map(|x| x.lane_right.map(|r| x.host_y - r)).collect());
        let half = nav.default_lane_width / 2.0;
        let (left_line, right_line) = match (left, right) {
            (Some(l), Some(r)) if l > r => (l, r),
            (Some(l), None) => (l, l - 2.0 * half),
            (None, Some(r)) => (r + 2.0 * half, r),
            _ => (s[0].host_y + half, s[0].host_y - half),
        };
        let duration = *times.last().expect("two samples");
        Some(Self {
            event_id,
            times,
            cyclist,
            human,
            human_relative,
            road: Road { left_line, right_line, left_limit: left_line + nav.overtaking_width },
            goal_x: s[s.len() - 1].host_x,
            time_limit: nav.time_limit.0 * duration + nav.time_limit.1,
        })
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
        Self { event_id: None, times, cyclist, human, human_relative, road, goal_x, time_limit }
    }

    /// The human driver's duration [s].
    pub fn duration(&self) -> f64 {
        *self.times.last().unwrap_or(&0.0)
    }

    /// The AV's initial state: the human driver's.
    pub fn start(&self) -> AvState {
        self.human[0]
    }

    /// The cyclist's `(x, y, speed)` at time `t`: linear between samples, at its last speed
    /// and line after the last.
    pub fn cyclist_at(&self, t: f64) -> [f64; 3] {
        let n = self.times.len();
        let last = self.times[n - 1];
        if t >= last {
            let c = self.cyclist[n - 1];
            return [c[0] + c[2] * (t - last), c[1], c[2]];
        }
        let i = self.times.partition_point(|&x| x <= t).clamp(1, n - 1);
        let (ta, tb) = (self.times[i - 1], self.times[i]);
        let w = if tb > ta { ((t - ta) / (tb - ta)).clamp(0.0, 1.0) } else { 0.0 };
        let (a, b) = (self.cyclist[i - 1], self.cyclist[i]);
        std::array::from_fn(|d| a[d] + w * (b[d] - a[d]))
    }

    /// The human driver's trajectory as recorded: times, states, relative states.
    pub fn human(&self) -> impl Iterator<Item = (f64, AvState, [f64; 3])> + '_ {
        self.times.iter().zip(&self.human).zip(&self.human_relative).map(|((&t, &h), &r)| (t, h, r))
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

    /// The cyclist's `(x, y, speed)` now.
    pub fn cyclist(&self) -> [f64; 3] {
        match self.driven {
            Some(c) => [c.x, c.y, c.v],
            None => self.scenario.cyclist_at(self.t),
        }
    }

    /// The relative state now.
    pub fn relative(&self) -> [f64; 3] {
        relative_state(&self.av, self.cyclist())
    }

    /// The state now as a value function takes it.
    pub fn encounter(&self) -> Encounter {
        encounter(&self.av, self.cyclist())
    }

    /// The observation now, in physical units.
    pub fn raw_observation(&self) -> RawObservation {
        let [dx, dv, dy] = self.relative();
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
        let s = self.relative();
        let g = s[0].hypot(s[2]) - nav.collision_radius;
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
                    .at(&self.encounter())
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
mod tests {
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
