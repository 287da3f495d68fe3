//! What a value query answers, as the API's JSON and the command line's `cyclesafe value`
//! give it: the value at a horizon, the time to unsafe, the gradient over the game's axes and
//! the HJ optimal safe control (docs/model.md section 2).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::reach::{Model, TimeToUnsafe, TimedQuery, ValueRule};

/// `D_s V` over the game's axes: `(dx, vc, dy, v)` in the game with speed, `(dx, dv, dy)` in
/// the paper's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Gradient {
    /// dV/d(dx).
    pub dx: f64,
    /// dV/d(dv) [s] (the paper's game).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dv: Option<f64>,
    /// dV/d(v_c) [s], the cyclist's speed (the game with speed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vc: Option<f64>,
    /// dV/d(dy).
    pub dy: f64,
    /// dV/d(v) [s], the vehicle's speed (the game with speed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v: Option<f64>,
}

/// A control of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Control {
    /// Longitudinal acceleration [m/s^2].
    pub accel: f64,
    /// Lateral velocity [m/s], left > 0 (in the game with speed `v sin(yaw)`).
    pub lateral_velocity: f64,
    /// Heading to the road [rad] (the game with speed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw: Option<f64>,
}

/// The answer for one state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"inside": true, "rule": "interpolated", "horizon": 12.5, "value": 6.99, "unsafe": false, "time_to_unsafe": null, "gradient": {"dx": 0.96, "vc": 1.39, "dy": 0.27, "v": -1.2}, "optimal_control": {"accel": -4.0, "lateral_velocity": -1.2, "yaw": -0.1}}))]
pub struct ValueAnswer {
    /// Whether the state lies on the grid.
    pub inside: bool,
    /// The rule that gave the value: `interpolated` on the grid; off it `extrapolated`
    /// (first order from the nearest grid point, clamped to `[-r, g(s)]`).
    pub rule: ValueRule,
    /// The horizon of `value`, `gradient` and `optimal_control` [s].
    pub horizon: f64,
    /// `V(s)` [m], the worst-case clearance over the horizon.
    pub value: f64,
    /// `V(s) <= 0`: the cyclist can force a collision within the horizon.
    #[serde(rename = "unsafe")]
    pub unsafe_: bool,
    /// The time to unsafe [s]: the shortest horizon within which the cyclist can force a
    /// collision, over the whole `T` whatever the `horizon` asked (0: already in collision);
    /// null: not within `T` (for a converged value function: never).
    pub time_to_unsafe: Option<f64>,
    /// `D_s V(s)` (off the grid: at the nearest grid point).
    pub gradient: Gradient,
    /// The HJ optimal safe control `u*(s)` (off the grid: from the nearest grid point's gradient).
    pub optimal_control: Control,
}

/// The answer to `t` of a value function of `model`'s game.
pub fn answer(model: &Model, t: TimedQuery) -> ValueAnswer {
    let q = t.query;
    let g = q.gradient;
    let gradient = match model {
        Model::Paper { .. } => Gradient { dx: g[0], dv: Some(g[1]), vc: None, dy: g[2], v: None },
        Model::Speed { .. } => Gradient { dx: g[0], dv: None, vc: Some(g[1]), dy: g[2], v: Some(g[3]) },
    };
    let c = q.optimal_control;
    ValueAnswer {
        inside: q.inside(),
        rule: q.rule,
        horizon: t.horizon,
        value: q.value,
        unsafe_: q.unsafe_,
        time_to_unsafe: t.time_to_unsafe.and_then(TimeToUnsafe::seconds),
        gradient,
        optimal_control: Control { accel: c.accel, lateral_velocity: c.lateral_velocity, yaw: c.yaw },
    }
}
