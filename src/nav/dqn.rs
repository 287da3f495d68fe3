//! Deep Q-learning (docs/model.md section 4): experience replay, a target network copied every
//! `target_update` updates (or averaged after every update), Adam, MSE (or Huber) loss on
//! `R + gamma * max_u' Q_target(s', u')` (or the Double DQN target, or `n`-step returns),
//! linear epsilon decay, all seeded.
//!
//! "Until convergence" is defined as: training stops at a plateau of the greedy return on
//! the validation split (`patience` evaluations in a row without an improvement of more than
//! `plateau_tolerance` over the best so far) or at the step budget, whichever comes first.
//! The network kept is the best evaluated one, and why training stopped is recorded.

use std::ops::ControlFlow;
use std::time::Instant;

use ndarray::{Array2, ArrayView2};
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::env::{Ending, Episode, NavSettings, OBSERVATION, Scenario};
use super::policy::greedy;
use super::rollout::run_greedy;
use super::settings::{DqnConfig, TdLoss};
use crate::nn::{Adam, Gradients, Mlp, Workspace};
use crate::reach::ValueFunction;

/// A ring buffer of transitions `(s, a, R, s', discount)`: the target is
/// `R + discount * max Q_target(s', .)`, with `discount = gamma^n` for an `n`-step return
/// and 0 after a terminal state.
struct Replay {
    capacity: usize,
    obs: Vec<f32>,
    next: Vec<f32>,
    action: Vec<u32>,
    reward: Vec<f32>,
    discount: Vec<f32>,
    len: usize,
    pos: usize,
}

impl Replay {
    fn new(capacity: usize) -> Self {
        Self {
            capacity,
            obs: vec![0.0; capacity * OBSERVATION],
            next: vec![0.0; capacity * OBSERVATION],
            action: vec![0; capacity],
            reward: vec![0.0; capacity],
            discount: vec![0.0; capacity],
            len: 0,
            pos: 0,
        }
    }

    fn push(&mut self, obs: &[f32; OBSERVATION], action: usize, reward: f64, next: &[f32; OBSERVATION], discount: f64) {
        let p = self.pos;
        self.obs[p * OBSERVATION..(p + 1) * OBSERVATION].copy_from_slice(obs);
        self.next[p * OBSERVATION..(p + 1) * OBSERVATION].copy_from_slice(next);
        self.action[p] = action as u32;
        self.reward[p] = reward as f32;
        self.discount[p] = discount as f32;
        self.pos = (p + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }
}

/// The last `n` steps of the running episode, turned into `n`-step transitions.
struct NStep {
    n: usize,
    gamma: f64,
    steps: std::collections::VecDeque<([f32; OBSERVATION], usize, f64)>,
}

impl NStep {
    fn new(n: usize, gamma: f64) -> Self {
        Self { n: n.max(1), gamma, steps: std::collections::VecDeque::with_capacity(n.max(1)) }
    }

    /// The transition of the oldest pending step, its return running to `next`.
    fn emit(&mut self, replay: &mut Replay, next: &[f32; OBSERVATION], terminal: bool) {
        let Some(&(obs, action, _)) = self.steps.front() else { return };
        let mut ret = 0.0;
        for (k, &(_, _, r)) in self.steps.iter().enumerate() {
            ret += self.gamma.powi(k as i32) * r;
        }
        let discount = if terminal { 0.0 } else { self.gamma.powi(self.steps.len() as i32) };
        replay.push(&obs, action, ret, next, discount);
        self.steps.pop_front();
    }

