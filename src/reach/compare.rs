//! Comparing the unsafe sets of two value functions on the same grid.

use super::sets::Interval;
use super::value::ValueFunction;

/// Where `V_b <= 0 < V_a`: unsafe for `b` but safe for `a`.
#[derive(Clone, Debug, PartialEq)]
pub struct ExtraUnsafe {
    /// Number of such nodes.
    pub nodes: usize,
    /// Their fraction of all nodes.
    pub fraction: f64,
    /// Bounding box over `(dx, dv, dy)`, if any.
    pub bounds: Option<[Interval; 3]>,
    /// Mean state of those nodes, if any.
    pub centroid: Option<[f64; 3]>,
}

/// The nodes unsafe under `b` and safe under `a`; panics if the grids differ.
pub fn extra_unsafe(a: &ValueFunction, b: &ValueFunction) -> ExtraUnsafe {
    extra_unsafe_where(a, b, |_| true)
}

/// [`extra_unsafe`] among the nodes whose state satisfies `keep` (a slice, a region).
pub fn extra_unsafe_where(a: &ValueFunction, b: &ValueFunction, keep: impl Fn([f64; 3]) -> bool) -> ExtraUnsafe {
    assert_eq!(a.grid(), b.grid(), "comparing value functions on different grids");
    let grid = a.grid();
    let mut nodes = 0usize;
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut sum = [0.0; 3];
    for ((idx, &va), &vb) in a.values().indexed_iter().zip(b.values().iter()) {
        let s = grid.state([idx.0, idx.1, idx.2]);
        if vb <= 0.0 && va > 0.0 && keep(s) {
            nodes += 1;
            for d in 0..3 {
                lo[d] = lo[d].min(s[d]);
                hi[d] = hi[d].max(s[d]);
                sum[d] += s[d];
            }
        }
    }
    let any = nodes > 0;
    ExtraUnsafe {
        nodes,
        fraction: nodes as f64 / grid.len() as f64,
        bounds: any.then(|| [0, 1, 2].map(|d| Interval::new(lo[d], hi[d]))),
        centroid: any.then(|| sum.map(|s| s / nodes as f64)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::grid::{Axis, Grid};

    #[test]
    fn counts_and_bounds_the_difference() {
        let grid = Grid::new([Axis::new(0.0, 4.0, 5), Axis::new(0.0, 1.0, 2), Axis::new(0.0, 1.0, 2)]);
        let a = ValueFunction::new(grid, grid.map_states(|s| (s[0] - 1.5) as f32), 1.0);
        let b = ValueFunction::new(grid, grid.map_states(|s| (s[0] - 2.5) as f32), 1.0);
        let d = extra_unsafe(&a, &b);
        assert_eq!(d.nodes, 4); // dx = 2 for all (dv, dy)
        assert_eq!(d.bounds.unwrap()[0], Interval::new(2.0, 2.0));
        assert_eq!(d.centroid.unwrap(), [2.0, 0.5, 0.5]);
        assert_eq!(extra_unsafe(&b, &a).nodes, 0);
    }
}
