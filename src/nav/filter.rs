//! The least-restrictive HJ safety filter (docs/model.md section 5, "The safety filter";
//! beyond the paper).
//!
//! The filter looks ahead with a backup: the HJ optimal safe control `u*(s)` of the value
//! function (from its gradient), mapped onto the closest discrete action, followed for
//! `lookahead` seconds against the cyclist's best reply at every step (the corner of its box
//! at the state, the startled box where the game's comfort map says so, whose next state has
//! the smallest `V`). The policy's action stands when, one step after it (against the best
//! reply), the backup keeps `V` above the margin for the whole lookahead; otherwise the
//! filter takes the backup's own action when that keeps the margin and stays on the road,
//! else the action, among those that keep the AV on the road, whose next state gives the
//! backup the largest smallest `V` (the game has no road: when no action on the road keeps
//! `V > 0`, among all, since leaving the road beats a collision). So when every action
//! keeps the margin, the policy's own action is kept.
//!
//! Why the lookahead: a one-step filter (`lookahead = 0`) reads `V` interpolated between
//! nodes, which the discrete actions cannot always keep from falling a little at a step;
//! the falls add up over a run (docs/model.md section 5 measures both).
//!
//! Every prediction is the simulator's own step ([`AvState::advanced`] and
//! [`CyclistState::advanced`]): against a cyclist that plays the predicted input, the
//! predicted state is the next state exactly.

use serde::Serialize;

use super::actions::{Action, ActionSet};
use super::env::{AvState, CyclistState, RawObservation, encounter};
use crate::reach::{Encounter, ValueFunction, ValueRule};

/// How the filter decides.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterSettings {
    /// The policy's action stands while the backup keeps `V` above this after it [m].
    pub margin: f64,
    /// The simulator's step [s].
    pub dt: f64,
    /// The AV's largest speed [m/s].
    pub max_speed: f64,
    /// The driven cyclist's largest speed [m/s].
    pub cyclist_max_speed: f64,
    /// Road left of the left lane line [m] (the road's left edge beyond `lane_left`).
    pub overtaking_width: f64,
    /// Steps the backup is followed after an action (0: the value one step ahead alone).
    pub lookahead_steps: usize,
    /// The action set's spans `(acceleration [m/s^2], lateral velocity at the top speed
    /// [m/s])`: how the backup's control is matched to the closest action (the game with
    /// speed, whose control gives the yaw itself, matches the yaw over the yaws' span).
    pub spans: [f64; 2],
}

impl FilterSettings {
    /// The simulator's step and speeds of `nav`, with `margin` [m] and a lookahead of
    /// `lookahead` [s] (whole steps, rounded).
    pub fn of(nav: &super::env::NavSettings, margin: f64, lookahead: f64) -> Self {
        let accels = &nav.actions.accels;
        let (lo, hi) = accels.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &a| (l.min(a), h.max(a)));
        let yaw = nav.actions.yaws.iter().fold(0.0f64, |m, y| m.max(y.abs()));
        Self {
            margin,
            dt: nav.dt,
            max_speed: nav.max_speed,
            cyclist_max_speed: nav.cyclist_max_speed,
            overtaking_width: nav.overtaking_width,
            lookahead_steps: (lookahead / nav.dt).round().max(0.0) as usize,
            spans: [(hi - lo).max(1e-9), 2.0 * nav.max_speed * yaw.sin()],
        }
    }
}

/// An action's value in a scene: its limiting cyclist, the next value against it, that
/// value's rule, what the backup keeps, and the cyclist's reply.
type Limiting = (usize, f64, Option<ValueRule>, f64, [f64; 2]);

/// One step against the cyclist's best reply: the next pair, its value and rule, the reply.
type Reply = (Pair, (f64, Option<ValueRule>), [f64; 2]);

/// The AV and the cyclist, in the road frame of an observation (the AV at its origin).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Pair {
    av: AvState,
    cyclist: CyclistState,
}

impl Pair {
    fn of(obs: &RawObservation) -> Self {
        Self {
            av: AvState { x: 0.0, y: 0.0, v: obs.speed, yaw: obs.yaw },
            cyclist: CyclistState { x: obs.dx, y: obs.dy, v: obs.dv + obs.speed * obs.yaw.cos() },
        }
    }

