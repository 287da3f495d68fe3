//! The state grid: axes, node coordinates and multilinear interpolation, over 3 or 4 axes.
//!
//! Nodes sit at both ends of every axis. Values live in `ndarray` arrays in C order, one axis
//! per grid axis: `(dx, dv, dy)` for the paper's game, `(dx, v_c, dy, v)` for the game with
//! the vehicle's speed (docs/model.md section 7). A query off the grid is reported as
//! outside, never clamped.

use ndarray::{ArrayD, ArrayViewD, IxDyn};
use serde::{Deserialize, Serialize};

/// The most axes a grid has.
pub const MAX_DIM: usize = 4;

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

    /// The node nearest `x` (clamped to the axis).
    pub fn nearest(&self, x: f64) -> usize {
        (((x - self.min) / self.spacing()).round().max(0.0) as usize).min(self.nodes - 1)
    }

    /// `x` moved onto the axis.
    pub fn clamp(&self, x: f64) -> f64 {
        x.clamp(self.min, self.max)
    }
}

/// A grid over 3 or 4 axes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// The axes in storage order.
    pub axes: Vec<Axis>,
}

/// A point of the state space in a grid's coordinates (its first [`Grid::dim`] entries).
pub type Point = [f64; MAX_DIM];

/// A node index (its first [`Grid::dim`] entries).
pub type Node = [usize; MAX_DIM];

impl Grid {
    /// A grid from its axes; panics unless there are 1 to [`MAX_DIM`] of them.
    pub fn new(axes: Vec<Axis>) -> Self {
        assert!((1..=MAX_DIM).contains(&axes.len()), "a grid has 1 to {MAX_DIM} axes");
        Self { axes }
    }

    /// The number of axes.
    pub fn dim(&self) -> usize {
        self.axes.len()
    }

    /// Array shape, one entry per axis.
    pub fn shape(&self) -> Vec<usize> {
        self.axes.iter().map(|a| a.nodes).collect()
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.axes.iter().map(|a| a.nodes).product()
    }

    /// Whether the grid has no nodes (never, for a valid grid).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Node spacings.
    pub fn spacings(&self) -> Vec<f64> {
        self.axes.iter().map(Axis::spacing).collect()
    }

    /// The state at node `n` (its first `dim` entries are read).
    pub fn state(&self, n: &[usize]) -> Point {
        let mut s = [0.0; MAX_DIM];
        for (d, a) in self.axes.iter().enumerate() {
            s[d] = a.coordinate(n[d]);
        }
        s
    }

    /// Whether `s` lies in the grid's box.
    pub fn contains(&self, s: &[f64]) -> bool {
        self.axes.iter().zip(s).all(|(a, &x)| a.locate(x).is_some())
    }

    /// `s` moved to the nearest point of the grid's box.
    pub fn clamp(&self, s: &[f64]) -> Point {
        let mut c = [0.0; MAX_DIM];
        for (d, a) in self.axes.iter().enumerate() {
            c[d] = a.clamp(s[d]);
        }
        c
    }

    /// The node nearest `s` (clamped to the grid).
    pub fn nearest(&self, s: &[f64]) -> Node {
        let mut n = [0; MAX_DIM];
        for (d, a) in self.axes.iter().enumerate() {
            n[d] = a.nearest(s[d]);
        }
        n
    }

