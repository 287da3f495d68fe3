//! A solved value function and the queries made of it: value, gradient, unsafe or not, the
//! HJ optimal safe control, anywhere in the state space, with one explicit rule for states
//! outside the grid (docs/model.md section 2).
//!
//! On the grid the value is the multilinear interpolation of the nodes. Off the grid it is
//! the first-order extrapolation from the nearest grid point `c`, bounded by what a value can
//! be: `V(s) = clamp(V(c) + D_s V(c) . (s - c), -r, g(s))`, since the avoid tube's value lies
//! in `[-r, g(s)]` (`V <= g` by the `min(V, g)` of every step, and `g >= -r`). Every caller
//! (the API, the reward, the safety filter, the evaluation) goes through [`ValueFunction::at`]
//! or [`ValueFunction::query`], so there is one rule and the answer says which one gave it.

use ndarray::{Array3, Array4, ArrayView3, Axis as NdAxis, Zip};
use serde::{Deserialize, Serialize};

use super::dynamics::DisturbanceField;
use super::grid::Grid;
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

/// A safety value function `V(dx, dv, dy)` on a grid, with its gradient at the nodes, the
/// collision radius of its target `g(s) = sqrt(dx^2 + dy^2) - r` (which bounds it off the
/// grid) and, when known, the cyclist's disturbance box per node of the game it solves (the
/// safety filter predicts the worst-case cyclist from it).
#[derive(Clone, Debug)]
pub struct ValueFunction {
    grid: Grid,
    values: Array3<f32>,
    gradient: [Array3<f32>; 3],
    collision_radius: f64,
    cyclist: Option<DisturbanceField>,
    tube: Option<Tube>,
}

/// The avoid tube: `V_tau` at the stored horizons `tau_k` (ascending, the last `T`), axes
/// `(tau, dx, dv, dy)`. `V_0 = g`.
#[derive(Clone, Debug, PartialEq)]
pub struct Tube {
    /// The horizons [s].
    pub horizons: Vec<f64>,
    /// `V_tau_k` at the nodes.
    pub slices: Array4<f32>,
}

/// How long a state stays safe (docs/model.md, "Time to unsafe").
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TimeToUnsafe {
    /// The cyclist can force a collision within this many seconds (0: `g(s) <= 0`).
    Within(f64),
    /// It cannot within the whole horizon.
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

/// Everything about one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateQuery {
    /// `V(s)` [m]: the worst-case clearance; `<= 0` is unsafe.
    pub value: f64,
    /// The rule that gave the value; off the grid the gradient is the nearest grid point's.
    pub rule: ValueRule,
    /// `D_s V(s)`, per unit of `(dx, dv, dy)`.
    pub gradient: [f64; 3],
    /// Whether `V(s) <= 0` (the state is in the backward reachable tube).
    pub unsafe_: bool,
    /// The HJ optimal safe control `(a_v [m/s^2], w_v [m/s])`.
    pub optimal_control: [f64; 2],
}

/// A value answer: the query at a horizon and the time to unsafe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedQuery {
    /// Everything about the state at `horizon`.
    pub query: StateQuery,
    /// The horizon of `query` [s] (`None`: a function without a tube, at its own horizon).
    pub horizon: Option<f64>,
    /// How long the state stays safe (`None`: no tube to tell).
    pub time_to_unsafe: Option<TimeToUnsafe>,
}

impl StateQuery {
    /// The query of a value given by `rule` with its `gradient`, the optimal control within
    /// the control box `vehicle`.
    fn of(value: f64, rule: ValueRule, gradient: [f64; 3], vehicle: &InputBox) -> Self {
        Self { value, rule, gradient, unsafe_: value <= 0.0, optimal_control: optimal_safe_control(vehicle, gradient) }
    }

    /// Whether the state lies on the grid.
    pub fn inside(&self) -> bool {
        self.rule == ValueRule::Interpolated
    }
}

