//! A solved value function and the queries made of it: value, gradient, unsafe or not, the
//! time to unsafe and the HJ optimal safe control, anywhere in the state space, with one
//! explicit rule for states outside the grid (docs/model.md section 2).
//!
//! A state comes as an [`Encounter`], as the interfaces and the simulator give it: the
//! relative state `(dx, dv, dy)` and, for the game with the vehicle's speed, that speed (and
//! the yaw, which tells the cyclist's speed `v_c = dv + v cos(yaw)` from the range rate). The
//! function maps it to its grid's coordinates: `(dx, dv, dy)` for the paper's game,
//! `(dx, v_c, dy, v)` for the game of docs/model.md section 7.
//!
//! On the grid the value is the multilinear interpolation of the nodes. Off the grid it is
//! the first-order extrapolation from the nearest grid point `c`, bounded by what a value can
//! be: `V(s) = clamp(V(c) + D_s V(c) . (s - c), -r, g(s))`, since the avoid tube's value lies
//! in `[-r, g(s)]`. Every caller (the API, the reward, the safety filter, the evaluation) goes
//! through [`ValueFunction::at`] or [`ValueFunction::query`], so there is one rule and the
//! answer says which one gave it.

use ndarray::{ArrayD, ArrayViewD, Axis as NdAxis, Zip};
use serde::{Deserialize, Serialize};

use super::dynamics::DisturbanceField;
use super::dynamics::speed::{SpeedVehicle, worst_cyclist};
use super::grid::{Grid, MAX_DIM, Point};
use super::sets::InputBox;

/// Which value function: the nominal game's or the comfort-aware one's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ValueFunctionName {
    /// With the nominal disturbance everywhere (Fisac '19).
    Nominal,
    /// With the comfort-aware disturbance (the paper's framework).
    Comfort,
}

impl ValueFunctionName {
    /// Both, nominal first.
    pub const ALL: [Self; 2] = [Self::Nominal, Self::Comfort];

    /// The name used in file names and APIs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::Comfort => "comfort",
        }
    }
}

impl std::str::FromStr for ValueFunctionName {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|n| n.as_str() == s)
            .ok_or_else(|| format!("unknown value function `{s}`: use nominal or comfort"))
    }
}

impl std::fmt::Display for ValueFunctionName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The game a value function solves, as its queries need it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Model {
    /// The paper's game over `(dx, dv, dy)`, the vehicle's controls `(a_v, w_v)` in a box.
    Paper {
        /// The vehicle's control box.
        vehicle: InputBox,
    },
    /// The game with the vehicle's speed over `(dx, v_c, dy, v)`, its controls `(a_v, psi)`.
    Speed {
        /// The vehicle.
        vehicle: SpeedVehicle,
        /// The cyclist's top speed [m/s].
        cyclist_max_speed: f64,
    },
}

impl Model {
    /// The grid's axes, by name, in storage order.
    pub fn axis_names(&self) -> &'static [&'static str] {
        match self {
            Self::Paper { .. } => &["dx", "dv", "dy"],
            Self::Speed { .. } => &["dx", "vc", "dy", "v"],
        }
    }

    /// Each axis's unit, in storage order.
    pub fn axis_units(&self) -> &'static [&'static str] {
        match self {
            Self::Paper { .. } => &["m", "m/s", "m"],
            Self::Speed { .. } => &["m", "m/s", "m", "m/s"],
        }
    }

    /// The number of axes.
    pub fn dim(&self) -> usize {
        self.axis_names().len()
    }

    /// Its name in sidecars, the API and the configuration.
    pub fn game_name(&self) -> &'static str {
        match self {
            Self::Paper { .. } => "paper-3d",
            Self::Speed { .. } => "speed-4d",
        }
    }

    /// The relative state `(dx, dv, dy)` at grid coordinates `c` (`dv = v_c - v` in the game
    /// with speed).
    pub fn relative(&self, c: &[f64]) -> [f64; 3] {
        match self {
            Self::Paper { .. } => [c[0], c[1], c[2]],
            Self::Speed { .. } => [c[0], c[1] - c[3], c[2]],
        }
    }

    /// The largest speed of the vehicle the game knows [m/s] (none in the paper's game).
    pub fn max_speed(&self) -> Option<f64> {
        match self {
            Self::Paper { .. } => None,
            Self::Speed { vehicle, .. } => Some(vehicle.max_speed),
        }
    }
}

/// A state as the interfaces and the simulator give it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Encounter {
    /// Longitudinal range `x_c - x_v` [m].
    pub dx: f64,
    /// Range rate `v_c - v cos(yaw)` [m/s] (negative: closing).
    pub dv: f64,
    /// Lateral range `y_c - y_v` [m].
    pub dy: f64,
    /// The vehicle's speed `v` [m/s] (the game with speed needs it).
    pub speed: Option<f64>,
    /// The vehicle's yaw angle to the road [rad].
    pub yaw: f64,
}