    /// Every node, in storage (C) order.
    pub fn nodes(&self) -> impl Iterator<Item = Node> + '_ {
        let shape = self.shape();
        (0..self.len()).map(move |flat| {
            let mut n = [0; MAX_DIM];
            let mut rest = flat;
            for d in (0..shape.len()).rev() {
                n[d] = rest % shape[d];
                rest /= shape[d];
            }
            n
        })
    }

    /// An array of `f(state)` over all nodes.
    pub fn map_states<T: Clone>(&self, f: impl Fn(&[f64]) -> T) -> ArrayD<T> {
        let dim = self.dim();
        let values: Vec<T> = self.nodes().map(|n| f(&self.state(&n)[..dim])).collect();
        ArrayD::from_shape_vec(IxDyn(&self.shape()), values).expect("one value per node")
    }

    /// Multilinear interpolation of `values` at `s`, or `None` outside the grid.
    ///
    /// Exact at nodes and for any function that is affine along each axis.
    pub fn interpolate(&self, values: ArrayViewD<'_, f32>, s: &[f64]) -> Option<f64> {
        debug_assert_eq!(values.shape(), &self.shape()[..]);
        self.interpolate_with(s, |n| f64::from(values[&n[..self.dim()]]))
    }

    /// Multilinear interpolation at `s` of the node values `node` gives, or `None` outside
    /// the grid (only the nodes of the cell holding `s` with a non-zero weight are asked).
    pub fn interpolate_with(&self, s: &[f64], node: impl Fn(&Node) -> f64) -> Option<f64> {
        let dim = self.dim();
        let mut cell = [(0usize, 0.0f64); MAX_DIM];
        for d in 0..dim {
            cell[d] = self.axes[d].locate(s[d])?;
        }
        let mut acc = 0.0;
        for corner in 0..1usize << dim {
            let mut w = 1.0;
            let mut n = [0; MAX_DIM];
            for d in 0..dim {
                let (i, t) = cell[d];
                let up = corner >> (dim - 1 - d) & 1 == 1;
                n[d] = i + usize::from(up);
                w *= if up { t } else { 1.0 - t };
            }
            if w != 0.0 {
                acc += w * node(&n);
            }
        }
        Some(acc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Grid {
        Grid::new(vec![Axis::new(-20.0, 40.0, 13), Axis::new(-10.0, 10.0, 9), Axis::new(-4.0, 4.0, 5)])
    }

    #[test]
    fn nodes_at_both_ends() {
        let a = Axis::new(-20.0, 40.0, 121);
        assert_eq!(a.spacing(), 0.5);
        assert_eq!(a.coordinate(0), -20.0);
        assert_eq!(a.coordinate(120), 40.0);
        assert_eq!((a.nearest(-30.0), a.nearest(0.3), a.nearest(99.0)), (0, 41, 120));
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
        for n in g.nodes() {
            let got = g.interpolate(v.view(), &g.state(&n)[..3]).unwrap();
            assert_eq!(got, f64::from(v[&n[..3]]));
        }
    }

    #[test]
    fn interpolation_is_exact_for_multilinear_functions_in_three_and_four_axes() {
        let g = grid();
        let f = |s: &[f64]| 0.5 * s[0] - 2.0 * s[1] + 0.25 * s[2] + 0.125 * s[0] * s[1] * s[2] / 16.0 + 3.0;
        let v = g.map_states(|s| f(s) as f32);
        for s in [[1.3, -7.7, 0.1], [39.9, 9.99, -3.99], [-20.0, 0.0, 4.0], [12.345, 3.21, -1.5]] {
            let got = g.interpolate(v.view(), &s).unwrap();
            assert!((got - f(&s)).abs() < 1e-4, "{s:?}: {got} vs {}", f(&s));
        }
        let g4 = Grid::new(vec![
            Axis::new(0.0, 4.0, 5),
            Axis::new(0.0, 3.0, 4),
            Axis::new(-1.0, 1.0, 3),
            Axis::new(0.0, 6.0, 4),
        ]);
        let f4 = |s: &[f64]| s[0] * s[3] - 0.5 * s[1] * s[2] + s[3] + 1.0;
        let v4 = g4.map_states(|s| f4(s) as f32);
        for s in [[0.3, 2.9, 0.1, 5.5], [3.99, 0.0, -1.0, 0.01], [2.5, 1.5, 0.5, 3.0]] {
            let got = g4.interpolate(v4.view(), &s).unwrap();
            assert!((got - f4(&s)).abs() < 1e-4, "{s:?}: {got} vs {}", f4(&s));
        }
        assert_eq!(g4.nodes().count(), 5 * 4 * 3 * 4);
        assert_eq!(g4.nodes().nth(1), Some([0, 0, 0, 1]));
    }

    #[test]
    fn outside_is_reported_not_clamped() {
        let g = grid();
        let v = g.map_states(|_| 1.0f32);
        assert!(g.interpolate(v.view(), &[40.5, 0.0, 0.0]).is_none());
        assert!(g.interpolate(v.view(), &[0.0, -10.5, 0.0]).is_none());
        assert!(g.interpolate(v.view(), &[0.0, 0.0, f64::NAN]).is_none());
        assert!(!g.contains(&[0.0, 0.0, 4.2]));
        assert_eq!(g.clamp(&[50.0, -11.0, 0.0])[..3], [40.0, -10.0, 0.0]);
    }
}