    /// Records a step; `ended` is `Some(terminal)` when the episode ended with it (a
    /// terminal state, or a truncation at the time limit that still bootstraps).
    fn push(
        &mut self,
        replay: &mut Replay,
        step: ([f32; OBSERVATION], usize, f64),
        next: &[f32; OBSERVATION],
        ended: Option<bool>,
    ) {
        self.steps.push_back(step);
        match ended {
            Some(terminal) => {
                while !self.steps.is_empty() {
                    self.emit(replay, next, terminal);
                }
            }
            None if self.steps.len() == self.n => self.emit(replay, next, false),
            None => {}
        }
    }
}

/// One point of the training curves (at a validation evaluation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Environment steps so far.
    pub step: usize,
    /// Training episodes finished so far.
    pub episodes: usize,
    /// Mean return of the training episodes finished since the last point.
    pub train_return: f64,
    /// Mean TD loss of the updates since the last point.
    pub loss: f64,
    /// Exploration rate.
    pub epsilon: f64,
    /// Mean greedy return on the validation events.
    pub validation_return: f64,
    /// Fraction of validation episodes ending in a collision.
    pub collision_rate: f64,
    /// Fraction of validation episodes reaching the goal.
    pub goal_rate: f64,
    /// Fraction of validation episodes leaving the road.
    pub off_road_rate: f64,
}

/// Why training stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopReason {
    /// The validation return reached a plateau.
    Plateau,
    /// The step budget was spent.
    Budget,
}

/// What training measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingSummary {
    /// Why it stopped.
    pub stop_reason: StopReason,
    /// Environment steps taken.
    pub env_steps: usize,
    /// Gradient updates.
    pub updates: usize,
    /// Training episodes.
    pub episodes: usize,
    /// The step of the kept (best) network.
    pub best_step: usize,
    /// Its mean validation return.
    pub best_validation_return: f64,
    /// Wall time [s].
    pub wall_time_s: f64,
    /// Environment steps per second, updates included.
    pub env_steps_per_s: f64,
}

/// A trained Q-network.
pub struct TrainedQ {
    /// The kept network.
    pub net: Mlp,
    /// The curves.
    pub curve: Vec<CurvePoint>,
    /// The summary.
    pub summary: TrainingSummary,
}

/// Training progress, for bars.
#[derive(Clone, Copy, Debug)]
pub struct TrainProgress {
    /// Environment steps so far.
    pub step: usize,
    /// The budget.
    pub max_steps: usize,
    /// The latest validation return.
    pub validation_return: Option<f64>,
}

/// The data and settings of one training run.
pub struct TrainingInput<'a> {
    /// Training scenarios (episodes are drawn from them).
    pub train: &'a [Scenario],
    /// Validation scenarios (the plateau criterion and the kept network).
    pub validation: &'a [Scenario],
    /// The value function of the reward's safety term.
    pub value: &'a ValueFunction,
    /// Navigation settings.
    pub nav: &'a NavSettings,
    /// DQN settings.
    pub dqn: &'a DqnConfig,
}

fn epsilon_at(dqn: &DqnConfig, step: usize) -> f64 {
    let f = (step as f64 / dqn.epsilon_decay_steps.max(1) as f64).min(1.0);
    dqn.epsilon_start + f * (dqn.epsilon_end - dqn.epsilon_start)
}

/// Mean greedy return and ending rates on `scenarios`.
fn validate(q: &Mlp, scenarios: &[&Scenario], nav: &NavSettings, value: &ValueFunction) -> anyhow::Result<[f64; 4]> {
    let results = run_greedy(q, scenarios, nav, value, None, false, |_| {})?;
    let n = results.len().max(1) as f64;
    let rate = |e: Ending| results.iter().filter(|r| r.ending == e).count() as f64 / n;
    let mean = results.iter().map(|r| r.total_reward).sum::<f64>() / n;
    Ok([mean, rate(Ending::Collision), rate(Ending::Goal), rate(Ending::OffRoad)])
}

/// The online and target networks with their optimiser and the buffers of one update.
struct Learner {
    online: Mlp,
    target: Mlp,
    opt: Adam,
    grads: Gradients,
    obs: Array2<f32>,
    next: Array2<f32>,
    grad_out: Array2<f32>,
    ws_obs: Workspace,
    ws_next: Workspace,
    ws_next_online: Workspace,
    ws_act: Workspace,
}