    fn encounter(&self) -> Encounter {
        let c = &self.cyclist;
        encounter(&self.av, [c.x, c.y, c.v])
    }
}

/// The filter around a value function whose game (the cyclist's boxes) is known.
#[derive(Clone, Copy, Debug)]
pub struct SafetyFilter<'a> {
    value: &'a ValueFunction,
    settings: FilterSettings,
}

/// What the filter decided for one observation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FilterDecision {
    /// The action to take.
    pub action: Action,
    /// Whether the policy's action was replaced.
    pub replaced: bool,
    /// The predicted `V` one step after the policy's action [m] (`-inf` if it cannot be
    /// predicted: a state that is not finite).
    pub predicted_value: f64,
    /// The rule that valued that prediction (off the grid: extrapolated).
    pub predicted_rule: Option<ValueRule>,
    /// The predicted `V` one step after the action taken [m].
    pub action_value: f64,
    /// The rule that valued it.
    pub action_rule: Option<ValueRule>,
    /// The smallest `V` the backup keeps over the lookahead after the action taken (from
    /// one step after it), against the cyclist's best reply [m]; with no lookahead, the
    /// action's value.
    pub backup_value: f64,
    /// The cyclist's best reply to the policy's action over the step: `(a_c [m/s^2], w_c
    /// [m/s])`.
    pub cyclist: [f64; 2],
}

/// What the filter decided for a scene of several cyclists.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SceneDecision {
    /// The decision, its values the limiting cyclist's (the smallest over cyclists); its
    /// `cyclist` is that cyclist's best reply to the policy's action.
    pub decision: FilterDecision,
    /// `V(s_i)` now, per cyclist [m].
    pub values: Vec<f64>,
    /// The cyclist with the smallest `V` now (the policy acts on its observation).
    pub critical: usize,
    /// The cyclist that limits the action taken (its smallest kept value).
    pub limiting: usize,
    /// Whether the cyclists' escapes conflict: every `V(s_i)` is above the margin, yet no
    /// action (on the road or not) keeps them all above it one step on (with the lookahead's
    /// backup). With one cyclist it says that the filter finds no action keeping the margin
    /// although `V` is above it. Its absence is no certificate: a conflict that comes later
    /// is not seen.
    pub conflict: bool,
}

/// The index of the smallest of `values` (the first among equals; 0 for none): the critical
/// cyclist of a scene.
pub fn critical(values: &[f64]) -> usize {
    (0..values.len()).fold(0, |c, i| if values[i] < values[c] { i } else { c })
}

/// The value function has no cyclist boxes to predict the worst case from.
#[derive(Clone, Copy, Debug, thiserror::Error)]
#[error("the safety filter needs the value function's game (its cyclist boxes); rerun `cyclesafe precompute`")]
pub struct NoGame;

impl<'a> SafetyFilter<'a> {
    /// The filter over `value`, which must know its game's cyclist boxes.
    pub fn new(value: &'a ValueFunction, settings: FilterSettings) -> Result<Self, NoGame> {
        value.cyclist().ok_or(NoGame)?;
        Ok(Self { value, settings })
    }