/// The difference quotient of node `n` along `axis`: central inside, one-sided at the ends
/// (the same f32 arithmetic as [`node_gradient`]).
fn central_difference(values: ArrayView3<'_, f32>, n: [usize; 3], axis: usize, h: f64) -> f64 {
    let len = values.len_of(NdAxis(axis));
    let (lo, hi) = (n[axis].saturating_sub(1), (n[axis] + 1).min(len - 1));
    let scale = (1.0 / ((hi - lo) as f64 * h)) as f32;
    let (mut a, mut b) = (n, n);
    a[axis] = hi;
    b[axis] = lo;
    f64::from((values[a] - values[b]) * scale)
}

/// `D_s V(s)` of node values `values` on `grid`: the node-wise differences interpolated,
/// computed on the fly (for the tube's slices, which keep no gradient arrays).
fn gradient_of(grid: &Grid, values: ArrayView3<'_, f32>, s: [f64; 3]) -> Option<[f64; 3]> {
    let h = grid.spacings();
    Some([
        grid.interpolate_with(s, |n| central_difference(values, n, 0, h[0]))?,
        grid.interpolate_with(s, |n| central_difference(values, n, 1, h[1]))?,
        grid.interpolate_with(s, |n| central_difference(values, n, 2, h[2]))?,
    ])
}

/// The one off-grid rule over any node values: interpolated on the grid; off it,
/// `clamp(V(c) + D_s V(c) . (s - c), -r, g(s))` at the nearest grid point `c`. `None` when
/// `s` is not finite.
fn valued_by(
    grid: &Grid,
    radius: f64,
    s: [f64; 3],
    value: impl Fn([f64; 3]) -> Option<f64>,
    gradient: impl Fn([f64; 3]) -> Option<[f64; 3]>,
) -> Option<Valued> {
    if !s.iter().all(|x| x.is_finite()) {
        return None;
    }
    if let Some(value) = value(s) {
        return Some(Valued { value, rule: ValueRule::Interpolated });
    }
    let c = grid.clamp(s);
    let (v, g) = (value(c)?, gradient(c)?);
    let linear = v + (0..3).map(|i| g[i] * (s[i] - c[i])).sum::<f64>();
    // g(s) >= -r, so the bounds are ordered.
    let value = linear.clamp(-radius, s[0].hypot(s[2]) - radius);
    Some(Valued { value, rule: ValueRule::Extrapolated })
}

