//! A solved value function and the queries made of it: value, gradient, unsafe or not, the
//! HJ optimal safe control, with an explicit answer for states outside the grid.

use ndarray::{Array3, ArrayView3, Axis as NdAxis, Zip};

use super::grid::Grid;
use super::sets::InputBox;

/// A safety value function `V(dx, dv, dy)` on a grid, with its gradient at the nodes.
#[derive(Clone, Debug)]
pub struct ValueFunction {
    grid: Grid,
    values: Array3<f32>,
    gradient: [Array3<f32>; 3],
}

/// The answer to a query at one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StateQuery {
    /// The state is on the grid.
    Inside(Inside),
    /// The state is off the grid; nothing is interpolated.
    Outside {
        /// The value at the nearest point of the grid's box, when the caller asked for it.
        /// A hint, not a value: the state itself was not solved for.
        nearest_boundary_value: Option<f64>,
    },
}

/// A query's answer on the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inside {
    /// `V(s)` [m]: the worst-case clearance; `<= 0` is unsafe.
    pub value: f64,
    /// `D_s V(s)`, per unit of `(dx, dv, dy)`.
    pub gradient: [f64; 3],
    /// Whether `V(s) <= 0` (the state is in the backward reachable tube).
    pub unsafe_: bool,
    /// The HJ optimal safe control `(a_v [m/s^2], w_v [m/s])`.
    pub optimal_control: [f64; 2],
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
    /// Wraps solved values; panics if the shape differs from the grid's.
    pub fn new(grid: Grid, values: Array3<f32>) -> Self {
        assert_eq!(values.shape(), &grid.shape(), "values shaped like the grid");
        let h = grid.spacings();
        let gradient = [0, 1, 2].map(|a| node_gradient(values.view(), a, h[a]));
        Self { grid, values, gradient }
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The values at the nodes, axes `(dx, dv, dy)`.
    pub fn values(&self) -> ArrayView3<'_, f32> {
        self.values.view()
    }

    /// `V(s)` by multilinear interpolation, or `None` outside the grid.
    pub fn value(&self, s: [f64; 3]) -> Option<f64> {
        self.grid.interpolate(self.values.view(), s)
    }

    /// `D_s V(s)`, interpolated from node-wise central differences, or `None` outside.
    pub fn gradient(&self, s: [f64; 3]) -> Option<[f64; 3]> {
        Some([
            self.grid.interpolate(self.gradient[0].view(), s)?,
            self.grid.interpolate(self.gradient[1].view(), s)?,
            self.grid.interpolate(self.gradient[2].view(), s)?,
        ])
    }

    /// Everything about state `s`, with `vehicle` the control box for the optimal control.
    /// Outside the grid the nearest boundary value is given only if `with_boundary_value`.
    pub fn query(&self, s: [f64; 3], vehicle: &InputBox, with_boundary_value: bool) -> StateQuery {
        match (self.value(s), self.gradient(s)) {
            (Some(value), Some(gradient)) => StateQuery::Inside(Inside {
                value,
                gradient,
                unsafe_: value <= 0.0,
                optimal_control: optimal_safe_control(vehicle, gradient),
            }),
            _ => StateQuery::Outside {
                nearest_boundary_value: if with_boundary_value && s.iter().all(|x| !x.is_nan()) {
                    self.value(self.grid.clamp(s))
                } else {
                    None
                },
            },
        }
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

    #[test]
    fn gradient_of_an_affine_function_is_exact() {
        let grid = Grid::new([Axis::new(-5.0, 5.0, 11), Axis::new(-2.0, 2.0, 9), Axis::new(-1.0, 1.0, 5)]);
        let vf = ValueFunction::new(grid, grid.map_states(|s| (2.0 * s[0] - 3.0 * s[1] + 0.5 * s[2]) as f32));
        let g = vf.gradient([0.3, 1.99, -1.0]).unwrap();
        for (got, want) in g.iter().zip([2.0, -3.0, 0.5]) {
            assert!((got - want).abs() < 1e-4, "{g:?}");
        }
    }

    #[test]
    fn query_reports_unsafe_control_and_outside() {
        let grid = Grid::new([Axis::new(-5.0, 5.0, 11), Axis::new(-2.0, 2.0, 9), Axis::new(-1.0, 1.0, 5)]);
        // V grows with dv and dy: brake and move right.
        let vf = ValueFunction::new(grid, grid.map_states(|s| (s[0] + s[1] + s[2]) as f32));
        match vf.query([-1.0, 0.0, 0.5], &vehicle(), false) {
            StateQuery::Inside(q) => {
                assert!(q.unsafe_ && (q.value + 0.5).abs() < 1e-6);
                assert_eq!(q.optimal_control, [-4.0, -1.0]);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(vf.query([6.0, 0.0, 0.0], &vehicle(), false), StateQuery::Outside { nearest_boundary_value: None });
        match vf.query([6.0, 0.0, 0.0], &vehicle(), true) {
            StateQuery::Outside { nearest_boundary_value: Some(v) } => assert!((v - 5.0).abs() < 1e-6),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            vf.query([f64::NAN, 0.0, 0.0], &vehicle(), true),
            StateQuery::Outside { nearest_boundary_value: None }
        );
    }
}