    /// The value function it decides with.
    pub fn value(&self) -> &'a ValueFunction {
        self.value
    }

    /// Its settings.
    pub fn settings(&self) -> &FilterSettings {
        &self.settings
    }

    /// The worst-case cyclist at the observation's state, `d*(s)`; none moving for a state
    /// that is not finite (whose every prediction is unsafe anyway).
    pub fn worst_cyclist(&self, obs: &RawObservation) -> [f64; 2] {
        self.value.worst_disturbance(&obs.encounter()).ok().flatten().unwrap_or([0.0, 0.0])
    }

    /// The state one step after `action` while the cyclist holds the disturbance `cyclist`
    /// (`(a_c, w_c)`), from the observation alone: the AV at the origin of its road frame, the
    /// cyclist where the relative state puts it.
    pub fn predict(&self, obs: &RawObservation, action: Action, cyclist: [f64; 2]) -> Encounter {
        let (s, here) = (&self.settings, Pair::of(obs));
        let next = Pair {
            av: here.av.advanced(action, s.dt, s.max_speed),
            cyclist: here.cyclist.advanced(cyclist, s.dt, s.cyclist_max_speed),
        };
        next.encounter()
    }

    /// `V` at `p`, and its rule (`-inf` and none when it cannot be valued: not finite, or
    /// the speed outside the game's).
    fn valued(&self, p: &Pair) -> (f64, Option<ValueRule>) {
        self.value.at(&p.encounter()).map_or((f64::NEG_INFINITY, None), |v| (v.value, Some(v.rule)))
    }

    /// One step after `action` from `p` against the cyclist's best reply: the corner of its
    /// box at `p` whose next state has the smallest `V`. The next pair, its value and rule,
    /// and the reply.
    fn reply(&self, p: &Pair, action: Action) -> Reply {
        let s = &self.settings;
        let av = p.av.advanced(action, s.dt, s.max_speed);
        let state = self.value.coordinates(&p.encounter()).ok();
        let boxed = state.and_then(|c| self.value.cyclist_box_at(&c[..self.value.grid().dim()]).copied());
        let corners = match boxed {
            Some(b) => {
                let (a, w) = (b.accel, b.lateral_velocity);
                vec![[a.lo, w.lo], [a.lo, w.hi], [a.hi, w.lo], [a.hi, w.hi]]
            }
            None => vec![[0.0, 0.0]],
        };
        let mut worst: Option<Reply> = None;
        for d in corners {
            let next = Pair { av, cyclist: p.cyclist.advanced(d, s.dt, s.cyclist_max_speed) };
            let v = self.valued(&next);
            if worst.as_ref().is_none_or(|w| v.0 < w.1.0) {
                worst = Some((next, v, d));
            }
        }
        worst.expect("a box has corners")
    }

    /// The backup's action at `p`: the HJ optimal safe control, matched to the closest
    /// action (braking hardest, straight, where it cannot be computed).
    fn backup_action(&self, p: &Pair, actions: &ActionSet) -> Action {
        let spans = self.settings.spans;
        let Ok(q) = self.value.query(&p.encounter()) else {
            let hardest = actions.accels.iter().copied().fold(f64::INFINITY, f64::min);
            return actions.closest(hardest, 0.0, p.av.v, spans);
        };
        let u = q.optimal_control;
        match u.yaw {
            // The game with speed gives the yaw angle itself.
            Some(yaw) => {
                let widest = actions.yaws.iter().fold(1e-9f64, |m, y| m.max(2.0 * y.abs()));
                let cost = |a: &Action| ((a.accel - u.accel) / spans[0]).powi(2) + ((a.yaw - yaw) / widest).powi(2);
                actions.all().min_by(|a, b| cost(a).total_cmp(&cost(b))).expect("the action set is not empty")
            }
            None => actions.closest(u.accel, u.lateral_velocity, p.av.v, spans),
        }
    }

    /// The smallest `V` from `p` (its own included) while the backup is followed for the
    /// lookahead against the cyclist's best reply at every step.
    fn backup_value(&self, mut p: Pair, here: f64, actions: &ActionSet) -> f64 {
        let mut smallest = here;
        for _ in 0..self.settings.lookahead_steps {
            if smallest <= f64::NEG_INFINITY {
                break;
            }
            let (next, (v, _), _) = self.reply(&p, self.backup_action(&p, actions));
            smallest = smallest.min(v);
            p = next;
        }
        smallest
    }

    /// Whether the backup, followed from the observation itself, keeps `V` above `margin`
    /// over the lookahead against the cyclist's best reply: the filter's certificate for a
    /// start (with no lookahead, `V > margin`).
    pub fn certifies(&self, obs: &RawObservation, margin: f64, actions: &ActionSet) -> bool {
        let here = Pair::of(obs);
        let (v, _) = self.valued(&here);
        self.backup_value(here, v, actions) > margin
    }

    /// Keeps `chosen` when, one step after it against the cyclist's best reply, the backup
    /// keeps `V` above the margin over the lookahead; otherwise takes the backup's action
    /// when it does so and stays on the road, else the action with the largest such value
    /// among those that keep the AV on the road (among all when none on the road keeps
    /// `V > 0`; the policy's among equals, then the first). The scene of one cyclist:
    /// [`SafetyFilter::decide_scene`] is the same rule over several.
    pub fn decide(&self, obs: &RawObservation, chosen: Action, actions: &ActionSet) -> FilterDecision {
        self.decide_scene(std::slice::from_ref(obs), chosen, actions).decision
    }

    /// The filter's decision for a scene (docs/model.md section 5a): `scene` holds one
    /// observation per cyclist, the vehicle's own fields alike in all. An action's value is
    /// the smallest over cyclists of what the backup keeps after it against that cyclist's
    /// best reply (the cyclist giving it is the action's limiting one, the first among
    /// equals), and the rule of [`SafetyFilter::decide`] chooses by it; the backup's action
    /// is that of the critical cyclist (the smallest `V` now). One cyclist gives exactly
    /// [`SafetyFilter::decide`]'s decision.
    ///
    /// # Panics
    /// If `scene` is empty.
    pub fn decide_scene(&self, scene: &[RawObservation], chosen: Action, actions: &ActionSet) -> SceneDecision {
        assert!(!scene.is_empty(), "a scene has at least one cyclist");
        let obs = &scene[0];
        let pairs: Vec<Pair> = scene.iter().map(Pair::of).collect();
        let now: Vec<f64> = pairs.iter().map(|p| self.valued(p).0).collect();
        let critical = critical(&now);
        // An action's value against every cyclist: the limiting cyclist's (next value, its
        // rule, what the backup keeps, the reply), and which cyclist that is.
        let score = |a: Action| {
            let mut limiting: Option<Limiting> = None;
            for (i, p) in pairs.iter().enumerate() {
                let (next, (v, rule), reply) = self.reply(p, a);
                let kept = self.backup_value(next, v, actions);
                if limiting.as_ref().is_none_or(|l| kept < l.3) {
                    limiting = Some((i, v, rule, kept, reply));
                }
            }
            limiting.expect("a scene has a cyclist")
        };
        let (limit, predicted_value, predicted_rule, kept, cyclist) = score(chosen);
        let mut decision = FilterDecision {
            action: chosen,
            replaced: false,
            predicted_value,
            predicted_rule,
            action_value: predicted_value,
            action_rule: predicted_rule,
            backup_value: kept,
            cyclist,
        };
        let margin = self.settings.margin;
        // `best` is the largest value any action keeps (on the road or not).
        let ended = |decision: FilterDecision, limiting: usize, best: f64| SceneDecision {
            conflict: now.iter().all(|&v| v > margin) && best <= margin,
            decision,
            values: now.clone(),
            critical,
            limiting,
        };
        if kept > margin {
            return ended(decision, limit, kept);
        }
        let scored = |a: Action| {
            let (i, v, rule, kept, _) = score(a);
            (a, v, rule, kept, i)
        };
        // With a lookahead, the backup's own action first: when it keeps the margin on the
        // road it is taken without weighing the others (they cost a rollout each).
        let backup = (self.settings.lookahead_steps > 0).then(|| scored(self.backup_action(&pairs[critical], actions)));
        let best_anywhere;
        let best = if let Some(backup) =
            backup.filter(|b| b.0.index != chosen.index && b.3 > margin && self.keeps_on_road(obs, b.0))
        {
            best_anywhere = backup.3;
            backup
        } else {
            // Every other action scored once (the backup's already is), for both passes below.
            let scores: Vec<_> = actions
                .all()
                .filter(|a| a.index != chosen.index)
                .map(|a| match backup {
                    Some(b) if b.0.index == a.index => b,
                    _ => scored(a),
                })
                .collect();
            // The best of `candidates`, the policy's action first so that it wins among equals.
            let best_of = |candidates: &dyn Fn(Action) -> bool| {
                let mut best = (chosen, f64::NEG_INFINITY, None, f64::NEG_INFINITY, limit);
                if candidates(chosen) {
                    best = (chosen, predicted_value, predicted_rule, kept, limit);
                }
                for s in scores.iter().filter(|s| candidates(s.0)) {
                    if s.3 > best.3 {
                        best = *s;
                    }
                }
                best
            };
            let mut best = best_of(&|a| self.keeps_on_road(obs, a));
            let anywhere = best_of(&|_| true);
            best_anywhere = anywhere.3;
            if best.3 <= 0.0 && anywhere.3 > best.3 {
                best = anywhere;
            }
            best
        };
        let limiting;
        (decision.action, decision.action_value, decision.action_rule, decision.backup_value, limiting) = best;
        decision.replaced = decision.action.index != chosen.index;
        ended(decision, limiting, best_anywhere)
    }

    /// `V(s_i)` now for each cyclist of `scene` (`-inf` where it cannot be valued), and the
    /// critical one: the smallest, the first among equals.
    pub fn scene_values(&self, scene: &[RawObservation]) -> (Vec<f64>, usize) {
        let now: Vec<f64> = scene.iter().map(|o| self.valued(&Pair::of(o)).0).collect();
        let c = critical(&now);
        (now, c)
    }

    /// Whether the AV stays on the road one step after `action`: right of the left edge
    /// (`lane_left + overtaking_width` from it) and left of the right lane line.
    pub fn keeps_on_road(&self, obs: &RawObservation, action: Action) -> bool {
        let sideways = obs.speed * action.yaw.sin() * self.settings.dt;
        obs.lane_right + sideways >= 0.0 && obs.lane_left + self.settings.overtaking_width - sideways >= 0.0
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::Config;
    use crate::nav::env::{Ending, Episode, NavSettings, Road, Scenario};
    use crate::reach::DisturbanceField;

    fn settings(nav: &NavSettings, margin: f64) -> FilterSettings {
        FilterSettings::of(nav, margin, 0.0)
    }

    /// The quick profile's nominal value function, solved here, and its navigation settings.
    pub(crate) fn quick_nominal() -> (ValueFunction, NavSettings) {
        let config = Config::quick();
        let problem = crate::app::reach_problem(&config);
        let game = problem.nominal_game();
        let solution = problem.solve(&game, |_| std::ops::ControlFlow::Continue(())).unwrap();
        (problem.solved(&solution, &game), NavSettings::from_config(&config))
    }

    #[test]
    fn the_filter_makes_a_reckless_policy_brake_behind_a_slow_cyclist() {
        let (vf, nav) = quick_nominal();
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
        for lookahead in [0.0, 3.0] {
            reckless_policy_braked(&vf, &nav, &fast, floor, FilterSettings::of(&nav, 0.5, lookahead));
        }
    }

    #[test]
    fn a_scene_takes_the_smallest_over_its_cyclists_and_a_twin_changes_nothing() {
        let (vf, nav) = quick_nominal();
        let floor = nav.actions.all().find(|a| a.accel == 2.0 && a.yaw == 0.0).unwrap();
        let obs = |dx: f64, dv: f64, dy: f64| RawObservation {
            dx,
            dv,
            dy,
            speed: 12.0,
            lane_left: 1.7,
            lane_right: 1.7,
            goal_distance: 60.0,
            yaw: 0.0,
        };
        // Closing on one cyclist ahead, another beside on the left.
        let (ahead, beside) = (obs(6.0, -6.0, 0.3), obs(1.0, -1.0, 1.6));
        let mut compared = 0;
        for lookahead in [0.0, 2.0] {
            let filter = SafetyFilter::new(&vf, FilterSettings::of(&nav, 0.5, lookahead)).unwrap();
            let one = filter.decide(&ahead, floor, &nav.actions);
            // A cyclist counted twice is the same scene.
            let twins = filter.decide_scene(&[ahead, ahead], floor, &nav.actions);
            assert_eq!(twins.decision, one, "lookahead {lookahead}");
            assert_eq!((twins.critical, twins.limiting), (0, 0));
            // Two cyclists: the action taken is valued by the smaller of what the backup
            // keeps against each alone after it (the same single-cyclist rule, per cyclist).
            let scene = filter.decide_scene(&[ahead, beside], floor, &nav.actions);
            let action = scene.decision.action;
            // (A single-cyclist decision reports the chosen action's value only when it keeps
            // that action, so the comparison is made where both alone keep it.)
            let alone = [ahead, beside].map(|o| {
                let pinned = filter.decide(&o, action, &nav.actions);
                (pinned.action.index == action.index).then_some(pinned.backup_value)
            });
            if let [Some(a), Some(b)] = alone {
                assert_eq!(scene.decision.backup_value, a.min(b), "lookahead {lookahead}: {scene:?}");
                assert_eq!(scene.limiting, usize::from(b < a));
                compared += 1;
            }
            let (values, critical) = filter.scene_values(&[ahead, beside]);
            assert_eq!((scene.values.clone(), scene.critical), (values.clone(), critical));
            assert_eq!(critical, usize::from(values[1] < values[0]));
            // A conflict: every value above the margin, and the action taken (the best any
            // action keeps, or the best on the road) keeps no more than the margin.
            if scene.conflict {
                assert!(values.iter().all(|&v| v > 0.5) && scene.decision.backup_value <= 0.5, "{scene:?}");
            }
            if scene.decision.backup_value > 0.5 {
                assert!(!scene.conflict, "an action keeps the margin: {scene:?}");
            }
        }
        assert!(compared > 0, "the scene's value was compared with the single ones");
    }

    /// The filter with `settings` keeps the reckless policy `floor` out of a collision in
    /// `fast` and leaves a harmless observation alone.
    fn reckless_policy_braked(
        vf: &ValueFunction,
        nav: &NavSettings,
        fast: &Scenario,
        floor: Action,
        settings: FilterSettings,
    ) {
        let filter = SafetyFilter::new(vf, settings).unwrap();
        let run = |filtered: bool| {
            let mut ep = Episode::new(fast, nav, vf);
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
        // A harmless observation is left alone: every action keeps the margin.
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
        let d = filter.decide(&far, floor, &nav.actions);
        assert!(!d.replaced && d.action == floor && d.predicted_value > 0.5 && d.backup_value > 0.5, "{d:?}");
        // Without the game's boxes there is no filter.
        let bare = ValueFunction::new(vf.grid().clone(), *vf.model(), vf.values().to_owned(), 1.0, vf.horizon());
        assert!(SafetyFilter::new(&bare, settings).is_err());
    }

    /// Without a lookahead: when the policy's action falls below the margin (one step ahead,
    /// against the cyclist's best reply), the filter takes the action with the best such
    /// value among those that stay on the road, whatever the policy preferred; above it, it
    /// never interferes.
    #[test]
    fn a_replacement_is_the_best_predicted_action_and_a_safe_choice_is_kept() {
        let config = Config::defaults();
        let nav = NavSettings::from_config(&config);
        let grid = crate::reach::grid::Grid::new(vec![
            crate::reach::grid::Axis::new(-20.0, 40.0, 61),
            crate::reach::grid::Axis::new(-10.0, 10.0, 21),
            crate::reach::grid::Axis::new(-4.0, 4.0, 17),
        ]);
        // A headway rule: V grows with the gap and the range rate.
        let vf =
            ValueFunction::paper_for_tests(grid.clone(), grid.map_states(|s| (s[0] + 2.0 * s[1] - 1.0) as f32), 1.0)
                .with_cyclist(DisturbanceField::Uniform(config.dynamics.cyclist_nominal));
        let filter = SafetyFilter::new(&vf, settings(&nav, 0.5)).unwrap();
        let obs = |dx: f64| RawObservation {
            dx,
            dv: -2.0,
            dy: 0.0,
            speed: 12.0,
            lane_left: 1.7,
            lane_right: 1.7,
            goal_distance: 80.0,
            yaw: 0.0,
        };
        // V grows with dv, so the worst cyclist brakes hardest.
        assert_eq!(filter.worst_cyclist(&obs(6.0))[0], config.dynamics.cyclist_nominal.accel.lo);
        for chosen in nav.actions.all() {
            for dx in [3.0, 6.0, 30.0] {
                let o = obs(dx);
                let d = filter.decide(&o, chosen, &nav.actions);
                // Against the cyclist's best reply to each action: the box's worst corner.
                let b = config.dynamics.cyclist_nominal;
                let corners = [
                    [b.accel.lo, b.lateral_velocity.lo],
                    [b.accel.lo, b.lateral_velocity.hi],
                    [b.accel.hi, b.lateral_velocity.lo],
                    [b.accel.hi, b.lateral_velocity.hi],
                ];
                let value_of = |a: Action| {
                    corners
                        .iter()
                        .map(|&c| vf.at(&filter.predict(&o, a, c)).unwrap().value)
                        .fold(f64::INFINITY, f64::min)
                };
                if value_of(chosen) > 0.5 {
                    assert_eq!((d.action, d.replaced), (chosen, false), "least restrictive at dx {dx}");
                } else {
                    let best = nav.actions.all().map(value_of).fold(f64::NEG_INFINITY, f64::max);
                    assert_eq!(d.action_value, best, "dx {dx}, {chosen:?}");
                    assert_eq!(value_of(d.action), best);
                    // Braking hardest raises dv most: the best action brakes hardest.
                    assert_eq!(d.action.accel, -4.0, "dx {dx}, {chosen:?}: {d:?}");
                }
                assert_eq!(d.predicted_value, value_of(chosen));
                // On the road's right edge, no replacement steers off it while an action on
                // the road keeps V > 0.
                let edge = RawObservation { lane_right: 0.0, ..o };
                let d = filter.decide(&edge, chosen, &nav.actions);
                let on_road = nav
                    .actions
                    .all()
                    .filter(|&a| filter.keeps_on_road(&edge, a))
                    .map(value_of)
                    .fold(f64::NEG_INFINITY, f64::max);
                if d.replaced && on_road > 0.0 {
                    assert!(d.action.yaw >= 0.0 && filter.keeps_on_road(&edge, d.action), "{d:?}");
                    assert_eq!(d.action_value, on_road);
                }
            }
        }
    }

    #[test]
    fn prediction_is_the_simulators_step_against_a_driven_cyclist() {
        let config = Config::defaults();
        let nav = NavSettings::from_config(&config);
        let grid = crate::reach::grid::Grid::new(vec![
            crate::reach::grid::Axis::new(-20.0, 40.0, 7),
            crate::reach::grid::Axis::new(-10.0, 10.0, 5),
            crate::reach::grid::Axis::new(-4.0, 4.0, 5),
        ]);
        let vf = ValueFunction::paper_for_tests(grid.clone(), grid.map_states(|s| s[0] as f32), 1.0)
            .with_cyclist(DisturbanceField::Uniform(config.dynamics.cyclist_startled));
        let times: Vec<f64> = (0..=30).map(|i| i as f64 * 0.1).collect();
        let cyclist = times.iter().map(|&t| [12.0 + 4.0 * t, 0.5, 4.0]).collect();
        let human = times.iter().map(|&t| AvState { x: 9.0 * t, y: 0.0, v: 9.0, yaw: 0.0 }).collect();
        let road = Road { left_line: 1.75, right_line: -1.75, left_limit: 5.0 };
        let scenario = Scenario::from_tracks(times, cyclist, human, road, 20.0);
        let filter = SafetyFilter::new(&vf, settings(&nav, 0.5)).unwrap();
        let left = nav.actions.all().find(|a| a.accel == 0.0 && a.yaw > 0.09).unwrap();
        let start = AvState { x: 0.0, y: 0.0, v: 9.0, yaw: 0.0 };
        let rider = CyclistState { x: 12.0, y: 0.5, v: 4.0 };
        // From a straight start and from a yawed one (after a step steering left), against
        // each corner of the startled box and a cyclist holding its speed and line.
        for first in [None, Some(left)] {
            for d in [[-5.0, -1.2], [1.5, 1.2], [-5.0, 1.2], [0.0, 0.0]] {
                for action in nav.actions.all() {
                    let mut ep = Episode::against(&scenario, &nav, &vf, start, rider);
                    if let Some(a) = first {
                        ep.step_against(a, [-1.0, 0.3]);
                    }
                    let predicted = filter.predict(&ep.raw_observation(), action, d).state();
                    let actual = ep.step_against(action, d).relative;
                    for k in 0..3 {
                        assert!(
                            (predicted[k] - actual[k]).abs() < 1e-9,
                            "{first:?} {d:?} {action:?}: {predicted:?} vs {actual:?}"
                        );
                    }
                }
            }
        }
        // A replayed cyclist at constant speed on a straight line is the same as one that
        // holds no disturbance.
        for action in nav.actions.all() {
            let mut ep = Episode::new(&scenario, &nav, &vf);
            let predicted = filter.predict(&ep.raw_observation(), action, [0.0, 0.0]).state();
            let actual = ep.step(action).relative;
            assert!((0..3).all(|k| (predicted[k] - actual[k]).abs() < 1e-9), "{action:?}");
        }
    }
}