/// Central differences at interior nodes, one-sided at the ends, along `axis`.
fn node_gradient(values: ArrayView3<'_, f32>, axis: usize, h: f64) -> Array3<f32> {
    let n = values.len_of(NdAxis(axis));
    let mut out = Array3::<f32>::zeros(values.raw_dim());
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
    /// Wraps solved values of the target with collision radius `collision_radius` [m];
    /// panics if the shape differs from the grid's.
    pub fn new(grid: Grid, values: Array3<f32>, collision_radius: f64) -> Self {
        assert_eq!(values.shape(), &grid.shape(), "values shaped like the grid");
        let h = grid.spacings();
        let gradient = [0, 1, 2].map(|a| node_gradient(values.view(), a, h[a]));
        Self { grid, values, gradient, collision_radius, cyclist: None, tube: None }
    }

    /// The same function with its tube: `slices[k]` is `V` at `horizons[k]` (ascending, the
    /// last being this function's horizon, whose slice is these values). Panics if the
    /// shapes disagree (a construction error, not an input error).
    pub fn with_tube(mut self, horizons: Vec<f64>, slices: Array4<f32>) -> Self {
        let shape = slices.shape();
        assert!(
            shape[0] == horizons.len() && shape[0] > 0 && shape[1..] == self.grid.shape(),
            "tube shaped (horizons, grid)"
        );
        assert!(horizons.windows(2).all(|w| w[0] < w[1]) && horizons[0] > 0.0, "horizons ascending and positive");
        self.tube = Some(Tube { horizons, slices });
        self
    }

    /// The tube, when kept.
    pub fn tube(&self) -> Option<&Tube> {
        self.tube.as_ref()
    }

    /// `V` at the tube's slice `k` at `s` by the one rule (on the grid interpolated, off it
    /// extrapolated and bounded); slice `None` is `V_0 = g`.
    fn slice_at(&self, k: Option<usize>, s: [f64; 3]) -> Option<Valued> {
        let Some(k) = k else {
            return s
                .iter()
                .all(|x| x.is_finite())
                .then(|| Valued { value: self.target(s), rule: ValueRule::Interpolated });
        };
        let slice = self.tube.as_ref()?.slices.index_axis(NdAxis(0), k);
        let grid = &self.grid;
        valued_by(grid, self.collision_radius, s, |x| grid.interpolate(slice, x), |x| gradient_of(grid, slice, x))
    }

    /// `D_s V_tau(s)` of slice `k` (`None`: `V_0 = g`), at the nearest grid point off the grid.
    fn slice_gradient(&self, k: Option<usize>, s: [f64; 3]) -> Option<[f64; 3]> {
        let c = self.grid.clamp(s);
        match k {
            Some(k) => gradient_of(&self.grid, self.tube.as_ref()?.slices.index_axis(NdAxis(0), k), c),
            None => {
                let d = c[0].hypot(c[2]).max(1e-12);
                Some([c[0] / d, 0.0, c[2] / d])
            }
        }
    }

    /// Where `tau` [s] falls among the stored horizons: the slices on either side (`None`:
    /// `V_0 = g` at `tau = 0`) and the weight of the upper one; `None` outside `[0, T]` or
    /// without a tube.
    fn bracket(&self, tau: f64) -> Option<(Option<usize>, usize, f64)> {
        let h = &self.tube.as_ref()?.horizons;
        if !(tau.is_finite() && (0.0..=h[h.len() - 1] + 1e-9).contains(&tau)) {
            return None;
        }
        let k = h.partition_point(|&x| x < tau - 1e-12).min(h.len() - 1);
        let (lo, t_lo) = if k == 0 { (None, 0.0) } else { (Some(k - 1), h[k - 1]) };
        let w = if h[k] > t_lo { ((tau - t_lo) / (h[k] - t_lo)).clamp(0.0, 1.0) } else { 1.0 };
        Some((lo, k, w))
    }

    /// Everything about `s` at horizon `tau` (in `[0, T]`): `V_tau(s)` interpolated in `tau`
    /// between the stored horizons (by the one off-grid rule on each), its gradient and the
    /// HJ optimal safe control; `None` without a tube, for `tau` outside `[0, T]` or `s` not
    /// finite.
    pub fn query_at_horizon(&self, s: [f64; 3], tau: f64, vehicle: &InputBox) -> Option<StateQuery> {
        let (lo, hi, w) = self.bracket(tau)?;
        let (a, b) = (self.slice_at(lo, s)?, self.slice_at(Some(hi), s)?);
        let (ga, gb) = (self.slice_gradient(lo, s)?, self.slice_gradient(Some(hi), s)?);
        let value = (1.0 - w) * a.value + w * b.value;
        let gradient = std::array::from_fn(|d| (1.0 - w) * ga[d] + w * gb[d]);
        let rule = if self.grid.contains(s) { ValueRule::Interpolated } else { ValueRule::Extrapolated };
        Some(StateQuery::of(value, rule, gradient, vehicle))
    }

    /// The time to unsafe of `s`: the smallest horizon with `V_tau(s) <= 0`, refined between
    /// stored horizons by interpolating `V` linearly in `tau` (0 where `g(s) <= 0`;
    /// otherwise [`TimeToUnsafe::Beyond`] exactly when `V_T(s) > 0`). `None` without a tube
    /// or when `s` is not finite. Values off the grid follow the one off-grid rule on every
    /// slice. The tube must not rise with the horizon (the solver's does not; loading checks).
    pub fn time_to_unsafe(&self, s: [f64; 3]) -> Option<TimeToUnsafe> {
        let tube = self.tube.as_ref()?;
        let mut before = (0.0, self.slice_at(None, s)?.value);
        if before.1 <= 0.0 {
            return Some(TimeToUnsafe::Within(0.0));
        }
        if self.grid.contains(s) {
            // On the grid `V_tau(s)` is a convex combination of the nodes' non-increasing
            // columns, hence non-increasing in `k` (rounding is monotone too): the first
            // slice with `V <= 0` is found by bisection, as the scan below would find it.
            let v = |k: usize| self.grid.interpolate(tube.slices.index_axis(NdAxis(0), k), s);
            let n = tube.horizons.len();
            let (mut lo, mut hi) = (0, n);
            while lo < hi {
                let mid = (lo + hi) / 2;
                if v(mid)? > 0.0 { lo = mid + 1 } else { hi = mid }
            }
            if lo == n {
                return Some(TimeToUnsafe::Beyond);
            }
            let (t0, v0) = if lo == 0 { before } else { (tube.horizons[lo - 1], v(lo - 1)?) };
            let (t1, v1) = (tube.horizons[lo], v(lo)?);
            return Some(TimeToUnsafe::Within(t0 + (t1 - t0) * v0 / (v0 - v1)));
        }
        // Off the grid each slice is extrapolated from its own gradient, which need not fall
        // with the horizon: the answer agrees with `V_T(s)`'s sign (as `unsafe` does), and a
        // state unsafe at `T` gets its first crossing.
        if self.slice_at(Some(tube.horizons.len() - 1), s)?.value > 0.0 {
            return Some(TimeToUnsafe::Beyond);
        }
        for (k, &tau) in tube.horizons.iter().enumerate() {
            let v = self.slice_at(Some(k), s)?.value;
            if v <= 0.0 {
                let (t0, v0) = before;
                return Some(TimeToUnsafe::Within(t0 + (tau - t0) * v0 / (v0 - v)));
            }
            before = (tau, v);
        }
        Some(TimeToUnsafe::Beyond)
    }

    /// The same function with the cyclist's disturbance field of its game; panics if a
    /// per-node field is not shaped like the grid (a construction error, not an input error).
    pub fn with_cyclist(mut self, field: DisturbanceField) -> Self {
        if let DisturbanceField::PerNode { index, .. } = &field {
            assert_eq!(index.shape(), &self.grid.shape(), "disturbance field shaped like the grid");
        }
        self.cyclist = Some(field);
        self
    }

    /// The cyclist's disturbance field of the game, when known.
    pub fn cyclist(&self) -> Option<&DisturbanceField> {
        self.cyclist.as_ref()
    }

    /// The cyclist's box at state `s`: the box of the grid node nearest to `s` (off the grid,
    /// nearest to the nearest grid point); `None` when the field is unknown or `s` is not finite.
    pub fn cyclist_box(&self, s: [f64; 3]) -> Option<&InputBox> {
        let field = self.cyclist.as_ref()?;
        if !s.iter().all(|x| x.is_finite()) {
            return None;
        }
        let c = self.grid.clamp(s);
        let node: [usize; 3] = std::array::from_fn(|d| {
            let axis = self.grid.axes[d];
            (((c[d] - axis.min) / axis.spacing()).round().max(0.0) as usize).min(axis.nodes - 1)
        });
        Some(field.at(node))
    }

    /// The HJ optimal disturbance `d*(s) = argmin_d D_s V(s) . f(s, u, d)`, `(a_c [m/s^2],
    /// w_c [m/s])`: the cyclist's worst case at `s`, from the gradient's sign and the box at
    /// `s` (the startled box where the game's comfort map says so). `None` when the field is
    /// unknown or `s` is not finite.
    pub fn worst_disturbance(&self, s: [f64; 3]) -> Option<[f64; 2]> {
        let d = self.cyclist_box(s)?;
        let p = self.gradient(self.grid.clamp(s))?;
        Some([d.accel.argmin_linear(p[1]), d.lateral_velocity.argmin_linear(p[2])])
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The collision radius `r` of the target [m].
    pub fn collision_radius(&self) -> f64 {
        self.collision_radius
    }

    /// The values at the nodes, axes `(dx, dv, dy)`.
    pub fn values(&self) -> ArrayView3<'_, f32> {
        self.values.view()
    }

    /// `V(s)` by multilinear interpolation, or `None` off the grid. Most callers want
    /// [`ValueFunction::at`], which also answers off the grid.
    pub fn value(&self, s: [f64; 3]) -> Option<f64> {
        self.grid.interpolate(self.values.view(), s)
    }

    /// `D_s V(s)` on the grid, interpolated from node-wise central differences, or `None` off it.
    pub fn gradient(&self, s: [f64; 3]) -> Option<[f64; 3]> {
        Some([
            self.grid.interpolate(self.gradient[0].view(), s)?,
            self.grid.interpolate(self.gradient[1].view(), s)?,
            self.grid.interpolate(self.gradient[2].view(), s)?,
        ])
    }

    /// The target `g(s) = sqrt(dx^2 + dy^2) - r` [m].
    pub fn target(&self, s: [f64; 3]) -> f64 {
        s[0].hypot(s[2]) - self.collision_radius
    }

    /// `V(s)` anywhere (the module's one off-grid rule), or `None` when `s` is not finite.
    pub fn at(&self, s: [f64; 3]) -> Option<Valued> {
        valued_by(&self.grid, self.collision_radius, s, |x| self.value(x), |x| self.gradient(x))
    }

    /// Everything about state `s`, with `vehicle` the control box for the optimal control;
    /// `None` when `s` is not finite. Off the grid the value follows [`ValueFunction::at`] and
    /// the gradient (hence the optimal control) is the nearest grid point's.
    pub fn query(&self, s: [f64; 3], vehicle: &InputBox) -> Option<StateQuery> {
        let Valued { value, rule } = self.at(s)?;
        let gradient = self.gradient(self.grid.clamp(s))?;
        Some(StateQuery::of(value, rule, gradient, vehicle))
    }

    /// The horizon `T` [s] of the stored tube; `None` without a tube.
    pub fn horizon(&self) -> Option<f64> {
        self.tube.as_ref().and_then(|t| t.horizons.last().copied())
    }

    /// What every value answer gives (docs/model.md section 2): everything about `s` at
    /// `horizon` (`None`: `T`, the same answer as [`ValueFunction::query`]), and the time
    /// to unsafe of `s` over the whole horizon (`None` in the answer without a tube).
    /// `None` when `s` is not finite or `horizon` lies outside `[0, T]` (or is given
    /// without a tube).
    pub fn query_timed(&self, s: [f64; 3], horizon: Option<f64>, vehicle: &InputBox) -> Option<TimedQuery> {
        let full = self.horizon();
        let query = match horizon {
            Some(tau) if full.is_none_or(|t| (tau - t).abs() > 1e-12) => self.query_at_horizon(s, tau, vehicle)?,
            _ => self.query(s, vehicle)?,
        };
        Some(TimedQuery { query, horizon: horizon.or(full), time_to_unsafe: self.time_to_unsafe(s) })
    }

    /// Fraction of grid nodes with `V <= 0`.
    pub fn unsafe_fraction(&self) -> f64 {
        self.values.iter().filter(|&&v| v <= 0.0).count() as f64 / self.values.len() as f64
    }
}

