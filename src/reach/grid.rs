//! The state grid: axes, node coordinates and multilinear interpolation.
//!
//! Nodes sit at both ends of every axis. Values live in `ndarray` arrays in C order with
//! axes `(dx, dv, dy)`. A query off the grid is reported as outside, never clamped.

use ndarray::{Array3, ArrayView3};
use serde::{Deserialize, Serialize};

/// One axis: `nodes` equally spaced nodes from `min` to `max`, both included.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    /// Coordinate of the first node.
    pub min: f64,
    /// Coordinate of the last node.
    pub max: f64,
    /// Number of nodes (at least 2).
    pub nodes: usize,
}

impl Axis {
    /// An axis; panics unless `min < max` and `nodes >= 2` (configuration validates both).
    pub fn new(min: f64, max: f64, nodes: usize) -> Self {
        assert!(min < max && nodes >= 2, "axis needs min < max and at least 2 nodes");
        Self { min, max, nodes }
    }

    /// Distance between neighbouring nodes.
    pub fn spacing(&self) -> f64 {
        (self.max - self.min) / (self.nodes - 1) as f64
    }

    /// Coordinate of node `i`.
    pub fn coordinate(&self, i: usize) -> f64 {
        self.min + i as f64 * self.spacing()
    }

    /// Cell index `i` and fraction `t in [0, 1]` with `x = coordinate(i) + t * spacing`,
    /// or `None` when `x` is outside `[min, max]` or not finite.
    pub fn locate(&self, x: f64) -> Option<(usize, f64)> {
        // Accept points a rounding error beyond the ends (they are on the end nodes).
        let tol = 1e-9 * self.spacing();
        if !(x >= self.min - tol && x <= self.max + tol) {
            return None;
        }
        let s = ((x - self.min) / self.spacing()).clamp(0.0, (self.nodes - 1) as f64);
        let i = (s.floor() as usize).min(self.nodes - 2);
        Some((i, s - i as f64))
    }

    /// `x` moved onto the axis.
    pub fn clamp(&self, x: f64) -> f64 {
        x.clamp(self.min, self.max)
    }
}

/// A 3-D grid over `(dx, dv, dy)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// The axes in storage order `(dx, dv, dy)`.
    pub axes: [Axis; 3],
}

/// Names of the axes in storage order.
pub const AXIS_NAMES: [&str; 3] = ["dx", "dv", "dy"];

impl Grid {
    /// A grid from its three axes.
    pub fn new(axes: [Axis; 3]) -> Self {
        Self { axes }
    }

    /// Array shape `(n_dx, n_dv, n_dy)`.
    pub fn shape(&self) -> [usize; 3] {
        self.axes.map(|a| a.nodes)
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.shape().iter().product()
    }

    /// Whether the grid has no nodes (never, for a valid grid).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Node spacings.
    pub fn spacings(&self) -> [f64; 3] {
        self.axes.map(|a| a.spacing())
    }

    /// The state at node `(i, j, k)`.
    pub fn state(&self, [i, j, k]: [usize; 3]) -> [f64; 3] {
        [self.axes[0].coordinate(i), self.axes[1].coordinate(j), self.axes[2].coordinate(k)]
    }

    /// Whether `s` lies in the grid's box.
    pub fn contains(&self, s: [f64; 3]) -> bool {
        (0..3).all(|d| self.axes[d].locate(s[d]).is_some())
    }

    /// `s` moved to the nearest point of the grid's box.
    pub fn clamp(&self, s: [f64; 3]) -> [f64; 3] {
        [self.axes[0].clamp(s[0]), self.axes[1].clamp(s[1]), self.axes[2].clamp(s[2])]
    }

    /// An array of `f(state)` over all nodes.
    pub fn map_states(&self, f: impl Fn([f64; 3]) -> f32) -> Array3<f32> {
        let [n0, n1, n2] = self.shape();
        Array3::from_shape_fn((n0, n1, n2), |(i, j, k)| f(self.state([i, j, k])))
    }