impl Encounter {
    /// The relative state alone.
    pub fn relative([dx, dv, dy]: [f64; 3]) -> Self {
        Self { dx, dv, dy, speed: None, yaw: 0.0 }
    }

    /// The relative state and the vehicle's speed.
    pub fn with_speed([dx, dv, dy]: [f64; 3], speed: f64) -> Self {
        Self { dx, dv, dy, speed: Some(speed), yaw: 0.0 }
    }

    /// The relative state `(dx, dv, dy)`.
    pub fn state(&self) -> [f64; 3] {
        [self.dx, self.dv, self.dy]
    }

    /// The cyclist's speed `v_c = dv + v cos(yaw)` [m/s], when the speed is known.
    pub fn cyclist_speed(&self) -> Option<f64> {
        self.speed.map(|v| self.dv + v * self.yaw.cos())
    }
}

/// Why a state cannot be valued.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum StateError {
    /// A coordinate is NaN or infinite.
    #[error("the state is not finite")]
    NotFinite,
    /// The game with speed needs the vehicle's speed.
    #[error("this value function is of the game with the vehicle's speed: give the speed")]
    MissingSpeed,
    /// The speed lies outside `[0, max]`.
    #[error("the speed {speed} m/s lies outside [0, {max}] m/s, the vehicle's speeds")]
    SpeedOutOfRange {
        /// What was given [m/s].
        speed: f64,
        /// The top speed [m/s].
        max: f64,
    },
}

/// A safety value function on a grid, with its gradient at the nodes, the collision radius of
/// its target `g = sqrt(dx^2 + dy^2) - r` (which bounds it off the grid), the time to unsafe of
/// each node, and, when known, the cyclist's disturbance box per node of the game it solves
/// (the safety filter predicts the worst-case cyclist from it) and slices of the tube.
#[derive(Clone, Debug)]
pub struct ValueFunction {
    grid: Grid,
    model: Model,
    values: ArrayD<f32>,
    gradient: Vec<ArrayD<f32>>,
    collision_radius: f64,
    horizon: f64,
    converged: Option<bool>,
    time_to_unsafe: Option<ArrayD<f32>>,
    cyclist: Option<DisturbanceField>,
    tube: Option<Tube>,
}

/// Slices of the avoid tube: `V_tau` at horizons `tau_k` (ascending), axes
/// `(tau, grid...)`. `V_0 = g`; the function's own values are `V` at its horizon.
#[derive(Clone, Debug, PartialEq)]
pub struct Tube {
    /// The horizons [s].
    pub horizons: Vec<f64>,
    /// `V_tau_k` at the nodes.
    pub slices: ArrayD<f32>,
}

/// How long a state stays safe (docs/model.md, "Time to unsafe").
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TimeToUnsafe {
    /// The cyclist can force a collision within this many seconds (0: `g(s) <= 0`).
    Within(f64),
    /// It cannot within the horizon solved (for a converged value: at any time).
    Beyond,
}

impl TimeToUnsafe {
    /// The time [s], or `None` beyond the horizon.
    pub fn seconds(self) -> Option<f64> {
        match self {
            Self::Within(t) => Some(t),
            Self::Beyond => None,
        }
    }
}

/// Which rule produced a value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ValueRule {
    /// On the grid: multilinear interpolation of the nodes.
    Interpolated,
    /// Off the grid: first-order extrapolation from the nearest grid point, clamped to
    /// `[-r, g(s)]`.
    Extrapolated,
}

/// A value and how it was obtained.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Valued {
    /// `V(s)` [m].
    pub value: f64,
    /// The rule that gave it.
    pub rule: ValueRule,
}

impl Valued {
    /// Whether the state lies on the grid.
    pub fn inside(&self) -> bool {
        self.rule == ValueRule::Interpolated
    }
}

/// The HJ optimal safe control.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Control {
    /// Longitudinal acceleration `a_v` [m/s^2].
    pub accel: f64,
    /// Lateral velocity [m/s]: the game's `w_v`, or `v sin(psi)` in the game with speed.
    pub lateral_velocity: f64,
    /// The yaw angle `psi` [rad] (the game with speed).
    pub yaw: Option<f64>,
}

/// Everything about one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateQuery {
    /// `V(s)` [m]: the worst-case clearance; `<= 0` is unsafe.
    pub value: f64,
    /// The rule that gave the value; off the grid the gradient is the nearest grid point's.
    pub rule: ValueRule,
    /// `D_s V(s)` per unit of each grid axis (the first `dim` entries; [`Model::axis_names`]).
    pub gradient: Point,
    /// Whether `V(s) <= 0` (the state is in the backward reachable tube).
    pub unsafe_: bool,
    /// The HJ optimal safe control.
    pub optimal_control: Control,
}