impl Learner {
    fn new(widths: &[usize], dqn: &DqnConfig) -> Self {
        let online = Mlp::new(widths, dqn.seed);
        let (b, actions) = (dqn.batch_size, online.outputs());
        Self {
            target: online.clone(),
            opt: Adam::new(&online, dqn.learning_rate),
            grads: Gradients::zeros_like(&online),
            obs: Array2::zeros((b, OBSERVATION)),
            next: Array2::zeros((b, OBSERVATION)),
            grad_out: Array2::zeros((b, actions)),
            ws_obs: Workspace::default(),
            ws_next: Workspace::default(),
            ws_next_online: Workspace::default(),
            ws_act: Workspace::default(),
            online,
        }
    }

    /// The greedy action of the online network for one normalised observation.
    fn act(&mut self, obs: &[f32; OBSERVATION]) -> usize {
        let x = ArrayView2::from_shape((1, OBSERVATION), obs).expect("one observation");
        let q = self.online.forward_with(x, &mut self.ws_act);
        greedy(q.as_slice().expect("contiguous"))
    }

    /// One gradient update (the `updates`-th), then the target network follows: averaged
    /// toward the online one, or copied every `dqn.target_update` updates. Returns the loss.
    fn update_and_follow(&mut self, replay: &Replay, dqn: &DqnConfig, rng: &mut ChaCha8Rng, updates: usize) -> f32 {
        let loss = self.update(replay, dqn, rng);
        if dqn.target_tau > 0.0 {
            self.target.blend_from(&self.online, dqn.target_tau as f32);
        } else if updates.is_multiple_of(dqn.target_update) {
            self.target.copy_from(&self.online);
        }
        loss
    }

    /// One gradient step on a sampled minibatch; returns the loss.
    fn update(&mut self, replay: &Replay, dqn: &DqnConfig, rng: &mut ChaCha8Rng) -> f32 {
        let b = dqn.batch_size;
        let idx: Vec<usize> = (0..b).map(|_| rng.random_range(0..replay.len)).collect();
        for (row, &i) in idx.iter().enumerate() {
            let span = i * OBSERVATION..(i + 1) * OBSERVATION;
            self.obs.row_mut(row).as_slice_mut().expect("contiguous").copy_from_slice(&replay.obs[span.clone()]);
            self.next.row_mut(row).as_slice_mut().expect("contiguous").copy_from_slice(&replay.next[span]);
        }
        let next_q = self.target.forward_with(self.next.view(), &mut self.ws_next);
        let next_value: Vec<f32> = if dqn.double {
            let online_next = self.online.forward_with(self.next.view(), &mut self.ws_next_online);
            online_next
                .rows()
                .into_iter()
                .zip(next_q.rows())
                .map(|(o, t)| t[greedy(o.as_slice().expect("contiguous"))])
                .collect()
        } else {
            next_q.rows().into_iter().map(|r| r.iter().copied().fold(f32::NEG_INFINITY, f32::max)).collect()
        };
        let q = self.online.forward_with(self.obs.view(), &mut self.ws_obs);
        self.grad_out.fill(0.0);
        let mut loss = 0.0f32;
        let scale = 1.0 / b as f32;
        for (row, (&i, &nv)) in idx.iter().zip(&next_value).enumerate() {
            let target = replay.reward[i] + replay.discount[i] * nv;
            let a = replay.action[i] as usize;
            let e = q[[row, a]] - target;
            let (l, dl) = match dqn.loss {
                TdLoss::Mse => (e * e, 2.0 * e),
                // 0.5 min(|e|, 1)^2 + (|e| - min(|e|, 1)).
                TdLoss::Huber if e.abs() <= 1.0 => (0.5 * e * e, e),
                TdLoss::Huber => (e.abs() - 0.5, e.signum()),
            };
            loss += l * scale;
            self.grad_out[[row, a]] = dl * scale;
        }
        self.online.backward(&mut self.ws_obs, self.grad_out.view(), &mut self.grads);
        self.opt.step(&mut self.online, &self.grads);
        loss
    }
}

/// When training stops, and which network it keeps: the plateau rule measures against the
/// last significant improvement (`reference`); the kept network is simply the best evaluated
/// one.
#[derive(Default)]
struct Stopping {
    best: Option<(f64, usize, Mlp)>,
    reference: Option<f64>,
    since_improvement: usize,
}