/// `u*(s) = argmax_u min_d D_s V . f(s, u, d)`: from the gradient's sign, as f is affine in u.
/// With `dv' = a_c - a_v` and `dy' = w_c - w_v`, the vehicle brakes when `p_dv > 0` and moves
/// right when `p_dy > 0`.
pub fn optimal_safe_control(vehicle: &InputBox, gradient: [f64; 3]) -> [f64; 2] {
    [vehicle.accel.argmin_linear(gradient[1]), vehicle.lateral_velocity.argmin_linear(gradient[2])]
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
        Grid::new([Axis::new(-5.0, 5.0, 11), Axis::new(-2.0, 2.0, 9), Axis::new(-1.0, 1.0, 5)])
    }

    #[test]
    fn gradient_of_an_affine_function_is_exact() {
        let grid = grid();
        let vf = ValueFunction::new(grid, grid.map_states(|s| (2.0 * s[0] - 3.0 * s[1] + 0.5 * s[2]) as f32), 1.0);
        let g = vf.gradient([0.3, 1.99, -1.0]).unwrap();
        for (got, want) in g.iter().zip([2.0, -3.0, 0.5]) {
            assert!((got - want).abs() < 1e-4, "{g:?}");
        }
    }

    #[test]
    fn query_reports_unsafe_control_and_the_rule() {
        let grid = grid();
        // V grows with dv and dy: brake and move right.
        let vf = ValueFunction::new(grid, grid.map_states(|s| (s[0] + s[1] + s[2]) as f32), 1.0);
        let q = vf.query([-1.0, 0.0, 0.5], &vehicle()).unwrap();
        assert!(q.unsafe_ && (q.value + 0.5).abs() < 1e-6 && q.inside());
        assert_eq!(q.optimal_control, [-4.0, -1.0]);
        let off = vf.query([6.0, 0.0, 0.0], &vehicle()).unwrap();
        assert_eq!(off.rule, ValueRule::Extrapolated);
        assert!(!off.inside());
        assert!(vf.query([f64::NAN, 0.0, 0.0], &vehicle()).is_none());
        assert!(vf.at([0.0, f64::INFINITY, 0.0]).is_none());
    }

    #[test]
    fn worst_disturbance_follows_the_gradient_and_the_box_at_the_state() {
        use crate::reach::sets::Region;
        let grid = grid();
        // V grows with dv and falls with dy: the worst cyclist brakes hardest (the lowest
        // a_c lowers dv) and moves left (the highest w_c raises dy).
        let vf = ValueFunction::new(grid, grid.map_states(|s| (s[0] + s[1] - s[2]) as f32), 1.0);
        assert_eq!(vf.worst_disturbance([0.0, 0.0, 0.0]), None, "no field: no worst case");
        let nominal = InputBox { accel: Interval::new(-2.0, 1.0), lateral_velocity: Interval::new(-0.5, 0.5) };
        let startled = InputBox { accel: Interval::new(-5.0, 1.5), lateral_velocity: Interval::new(-1.2, 1.2) };
        let zone = Region { bounds: [Some(Interval::new(-1.0, 1.0)), None, None] };
        let vf = vf.with_cyclist(DisturbanceField::from_regions(&grid, nominal, startled, &[zone]));
        assert_eq!(vf.worst_disturbance([0.2, 0.0, 0.0]), Some([-5.0, 1.2]), "startled inside the zone");
        assert_eq!(vf.worst_disturbance([3.0, 0.0, 0.0]), Some([-2.0, 0.5]), "nominal outside it");
        // Off the grid: the box and the gradient of the nearest grid point.
        assert_eq!(vf.worst_disturbance([30.0, 9.0, -7.0]), Some([-2.0, 0.5]));
        assert_eq!(vf.worst_disturbance([f64::NAN, 0.0, 0.0]), None);
    }

    /// Affine data extrapolate exactly to first order until the bounds `[-r, g(s)]` bite.
    #[test]
    fn extrapolation_is_first_order_and_bounded_by_minus_r_and_the_target() {
        let grid = grid();
        let r = 1.0;
        // An affine function below g at the grid's dv edge: V = 0.5 dx + 2 dv - 5.
        let f = |s: [f64; 3]| 0.5 * s[0] + 2.0 * s[1] - 5.0;
        let vf = ValueFunction::new(grid, grid.map_states(|s| f(s) as f32), r);
        // Just past the dv edge, inside the bounds: exactly the affine continuation.
        let s = [4.0, 2.2, 0.0];
        let got = vf.at(s).unwrap();
        assert_eq!(got.rule, ValueRule::Extrapolated);
        assert!((got.value - f(s)).abs() < 1e-5, "{got:?} vs {}", f(s));
        // Far below: clamped at -r.
        assert_eq!(vf.at([-4.0, -9.0, 0.0]).unwrap().value, -r);
        // Far above: clamped at g(s) = |(dx, dy)| - r.
        let s = [4.5, 9.0, 0.8];
        assert!((vf.at(s).unwrap().value - (s[0].hypot(s[2]) - r)).abs() < 1e-12);
        // Every off-grid answer lies in [-r, g(s)].
        for dx in [-30.0, -6.0, 0.0, 6.0, 30.0] {
            for dv in [-20.0, -2.5, 0.0, 2.5, 20.0] {
                for dy in [-3.0, -1.2, 0.0, 1.2, 3.0] {
                    let s = [dx, dv, dy];
                    let v = vf.at(s).unwrap();
                    if !v.inside() {
                        assert!((-r..=vf.target(s)).contains(&v.value), "{s:?}: {v:?}");
                    }
                }
            }
        }
    }
}