/// A value answer: the query at a horizon and the time to unsafe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedQuery {
    /// Everything about the state at `horizon`.
    pub query: StateQuery,
    /// The horizon of `query` [s].
    pub horizon: f64,
    /// How long the state stays safe (`None`: no time to unsafe stored).
    pub time_to_unsafe: Option<TimeToUnsafe>,
}

impl StateQuery {
    /// Whether the state lies on the grid.
    pub fn inside(&self) -> bool {
        self.rule == ValueRule::Interpolated
    }
}

/// The difference quotient of node `n` along `axis`: central inside, one-sided at the ends
/// (the same f32 arithmetic as [`node_gradient`]).
fn central_difference(values: ArrayViewD<'_, f32>, n: &[usize], axis: usize, h: f64) -> f64 {
    let len = values.len_of(NdAxis(axis));
    let (lo, hi) = (n[axis].saturating_sub(1), (n[axis] + 1).min(len - 1));
    let scale = (1.0 / ((hi - lo) as f64 * h)) as f32;
    let mut a: Vec<usize> = n.to_vec();
    let mut b = a.clone();
    a[axis] = hi;
    b[axis] = lo;
    f64::from((values[&a[..]] - values[&b[..]]) * scale)
}

/// `D_s V(s)` of node values `values` on `grid`: the node-wise differences interpolated,
/// computed on the fly (for the tube's slices, which keep no gradient arrays).
fn gradient_of(grid: &Grid, values: ArrayViewD<'_, f32>, s: &[f64]) -> Option<Point> {
    let h = grid.spacings();
    let dim = grid.dim();
    let mut g = [0.0; MAX_DIM];
    for d in 0..dim {
        g[d] = grid.interpolate_with(s, |n| central_difference(values.view(), &n[..dim], d, h[d]))?;
    }
    Some(g)
}

/// Central differences at interior nodes, one-sided at the ends, along `axis`.
fn node_gradient(values: ArrayViewD<'_, f32>, axis: usize, h: f64) -> ArrayD<f32> {
    let n = values.len_of(NdAxis(axis));
    let mut out = ArrayD::<f32>::zeros(values.raw_dim());
    for m in 0..n {
        let (lo, hi) = (m.saturating_sub(1), (m + 1).min(n - 1));
        let scale = (1.0 / ((hi - lo) as f64 * h)) as f32;
        Zip::from(out.index_axis_mut(NdAxis(axis), m))
            .and(values.index_axis(NdAxis(axis), hi))
            .and(values.index_axis(NdAxis(axis), lo))
            .for_each(|o, &a, &b| *o = (a - b) * scale);
    }
    out
}

impl ValueFunction {
    /// Wraps solved values of `model`'s game at `horizon` with collision radius
    /// `collision_radius` [m]; panics if the shape differs from the grid's or the grid's
    /// dimension from the model's.
    pub fn new(grid: Grid, model: Model, values: ArrayD<f32>, collision_radius: f64, horizon: f64) -> Self {
        assert_eq!(values.shape(), &grid.shape()[..], "values shaped like the grid");
        assert_eq!(grid.dim(), model.dim(), "a grid of the model's axes");
        let h = grid.spacings();
        let gradient = (0..grid.dim()).map(|a| node_gradient(values.view(), a, h[a])).collect();
        Self {
            grid,
            model,
            values,
            gradient,
            collision_radius,
            horizon,
            converged: None,
            time_to_unsafe: None,
            cyclist: None,
            tube: None,
        }
    }

    /// A value function of the paper's game for tests: the default vehicle box
    /// (`a_v` in [-4, 2] m/s^2, `w_v` in [-1, 1] m/s), horizon 3 s.
    #[cfg(test)]
    pub(crate) fn paper_for_tests(grid: Grid, values: ArrayD<f32>, collision_radius: f64) -> Self {
        use crate::reach::sets::Interval;
        let vehicle = InputBox { accel: Interval::new(-4.0, 2.0), lateral_velocity: Interval::new(-1.0, 1.0) };
        Self::new(grid, Model::Paper { vehicle }, values, collision_radius, 3.0)
    }

    /// The same function with each node's time to unsafe [s] (`+inf`: safe up to the
    /// horizon) and whether the solve converged; panics if it is not shaped like the grid.
    pub fn with_time_to_unsafe(mut self, times: ArrayD<f32>, converged: Option<bool>) -> Self {
        assert_eq!(times.shape(), &self.grid.shape()[..], "times shaped like the grid");
        self.time_to_unsafe = Some(times);
        self.converged = converged;
        self
    }

    /// The same function with slices of its tube: `slices[k]` is `V` at `horizons[k]`
    /// (ascending, at most this function's horizon). Panics if the shapes disagree.
    pub fn with_tube(mut self, horizons: Vec<f64>, slices: ArrayD<f32>) -> Self {
        let shape = slices.shape();
        assert!(shape[0] == horizons.len() && shape[1..] == self.grid.shape()[..], "tube shaped (horizons, grid)");
        assert!(
            horizons.windows(2).all(|w| w[0] < w[1])
                && horizons.first().is_none_or(|&h| h > 0.0)
                && horizons.last().is_none_or(|&h| h <= self.horizon + 1e-9),
            "horizons ascending, positive, at most the function's"
        );
        self.tube = Some(Tube { horizons, slices });
        self
    }