impl Stopping {
    /// Takes the validation return `val` of `net` at `steps`; whether training has reached a
    /// plateau.
    fn observe(&mut self, val: f64, steps: usize, net: &Mlp, dqn: &DqnConfig) -> bool {
        if self.best.as_ref().is_none_or(|(b, _, _)| val > *b) {
            self.best = Some((val, steps, net.clone()));
        }
        if self.reference.is_none_or(|r| val > r + dqn.plateau_tolerance) {
            self.reference = Some(val);
            self.since_improvement = 0;
            false
        } else {
            self.since_improvement += 1;
            // Exploration must have decayed before a plateau counts.
            self.since_improvement >= dqn.patience && steps >= dqn.epsilon_decay_steps
        }
    }
}

/// Trains a Q-network. `progress` is called every 1000 steps and at every evaluation;
/// returning `Break` cancels training.
///
/// Training runs on the calling thread (the networks are too small for threaded matrix
/// products to pay); several runs train at once on several threads instead.
pub fn train(
    input: &TrainingInput<'_>,
    mut progress: impl FnMut(TrainProgress) -> ControlFlow<()>,
) -> anyhow::Result<TrainedQ> {
    let started = Instant::now();
    let (nav, dqn) = (input.nav, input.dqn);
    anyhow::ensure!(!input.train.is_empty(), "no training scenarios");
    anyhow::ensure!(!input.validation.is_empty(), "no validation scenarios");
    let mut widths = vec![OBSERVATION];
    widths.extend_from_slice(&dqn.hidden);
    widths.push(nav.actions.len());
    let mut learner = Learner::new(&widths, dqn);
    let mut rng = ChaCha8Rng::seed_from_u64(dqn.seed ^ 0x5151_d0d0_a5a5_7e7e);
    let mut replay = Replay::new(dqn.replay_capacity);
    let mut pending = NStep::new(dqn.n_step, dqn.gamma);
    let validation: Vec<&Scenario> = input.validation.iter().take(dqn.validation_events).collect();

    let mut curve = Vec::new();
    let mut stopping = Stopping::default();
    let (mut updates, mut episodes) = (0usize, 0usize);
    let (mut loss_sum, mut loss_n, mut ret_sum, mut ret_n) = (0.0f64, 0usize, 0.0f64, 0usize);
    let mut stop = StopReason::Budget;
    let mut episode = Episode::new(input.train.choose(&mut rng).expect("not empty"), nav, input.value);
    let mut episode_return = 0.0;
    let mut steps = 0;
    while steps < dqn.max_steps {
        steps += 1;
        let eps = epsilon_at(dqn, steps);
        let obs = episode.raw_observation().normalised();
        let action = if rng.random::<f64>() < eps { rng.random_range(0..nav.actions.len()) } else { learner.act(&obs) };
        let record = episode.step(nav.actions.get(action));
        let reward = record.reward.total();
        episode_return += reward;
        let next = episode.raw_observation().normalised();
        pending.push(&mut replay, (obs, action, reward), &next, episode.ending().map(Ending::is_terminal));
        if episode.ending().is_some() {
            episodes += 1;
            ret_sum += episode_return;
            ret_n += 1;
            episode_return = 0.0;
            episode = Episode::new(input.train.choose(&mut rng).expect("not empty"), nav, input.value);
        }
        if steps >= dqn.learning_starts && replay.len >= dqn.batch_size && steps % dqn.train_every == 0 {
            updates += 1;
            loss_sum += f64::from(learner.update_and_follow(&replay, dqn, &mut rng, updates));
            loss_n += 1;
        }
        let evaluate = steps % dqn.eval_every == 0 || steps == dqn.max_steps;
        if evaluate {
            let [val, collision_rate, goal_rate, off_road_rate] =
                validate(&learner.online, &validation, nav, input.value)?;
            curve.push(CurvePoint {
                step: steps,
                episodes,
                train_return: if ret_n > 0 { ret_sum / ret_n as f64 } else { f64::NAN },
                loss: if loss_n > 0 { loss_sum / loss_n as f64 } else { f64::NAN },
                epsilon: eps,
                validation_return: val,
                collision_rate,
                goal_rate,
                off_road_rate,
            });
            (loss_sum, loss_n, ret_sum, ret_n) = (0.0, 0, 0.0, 0);
            if stopping.observe(val, steps, &learner.online, dqn) {
                stop = StopReason::Plateau;
            }
        }
        if (steps % 1000 == 0 || evaluate)
            && progress(TrainProgress {
                step: steps,
                max_steps: dqn.max_steps,
                validation_return: curve.last().map(|c| c.validation_return),
            })
            .is_break()
        {
            anyhow::bail!("training was cancelled at step {steps}");
        }
        if stop == StopReason::Plateau {
            break;
        }
    }
    let (best_val, best_step, net) =
        stopping.best.ok_or_else(|| anyhow::anyhow!("training ended before any evaluation"))?;
    let wall = started.elapsed().as_secs_f64();
    Ok(TrainedQ {
        net,
        curve,
        summary: TrainingSummary {
            stop_reason: stop,
            env_steps: steps,
            updates,
            episodes,
            best_step,
            best_validation_return: best_val,
            wall_time_s: wall,
            env_steps_per_s: steps as f64 / wall.max(1e-9),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::nav::env::{AvState, Road};
    use crate::reach::grid::{Axis, Grid};

    /// Episodes where the cyclist is 30 m ahead riding away faster than the AV can reach:
    /// the best policy drives to the goal at full acceleration, straight.
    fn scenarios(n: usize, seed: u64) -> Vec<Scenario> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let v = rng.random_range(6.0..10.0);
                let times: Vec<f64> = (0..=30).map(|i| i as f64 * 0.1).collect();
                let cyclist = times.iter().map(|&t| [40.0 + 30.0 * t, 0.0, 30.0]).collect();
                let human = times.iter().map(|&t| AvState { x: v * t, y: 0.0, v, yaw: 0.0 }).collect();
                let road = Road { left_line: 1.75, right_line: -1.75, left_limit: 5.25 };
                Scenario::from_tracks(times, cyclist, human, road, 16.0)
            })
            .collect()
    }

    fn settings() -> (NavSettings, DqnConfig, ValueFunction) {
        let mut config = Config::quick();
        config.dqn.max_steps = 3000;
        config.dqn.eval_every = 1000;
        config.dqn.patience = 100;
        config.dqn.learning_starts = 200;
        config.dqn.epsilon_decay_steps = 1500;
        let grid = Grid::new(vec![Axis::new(-20.0, 40.0, 13), Axis::new(-10.0, 10.0, 5), Axis::new(-4.0, 4.0, 5)]);
        let vf =
            ValueFunction::paper_for_tests(grid.clone(), grid.map_states(|s| (s[0].hypot(s[2]) - 1.0) as f32), 1.0);
        (NavSettings::from_config(&config), config.dqn, vf)
    }

    #[test]
    fn training_is_reproducible_and_learns_to_reach_the_goal() {
        let (nav, dqn, vf) = settings();
        let train_set = scenarios(20, 1);
        let val_set = scenarios(8, 2);
        let input = TrainingInput { train: &train_set, validation: &val_set, value: &vf, nav: &nav, dqn: &dqn };
        let a = train(&input, |_| ControlFlow::Continue(())).unwrap();
        let b = train(&input, |_| ControlFlow::Continue(())).unwrap();
        assert_eq!(a.curve, b.curve, "same seed, same curves");
        // The kept network is the best evaluated one, and it has learned to drive to the goal
        // 24-30 m away (the early, exploring network weaves off the 7 m road half the time).
        let refs: Vec<&Scenario> = val_set.iter().collect();
        let [ret, collisions, goals, _] = validate(&a.net, &refs, &nav, &vf).unwrap();
        assert_eq!(a.summary.stop_reason, StopReason::Budget);
        assert!((ret - a.summary.best_validation_return).abs() < 1e-9);
        assert!(a.curve.iter().all(|c| c.validation_return <= ret));
        assert_eq!((goals, collisions), (1.0, 0.0), "{:?}", a.curve);
        // The untrained network (the same seed's initial weights) does far worse.
        let mut widths = vec![OBSERVATION];
        widths.extend_from_slice(&dqn.hidden);
        widths.push(nav.actions.len());
        let [untrained, ..] = validate(&Mlp::new(&widths, dqn.seed), &refs, &nav, &vf).unwrap();
        assert!(ret > untrained + 10.0, "{ret} vs untrained {untrained}");
        assert!(a.curve.iter().all(|c| c.loss.is_finite()));
    }

    #[test]
    fn double_dqn_with_huber_loss_learns_too() {
        let (nav, mut dqn, vf) = settings();
        dqn.double = true;
        dqn.loss = TdLoss::Huber;
        let train_set = scenarios(20, 1);
        let val_set = scenarios(8, 2);
        let input = TrainingInput { train: &train_set, validation: &val_set, value: &vf, nav: &nav, dqn: &dqn };
        let t = train(&input, |_| ControlFlow::Continue(())).unwrap();
        let refs: Vec<&Scenario> = val_set.iter().collect();
        let [_, collisions, goals, _] = validate(&t.net, &refs, &nav, &vf).unwrap();
        assert_eq!((goals, collisions), (1.0, 0.0), "{:?}", t.curve);
        // The Huber losses are finite and positive.
        assert!(t.curve.iter().all(|c| c.loss.is_finite() && c.loss > 0.0));
        // Cancelling stops training with an error that says so.
        let err = train(&input, |p| if p.step >= 1000 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) })
            .err()
            .unwrap();
        assert!(err.to_string().contains("cancelled at step 1000"), "{err}");
    }

    #[test]
    fn n_step_returns_discount_and_end_where_the_episode_ends() {
        let g = 0.5;
        let obs = |i: usize| [i as f32; OBSERVATION];
        for (terminal, tail_discount) in [(true, [0.0, 0.0, 0.0]), (false, [g * g * g, g * g, g])] {
            let mut replay = Replay::new(16);
            let mut pending = NStep::new(3, g);
            // Rewards 1, 2, 3, 4 on steps from states 0..4; the episode ends after the fourth.
            for i in 0..4 {
                let ended = (i == 3).then_some(terminal);
                pending.push(&mut replay, (obs(i), i, (i + 1) as f64), &obs(i + 1), ended);
            }
            assert_eq!(replay.len, 4);
            let want_returns = [1.0 + 2.0 * g + 3.0 * g * g, 2.0 + 3.0 * g + 4.0 * g * g, 3.0 + 4.0 * g, 4.0];
            let want_discounts = [g * g * g, tail_discount[0], tail_discount[1], tail_discount[2]];
            let want_next = [3.0, 4.0, 4.0, 4.0];
            for k in 0..4 {
                assert!((f64::from(replay.reward[k]) - want_returns[k]).abs() < 1e-6, "{k}");
                assert!((f64::from(replay.discount[k]) - want_discounts[k]).abs() < 1e-6, "{k}");
                assert_eq!((replay.obs[k * OBSERVATION], replay.next[k * OBSERVATION]), (k as f32, want_next[k]));
                assert_eq!(replay.action[k], k as u32);
            }
        }
        // One step is plain DQN: R = r, discount gamma.
        let mut replay = Replay::new(4);
        NStep::new(1, 0.9).push(&mut replay, (obs(0), 2, 1.5), &obs(1), None);
        assert_eq!((replay.len, replay.reward[0], replay.discount[0]), (1, 1.5, 0.9));
    }

    #[test]
    fn epsilon_decays_linearly_to_its_floor() {
        let (_, dqn, _) = settings();
        assert_eq!(epsilon_at(&dqn, 0), dqn.epsilon_start);
        assert!(
            (epsilon_at(&dqn, dqn.epsilon_decay_steps / 2) - 0.5 * (dqn.epsilon_start + dqn.epsilon_end)).abs() < 1e-3
        );
        assert!((epsilon_at(&dqn, 10 * dqn.epsilon_decay_steps) - dqn.epsilon_end).abs() < 1e-12);
    }
}
