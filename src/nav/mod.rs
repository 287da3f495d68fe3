//! Navigation (docs/model.md section 4): episodes that replay a recorded cyclist event, the
//! discrete action set, deep Q-learning with the safety value in the reward, and the
//! least-restrictive HJ safety filter.
//!
//! The AV follows kinematic unicycle motion in the road frame (x along the road, y left of
//! the lane centre): each action sets its acceleration and its yaw angle (heading to the
//! road) for one step of `dt`,
//!
//! ```text
//! x' = x + v cos(yaw) dt,   y' = y + v sin(yaw) dt,   v' = clamp(v + a dt, 0, v_max)
//! ```
//!
//! and the cyclist replays its track (linear in time between samples, at its last speed
//! after the last one). The relative state of the value functions is
//! `(x_c - x, v_c - v cos(yaw), y_c - y)`.

pub mod actions;
pub mod dqn;
pub mod env;
pub mod filter;
pub mod invariance;
pub mod policy;
pub mod rollout;
pub mod scene_check;
pub mod settings;

pub use actions::{Action, ActionSet};
pub use env::{
    AvState, CyclistState, Ending, Episode, NavSettings, OBSERVATION, RawObservation, RewardTerms, Scenario,
};
pub use filter::{FilterSettings, SafetyFilter};
pub use policy::{PolicyId, PolicyName, QFunction, training_seeds};
pub use settings::{DqnConfig, FilterConfig, NavigationConfig, RewardConfig, TdLoss};