    /// The same function with the cyclist's disturbance field of its game; panics if a
    /// per-node field is not shaped like the grid.
    pub fn with_cyclist(mut self, field: DisturbanceField) -> Self {
        if let DisturbanceField::PerNode { index, .. } = &field {
            assert_eq!(index.shape(), &self.grid.shape()[..], "disturbance field shaped like the grid");
        }
        self.cyclist = Some(field);
        self
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The game.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The collision radius `r` of the target [m].
    pub fn collision_radius(&self) -> f64 {
        self.collision_radius
    }

    /// The horizon of its values [s]: the fixed one, or the one the solve converged at.
    pub fn horizon(&self) -> f64 {
        self.horizon
    }

    /// Whether the solve converged (`None`: it solved to a fixed horizon).
    pub fn converged(&self) -> Option<bool> {
        self.converged
    }

    /// The tube's slices, when kept.
    pub fn tube(&self) -> Option<&Tube> {
        self.tube.as_ref()
    }

    /// Each node's time to unsafe, when kept.
    pub fn times_to_unsafe(&self) -> Option<ArrayViewD<'_, f32>> {
        self.time_to_unsafe.as_ref().map(|t| t.view())
    }

    /// The cyclist's disturbance field of the game, when known.
    pub fn cyclist(&self) -> Option<&DisturbanceField> {
        self.cyclist.as_ref()
    }

