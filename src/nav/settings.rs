//! Navigation's, the reward's, the filter's and deep Q-learning's settings (the
//! configuration's `[navigation]` and `[dqn]` sections; docs/model.md sections 4 and 5).

use serde::{Deserialize, Serialize};

use crate::settings::{Range, SettingError, choice, count, counts, non_negative, number, positive};

/// Navigation episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavigationConfig {
    /// Simulation step [s].
    pub dt: f64,
    /// Time limit as a multiple of the human driver's duration.
    pub time_limit_factor: f64,
    /// Time added to the time limit [s].
    pub time_limit_extra: f64,
    /// Number of discrete accelerations (over `dynamics.vehicle.accel`).
    pub accel_levels: usize,
    /// Number of discrete yaw angles (over `[-max_yaw, max_yaw]`, `dynamics.vehicle.max_yaw`).
    pub yaw_levels: usize,
    /// Road left of the left lane line usable for overtaking [m].
    pub overtaking_width: f64,
    /// Lane width when no lane line is usable [m].
    pub default_lane_width: f64,
    /// Reward weights.
    pub reward: RewardConfig,
    /// The HJ safety filter.
    pub filter: FilterConfig,
}

/// The reward of one step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Every step.
    pub time: f64,
    /// Per metre of distance to the goal gained.
    pub progress: f64,
    /// On reaching the goal.
    pub goal: f64,
    /// On a collision.
    pub collision: f64,
    /// On leaving the road.
    pub off_road: f64,
    /// `w_s`.
    pub safety_weight: f64,
    /// `c` [m].
    pub safety_clip: f64,
}

/// The HJ safety filter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterConfig {
    /// The policy's action stands while the backup keeps `V` above this after it [m].
    pub margin: f64,
    /// How long the backup (the HJ optimal control, against the cyclist's best reply) is
    /// followed after an action [s]; 0: the value one step ahead alone.
    pub lookahead: f64,
}

/// The TD loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TdLoss {
    /// Mean squared error (the paper's).
    Mse,
    /// Huber (smooth L1, delta 1).
    Huber,
}

/// Deep Q-learning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DqnConfig {
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Discount per step.
    pub gamma: f64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Replay buffer capacity [transitions].
    pub replay_capacity: usize,
    /// Environment steps before the first update.
    pub learning_starts: usize,
    /// Environment steps per gradient update.
    pub train_every: usize,
    /// Gradient updates between target-network copies (with `target_tau = 0`).
    pub target_update: usize,
    /// Target-network averaging: after every update `target += tau (online - target)`;
    /// 0 copies the online network every `target_update` updates instead.
    pub target_tau: f64,
    /// Steps of the return before bootstrapping (`n`-step targets; 1 is plain DQN).
    pub n_step: usize,
    /// Exploration at the start.
    pub epsilon_start: f64,
    /// Exploration after the decay.
    pub epsilon_end: f64,
    /// Environment steps of the linear decay.
    pub epsilon_decay_steps: usize,
    /// TD loss.
    pub loss: TdLoss,
    /// Double DQN targets.
    pub double: bool,
    /// Budget of environment steps.
    pub max_steps: usize,
    /// Environment steps between validation evaluations.
    pub eval_every: usize,
    /// Validation events per evaluation.
    pub validation_events: usize,
    /// Evaluations without improvement that make a plateau.
    pub patience: usize,
    /// Improvement of the mean validation return that counts.
    pub plateau_tolerance: f64,
    /// Seed of weights, exploration, replay sampling and event order (of the first run).
    pub seed: u64,
    /// Training runs per policy, from seeds `seed, seed + 1, ...`.
    pub seeds: usize,
}

impl NavigationConfig {
    /// Checks every value against its allowed range; errors name the key within `[navigation]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let n = self;
        positive("dt", n.dt)?;
        positive("time_limit_factor", n.time_limit_factor)?;
        non_negative("time_limit_extra", n.time_limit_extra)?;
        for (key, levels) in [("accel_levels", n.accel_levels), ("yaw_levels", n.yaw_levels)] {
            count(key, levels, Range::closed(1.0, 21.0))?;
        }
        non_negative("overtaking_width", n.overtaking_width)?;
        positive("default_lane_width", n.default_lane_width)?;
        let rw = &n.reward;
        for (key, v) in [
            ("reward.time", rw.time),
            ("reward.progress", rw.progress),
            ("reward.goal", rw.goal),
            ("reward.collision", rw.collision),
            ("reward.off_road", rw.off_road),
        ] {
            number(key, v, Range::finite())?;
        }
        non_negative("reward.safety_weight", rw.safety_weight)?;
        positive("reward.safety_clip", rw.safety_clip)?;
        non_negative("filter.margin", n.filter.margin)?;
        number("filter.lookahead", n.filter.lookahead, Range::closed(0.0, 30.0).unit("s"))?;
        Ok(())
    }
}

impl DqnConfig {
    /// Checks every value against its allowed range; errors name the key within `[dqn]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let q = self;
        number("learning_rate", q.learning_rate, Range::open(0.0, 1.0))?;
        counts("hidden", &q.hidden, 1, Range::closed(1.0, 4096.0), "widths")?;
        number("gamma", q.gamma, Range::open(0.0, 1.0))?;
        count("batch_size", q.batch_size, Range::closed(1.0, 65_536.0))?;
        choice("loss", &q.loss);
        if q.replay_capacity < q.batch_size || q.replay_capacity > 100_000_000 {
            return Err(SettingError::new(
                "replay_capacity",
                q.replay_capacity,
                "must be in [dqn.batch_size, 100000000]",
            ));
        }
        for (key, v) in [
            ("train_every", q.train_every),
            ("target_update", q.target_update),
            ("eval_every", q.eval_every),
            ("validation_events", q.validation_events),
            ("patience", q.patience),
            ("max_steps", q.max_steps),
        ] {
            count(key, v, Range::at_least(1.0))?;
        }
        number("target_tau", q.target_tau, Range::closed(0.0, 1.0))?;
        count("n_step", q.n_step, Range::closed(1.0, 64.0))?;
        count("seeds", q.seeds, Range::closed(1.0, 64.0))?;
        for (key, v) in [("epsilon_start", q.epsilon_start), ("epsilon_end", q.epsilon_end)] {
            number(key, v, Range::closed(0.0, 1.0))?;
        }
        non_negative("plateau_tolerance", q.plateau_tolerance)?;
        Ok(())
    }
}