    /// Multilinear interpolation of `values` at `s`, or `None` outside the grid.
    ///
    /// Exact at nodes and for any function that is affine along each axis.
    pub fn interpolate(&self, values: ArrayView3<'_, f32>, s: [f64; 3]) -> Option<f64> {
        debug_assert_eq!(values.shape(), &self.shape());
        self.interpolate_with(s, |n| f64::from(values[n]))
    }

    /// Multilinear interpolation at `s` of the node values `node` gives, or `None` outside
    /// the grid (only the nodes of the cell holding `s` with a non-zero weight are asked).
    pub fn interpolate_with(&self, s: [f64; 3], node: impl Fn([usize; 3]) -> f64) -> Option<f64> {
        let (i, ti) = self.axes[0].locate(s[0])?;
        let (j, tj) = self.axes[1].locate(s[1])?;
        let (k, tk) = self.axes[2].locate(s[2])?;
        let mut acc = 0.0;
        for (di, wi) in [(0, 1.0 - ti), (1, ti)] {
            for (dj, wj) in [(0, 1.0 - tj), (1, tj)] {
                for (dk, wk) in [(0, 1.0 - tk), (1, tk)] {
                    let w = wi * wj * wk;
                    if w != 0.0 {
                        acc += w * node([i + di, j + dj, k + dk]);
                    }
                }
            }
        }
        Some(acc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Grid {
        Grid::new([Axis::new(-20.0, 40.0, 13), Axis::new(-10.0, 10.0, 9), Axis::new(-4.0, 4.0, 5)])
    }

    #[test]
    fn nodes_at_both_ends() {
        let a = Axis::new(-20.0, 40.0, 121);
        assert_eq!(a.spacing(), 0.5);
        assert_eq!(a.coordinate(0), -20.0);
        assert_eq!(a.coordinate(120), 40.0);
    }

    #[test]
    fn locate_edges_and_outside() {
        let a = Axis::new(0.0, 10.0, 11);
        assert_eq!(a.locate(0.0), Some((0, 0.0)));
        assert_eq!(a.locate(10.0), Some((9, 1.0)));
        assert_eq!(a.locate(3.5), Some((3, 0.5)));
        assert_eq!(a.locate(-0.01), None);
        assert_eq!(a.locate(10.01), None);
        assert_eq!(a.locate(f64::NAN), None);
        assert_eq!(a.locate(f64::INFINITY), None);
    }

    #[test]
    fn interpolation_is_exact_at_nodes() {
        let g = grid();
        let v = g.map_states(|s| (s[0] * s[1] - s[2] * s[2]) as f32);
        for i in 0..13 {
            for j in 0..9 {
                for k in 0..5 {
                    let got = g.interpolate(v.view(), g.state([i, j, k])).unwrap();
                    assert_eq!(got, f64::from(v[[i, j, k]]));
                }
            }
        }
    }

    #[test]
    fn interpolation_is_exact_for_multilinear_functions() {
        let g = grid();
        let f = |s: [f64; 3]| 0.5 * s[0] - 2.0 * s[1] + 0.25 * s[2] + 0.125 * s[0] * s[1] * s[2] / 16.0 + 3.0;
        let v = g.map_states(|s| f(s) as f32);
        for s in [[1.3, -7.7, 0.1], [39.9, 9.99, -3.99], [-20.0, 0.0, 4.0], [12.345, 3.21, -1.5]] {
            let got = g.interpolate(v.view(), s).unwrap();
            assert!((got - f(s)).abs() < 1e-4, "{s:?}: {got} vs {}", f(s));
        }
    }

    #[test]
    fn outside_is_reported_not_clamped() {
        let g = grid();
        let v = g.map_states(|_| 1.0);
        assert!(g.interpolate(v.view(), [40.5, 0.0, 0.0]).is_none());
        assert!(g.interpolate(v.view(), [0.0, -10.5, 0.0]).is_none());
        assert!(g.interpolate(v.view(), [0.0, 0.0, f64::NAN]).is_none());
        assert!(!g.contains([0.0, 0.0, 4.2]));
        assert_eq!(g.clamp([50.0, -11.0, 0.0]), [40.0, -10.0, 0.0]);
    }
}