    /// The values at the nodes.
    pub fn values(&self) -> ArrayViewD<'_, f32> {
        self.values.view()
    }

    /// The grid coordinates of `e`: `(dx, dv, dy)`, or `(dx, v_c, dy, v)` in the game with
    /// speed; an error when a number is not finite, or the game needs the speed and it is
    /// missing or out of range.
    pub fn coordinates(&self, e: &Encounter) -> Result<Point, StateError> {
        if ![e.dx, e.dv, e.dy, e.yaw].iter().all(|x| x.is_finite()) {
            return Err(StateError::NotFinite);
        }
        let mut c = [0.0; MAX_DIM];
        match self.model {
            Model::Paper { .. } => c[..3].copy_from_slice(&[e.dx, e.dv, e.dy]),
            Model::Speed { vehicle, .. } => {
                let v = e.speed.ok_or(StateError::MissingSpeed)?;
                if !v.is_finite() {
                    return Err(StateError::NotFinite);
                }
                if !(0.0..=vehicle.max_speed).contains(&v) {
                    return Err(StateError::SpeedOutOfRange { speed: v, max: vehicle.max_speed });
                }
                c[..4].copy_from_slice(&[e.dx, e.dv + v * e.yaw.cos(), e.dy, v]);
            }
        }
        Ok(c)
    }

    /// The target `g(s) = sqrt(dx^2 + dy^2) - r` [m] at grid coordinates `c`.
    pub fn target_at(&self, c: &[f64]) -> f64 {
        c[0].hypot(c[2]) - self.collision_radius
    }

    /// The one off-grid rule over any node values: interpolated on the grid; off it,
    /// `clamp(V(c) + D_s V(c) . (s - c), -r, g(s))` at the nearest grid point `c`.
    fn valued_by(
        &self,
        s: &[f64],
        value: impl Fn(&[f64]) -> Option<f64>,
        gradient: impl Fn(&[f64]) -> Option<Point>,
    ) -> Option<Valued> {
        if let Some(value) = value(s) {
            return Some(Valued { value, rule: ValueRule::Interpolated });
        }
        let dim = self.grid.dim();
        let c = self.grid.clamp(s);
        let (v, g) = (value(&c[..dim])?, gradient(&c[..dim])?);
        let linear = v + (0..dim).map(|i| g[i] * (s[i] - c[i])).sum::<f64>();
        // g(s) >= -r, so the bounds are ordered.
        let value = linear.clamp(-self.collision_radius, self.target_at(s));
        Some(Valued { value, rule: ValueRule::Extrapolated })
    }

    /// `V` at grid coordinates `s` by the one rule.
    pub fn at_point(&self, s: &[f64]) -> Option<Valued> {
        self.valued_by(s, |x| self.grid.interpolate(self.values.view(), x), |x| self.gradient_at(x))
    }

    /// `D_s V` at grid coordinates `s` on the grid (interpolated node-wise differences).
    pub fn gradient_at(&self, s: &[f64]) -> Option<Point> {
        let mut g = [0.0; MAX_DIM];
        for (d, grad) in self.gradient.iter().enumerate() {
            g[d] = self.grid.interpolate(grad.view(), s)?;
        }
        Some(g)
    }

    /// `V(s)` anywhere (the module's one off-grid rule).
    pub fn at(&self, e: &Encounter) -> Result<Valued, StateError> {
        let c = self.coordinates(e)?;
        Ok(self.at_point(&c[..self.grid.dim()]).expect("finite coordinates are valued"))
    }

    /// The HJ optimal safe control at grid coordinates `s` for gradient `p`.
    pub fn control(&self, s: &[f64], p: &Point) -> Control {
        match self.model {
            Model::Paper { vehicle } => Control {
                accel: vehicle.accel.argmin_linear(p[1]),
                lateral_velocity: vehicle.lateral_velocity.argmin_linear(p[2]),
                yaw: None,
            },
            Model::Speed { vehicle, .. } => {
                let [accel, yaw] = vehicle.optimal_control(s[3], [p[0], p[1], p[2], p[3]]);
                Control { accel, lateral_velocity: s[3] * yaw.sin(), yaw: Some(yaw) }
            }
        }
    }

    /// Everything about grid coordinates `s`.
    fn query_point(&self, s: &[f64]) -> StateQuery {
        let Valued { value, rule } = self.at_point(s).expect("finite coordinates are valued");
        let dim = self.grid.dim();
        let c = self.grid.clamp(s);
        let gradient = self.gradient_at(&c[..dim]).expect("the grid's box is on the grid");
        StateQuery { value, rule, gradient, unsafe_: value <= 0.0, optimal_control: self.control(s, &gradient) }
    }

    /// Everything about `e`. Off the grid the value follows [`ValueFunction::at`] and the
    /// gradient (hence the optimal control) is the nearest grid point's.
    pub fn query(&self, e: &Encounter) -> Result<StateQuery, StateError> {
        let c = self.coordinates(e)?;
        Ok(self.query_point(&c[..self.grid.dim()]))
    }

    /// The time to unsafe at grid coordinates `s`: 0 where `g(s) <= 0`; beyond the horizon
    /// where `V(s) > 0`; else the nodes' times interpolated (at the nearest grid point off
    /// the grid), a node safe up to the horizon counting as the horizon, and at most it.
    pub fn time_to_unsafe_at(&self, s: &[f64]) -> Option<TimeToUnsafe> {
        let times = self.time_to_unsafe.as_ref()?;
        if self.target_at(s) <= 0.0 {
            return Some(TimeToUnsafe::Within(0.0));
        }
        if self.at_point(s)?.value > 0.0 {
            return Some(TimeToUnsafe::Beyond);
        }
        let dim = self.grid.dim();
        let c = self.grid.clamp(s);
        let h = self.horizon as f32;
        let t = self.grid.interpolate_with(&c[..dim], |n| f64::from(times[&n[..dim]].min(h)))?;
        Some(TimeToUnsafe::Within(t.clamp(0.0, self.horizon)))
    }

    /// The time to unsafe of `e` (`None` in the answer: no times stored).
    pub fn time_to_unsafe(&self, e: &Encounter) -> Result<Option<TimeToUnsafe>, StateError> {
        let c = self.coordinates(e)?;
        Ok(self.time_to_unsafe_at(&c[..self.grid.dim()]))
    }

    /// `V` of the tube's slice `k` (`None`: `V_0 = g`; `Some(len)`: the function's own
    /// values) at `s` by the one rule.
    fn slice_at(&self, k: Option<usize>, s: &[f64]) -> Option<Valued> {
        let tube = self.tube.as_ref();
        match k {
            // At tau = 0, the target as the solver starts from it: its node values (as f32,
            // as the slices keep theirs) interpolated, so that V only falls with the horizon
            // between the nodes too; off the grid, g itself.
            None => Some(match self.grid.interpolate_with(s, |n| self.target_node(n)) {
                Some(value) => Valued { value, rule: ValueRule::Interpolated },
                None => Valued { value: self.target_at(s), rule: ValueRule::Extrapolated },
            }),
            Some(k) if k == tube.map_or(0, |t| t.horizons.len()) => self.at_point(s),
            Some(k) => {
                let slice = tube?.slices.index_axis(NdAxis(0), k);
                let grid = &self.grid;
                self.valued_by(s, |x| grid.interpolate(slice.view(), x), |x| gradient_of(grid, slice.view(), x))
            }
        }
    }

    /// `g` at grid node `n`, rounded to f32 as the solver's first values are.
    fn target_node(&self, n: &super::grid::Node) -> f64 {
        let c: Point =
            std::array::from_fn(|d| if d < self.grid.dim() { self.grid.axes[d].coordinate(n[d]) } else { 0.0 });
        f64::from(self.target_at(&c) as f32)
    }

    /// `D_s V` of slice `k` (as [`ValueFunction::slice_at`] numbers them) at the nearest
    /// grid point.
    fn slice_gradient(&self, k: Option<usize>, s: &[f64]) -> Option<Point> {
        let dim = self.grid.dim();
        let c = self.grid.clamp(s);
        let tube = self.tube.as_ref();
        match k {
            None => {
                let d = c[0].hypot(c[2]).max(1e-12);
                let mut g = [0.0; MAX_DIM];
                (g[0], g[2]) = (c[0] / d, c[2] / d);
                Some(g)
            }
            Some(k) if k == tube.map_or(0, |t| t.horizons.len()) => self.gradient_at(&c[..dim]),
            Some(k) => gradient_of(&self.grid, tube?.slices.index_axis(NdAxis(0), k).view(), &c[..dim]),
        }
    }

    /// The horizons a value is known at, after `V_0 = g`: the slices', then the function's.
    fn known_horizons(&self) -> Vec<f64> {
        let mut h = self.tube.as_ref().map_or_else(Vec::new, |t| t.horizons.clone());
        if h.last().is_none_or(|&last| last < self.horizon - 1e-9) {
            h.push(self.horizon);
        } else if let Some(last) = h.last_mut() {
            *last = self.horizon;
        }
        h
    }

    /// Where `tau` [s] falls among the known horizons: the slices on either side (`None`:
    /// `V_0 = g` at `tau = 0`) and the weight of the upper one; `None` outside `[0, T]`.
    fn bracket(&self, tau: f64) -> Option<(Option<usize>, usize, f64)> {
        let h = self.known_horizons();
        if !(tau.is_finite() && (0.0..=h[h.len() - 1] + 1e-9).contains(&tau)) {
            return None;
        }
        let k = h.partition_point(|&x| x < tau - 1e-12).min(h.len() - 1);
        let (lo, t_lo) = if k == 0 { (None, 0.0) } else { (Some(k - 1), h[k - 1]) };
        let w = if h[k] > t_lo { ((tau - t_lo) / (h[k] - t_lo)).clamp(0.0, 1.0) } else { 1.0 };
        // The function's own values are the last known horizon: slice index `len`.
        let last = self.tube.as_ref().map_or(0, |t| t.horizons.len());
        let index = |k: usize| if k + 1 == h.len() { last } else { k };
        Some((lo.map(index), index(k), w))
    }

    /// Everything about `e` at horizon `tau` (in `[0, T]`): `V_tau` interpolated in `tau`
    /// between the known horizons (by the one off-grid rule on each), its gradient and the
    /// HJ optimal safe control; `Ok(None)` for `tau` outside `[0, T]`.
    pub fn query_at_horizon(&self, e: &Encounter, tau: f64) -> Result<Option<StateQuery>, StateError> {
        let c = self.coordinates(e)?;
        let s = &c[..self.grid.dim()];
        let Some((lo, hi, w)) = self.bracket(tau) else { return Ok(None) };
        let pick = || -> Option<StateQuery> {
            let (a, b) = (self.slice_at(lo, s)?, self.slice_at(Some(hi), s)?);
            let (ga, gb) = (self.slice_gradient(lo, s)?, self.slice_gradient(Some(hi), s)?);
            let value = (1.0 - w) * a.value + w * b.value;
            let gradient: Point = std::array::from_fn(|d| (1.0 - w) * ga[d] + w * gb[d]);
            let rule = if self.grid.contains(s) { ValueRule::Interpolated } else { ValueRule::Extrapolated };
            Some(StateQuery {
                value,
                rule,
                gradient,
                unsafe_: value <= 0.0,
                optimal_control: self.control(s, &gradient),
            })
        };
        Ok(pick())
    }

    /// What every value answer gives (docs/model.md section 2): everything about `e` at
    /// `horizon` (`None`: `T`, the same answer as [`ValueFunction::query`]), and its time to
    /// unsafe over the whole horizon. `Ok(None)` when `horizon` lies outside `[0, T]`.
    pub fn query_timed(&self, e: &Encounter, horizon: Option<f64>) -> Result<Option<TimedQuery>, StateError> {
        let query = match horizon {
            Some(tau) if (tau - self.horizon).abs() > 1e-12 => match self.query_at_horizon(e, tau)? {
                Some(q) => q,
                None => return Ok(None),
            },
            _ => self.query(e)?,
        };
        let time_to_unsafe = self.time_to_unsafe(e)?;
        Ok(Some(TimedQuery { query, horizon: horizon.unwrap_or(self.horizon), time_to_unsafe }))
    }

    /// The cyclist's box at grid coordinates `s`: the box of the node nearest `s`; `None`
    /// when the field is unknown.
    pub fn cyclist_box_at(&self, s: &[f64]) -> Option<&InputBox> {
        Some(self.cyclist.as_ref()?.at(&self.grid.nearest(s)[..self.grid.dim()]))
    }

    /// The HJ optimal disturbance `d*(s) = argmin_d D_s V(s) . f(s, u, d)`, `(a_c [m/s^2],
    /// w_c [m/s])`, at grid coordinates `s`: the cyclist's worst case, from the gradient's
    /// sign and the box at `s` (the startled box where the game's comfort map says so; in the
    /// game with speed, no braking below 0 and no faster than its top speed).
    pub fn worst_disturbance_at(&self, s: &[f64]) -> Option<[f64; 2]> {
        let d = self.cyclist_box_at(s)?;
        let dim = self.grid.dim();
        let c = self.grid.clamp(s);
        let p = self.gradient_at(&c[..dim])?;
        Some(match self.model {
            Model::Paper { .. } => [d.accel.argmin_linear(p[1]), d.lateral_velocity.argmin_linear(p[2])],
            Model::Speed { cyclist_max_speed, .. } => {
                worst_cyclist(d, s[1], cyclist_max_speed, [p[0], p[1], p[2], p[3]])
            }
        })
    }

    /// [`ValueFunction::worst_disturbance_at`] of `e` (`Ok(None)`: no field).
    pub fn worst_disturbance(&self, e: &Encounter) -> Result<Option<[f64; 2]>, StateError> {
        let c = self.coordinates(e)?;
        Ok(self.worst_disturbance_at(&c[..self.grid.dim()]))
    }

    /// Fraction of grid nodes with `V <= 0`.
    pub fn unsafe_fraction(&self) -> f64 {
        self.values.iter().filter(|&&v| v <= 0.0).count() as f64 / self.values.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::grid::Axis;
    use crate::reach::sets::Interval;

    fn vehicle() -> InputBox {
        InputBox { accel: Interval::new(-4.0, 2.0), lateral_velocity: Interval::new(-1.0, 1.0) }
    }

    fn grid() -> Grid {
        Grid::new(vec![Axis::new(-5.0, 5.0, 11), Axis::new(-2.0, 2.0, 9), Axis::new(-1.0, 1.0, 5)])
    }

    fn paper(values: impl Fn(&[f64]) -> f64) -> ValueFunction {
        let g = grid();
        let v = g.map_states(|s| values(s) as f32);
        ValueFunction::new(g, Model::Paper { vehicle: vehicle() }, v, 1.0, 3.0)
    }

    #[test]
    fn gradient_of_an_affine_function_is_exact() {
        let vf = paper(|s| 2.0 * s[0] - 3.0 * s[1] + 0.5 * s[2]);
        let g = vf.gradient_at(&[0.3, 1.99, -1.0]).unwrap();
        for (got, want) in g.iter().zip([2.0, -3.0, 0.5]) {
            assert!((got - want).abs() < 1e-4, "{g:?}");
        }
    }

    #[test]
    fn query_reports_unsafe_control_and_the_rule() {
        // V grows with dv and dy: brake and move right.
        let vf = paper(|s| s[0] + s[1] + s[2]);
        let q = vf.query(&Encounter::relative([-1.0, 0.0, 0.5])).unwrap();
        assert!(q.unsafe_ && (q.value + 0.5).abs() < 1e-6 && q.inside());
        assert_eq!((q.optimal_control.accel, q.optimal_control.lateral_velocity), (-4.0, -1.0));
        let off = vf.query(&Encounter::relative([6.0, 0.0, 0.0])).unwrap();
        assert_eq!(off.rule, ValueRule::Extrapolated);
        assert!(!off.inside());
        assert_eq!(vf.query(&Encounter::relative([f64::NAN, 0.0, 0.0])).unwrap_err(), StateError::NotFinite);
        assert!(vf.at(&Encounter::relative([0.0, f64::INFINITY, 0.0])).is_err());
    }

    #[test]
    fn the_game_with_speed_needs_the_speed_and_reads_the_cyclists_speed_from_it() {
        let g = Grid::new(vec![
            Axis::new(-5.0, 5.0, 11),
            Axis::new(0.0, 15.0, 16),
            Axis::new(-1.0, 1.0, 5),
            Axis::new(0.0, 30.0, 31),
        ]);
        let model = Model::Speed {
            vehicle: SpeedVehicle { accel: Interval::new(-4.0, 2.0), max_yaw: 0.1, max_speed: 30.0 },
            cyclist_max_speed: 15.0,
        };
        // V = dx + v_c - v: the relative state alone, written in the game's coordinates.
        let vf = ValueFunction::new(g.clone(), model, g.map_states(|s| (s[0] + s[1] - s[3]) as f32), 1.0, 10.0);
        let e = Encounter::relative([2.0, -3.0, 0.0]);
        assert_eq!(vf.at(&e).unwrap_err(), StateError::MissingSpeed);
        assert!(matches!(vf.at(&Encounter::with_speed(e.state(), 31.0)), Err(StateError::SpeedOutOfRange { .. })));
        let at = vf.at(&Encounter::with_speed(e.state(), 10.0)).unwrap();
        assert!((at.value - (2.0 - 3.0)).abs() < 1e-5 && at.inside(), "{at:?}");
        // With yaw the range rate is v_c - v cos(yaw).
        let yawed = Encounter { yaw: 0.1, ..Encounter::with_speed([2.0, -3.0, 0.0], 10.0) };
        let c = vf.coordinates(&yawed).unwrap();
        assert!((c[1] - (-3.0 + 10.0 * 0.1f64.cos())).abs() < 1e-12);
        assert_eq!(vf.model().relative(&[1.0, 7.0, 0.5, 10.0]), [1.0, -3.0, 0.5]);
    }

    #[test]
    fn worst_disturbance_follows_the_gradient_and_the_box_at_the_state() {
        use crate::reach::sets::Region;
        // V grows with dv and falls with dy: the worst cyclist brakes hardest (the lowest
        // a_c lowers dv) and moves left (the highest w_c raises dy).
        let vf = paper(|s| s[0] + s[1] - s[2]);
        assert_eq!(vf.worst_disturbance(&Encounter::relative([0.0, 0.0, 0.0])).unwrap(), None, "no field");
        let nominal = InputBox { accel: Interval::new(-2.0, 1.0), lateral_velocity: Interval::new(-0.5, 0.5) };
        let startled = InputBox { accel: Interval::new(-5.0, 1.5), lateral_velocity: Interval::new(-1.2, 1.2) };
        let zone = Region { bounds: [Some(Interval::new(-1.0, 1.0)), None, None] };
        let field = DisturbanceField::from_regions(vf.grid(), |s| [s[0], s[1], s[2]], nominal, startled, &[zone]);
        let vf = vf.with_cyclist(field);
        let worst = |s: [f64; 3]| vf.worst_disturbance(&Encounter::relative(s)).unwrap();
        assert_eq!(worst([0.2, 0.0, 0.0]), Some([-5.0, 1.2]), "startled inside the zone");
        assert_eq!(worst([3.0, 0.0, 0.0]), Some([-2.0, 0.5]), "nominal outside it");
        // Off the grid: the box and the gradient of the nearest grid point.
        assert_eq!(worst([30.0, 9.0, -7.0]), Some([-2.0, 0.5]));
    }

    /// Affine data extrapolate exactly to first order until the bounds `[-r, g(s)]` bite.
    #[test]
    fn extrapolation_is_first_order_and_bounded_by_minus_r_and_the_target() {
        let r = 1.0;
        // An affine function below g at the grid's dv edge: V = 0.5 dx + 2 dv - 5.
        let f = |s: &[f64]| 0.5 * s[0] + 2.0 * s[1] - 5.0;
        let vf = paper(f);
        let at = |s: [f64; 3]| vf.at(&Encounter::relative(s)).unwrap();
        // Just past the dv edge, inside the bounds: exactly the affine continuation.
        let s = [4.0, 2.2, 0.0];
        let got = at(s);
        assert_eq!(got.rule, ValueRule::Extrapolated);
        assert!((got.value - f(&s)).abs() < 1e-5, "{got:?} vs {}", f(&s));
        // Far below: clamped at -r.
        assert_eq!(at([-4.0, -9.0, 0.0]).value, -r);
        // Far above: clamped at g(s) = |(dx, dy)| - r.
        let s = [4.5, 9.0, 0.8];
        assert!((at(s).value - (s[0].hypot(s[2]) - r)).abs() < 1e-12);
        // Every off-grid answer lies in [-r, g(s)].
        for dx in [-30.0, -6.0, 0.0, 6.0, 30.0] {
            for dv in [-20.0, -2.5, 0.0, 2.5, 20.0] {
                for dy in [-3.0, -1.2, 0.0, 1.2, 3.0] {
                    let s = [dx, dv, dy];
                    let v = at(s);
                    if !v.inside() {
                        assert!((-r..=vf.target_at(&s)).contains(&v.value), "{s:?}: {v:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn time_to_unsafe_interpolates_the_nodes_times_and_agrees_with_the_sign_of_v() {
        // V = dx - 2 (unsafe for dx <= 2), each node unsafe after dx / 5 s.
        let vf = paper(|s| s[0] - 2.0);
        let times =
            vf.grid().map_states(|s| if s[0] - 2.0 <= 0.0 { (s[0].max(0.0) / 5.0) as f32 } else { f32::INFINITY });
        let vf = vf.with_time_to_unsafe(times, Some(true));
        let t = |s: [f64; 3]| vf.time_to_unsafe(&Encounter::relative(s)).unwrap().unwrap();
        assert_eq!(t([3.0, 0.0, 0.0]), TimeToUnsafe::Beyond);
        assert_eq!(t([0.5, 0.0, 0.0]), TimeToUnsafe::Within(0.0), "inside the collision disc");
        let TimeToUnsafe::Within(mid) = t([1.5, 1.0, 0.4]) else { panic!("unsafe") };
        assert!((mid - 0.3).abs() < 1e-6, "{mid}");
    }
}
