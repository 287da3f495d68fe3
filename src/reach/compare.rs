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

/// [`extra_unsafe`] among the nodes whose relative state `(dx, dv, dy)` satisfies `keep` (a
/// slice, a region); bounds and centroid are over the relative state (in the game with
/// speed, `dv = v_c - v`).
pub fn extra_unsafe_where(a: &ValueFunction, b: &ValueFunction, keep: impl Fn([f64; 3]) -> bool) -> ExtraUnsafe {
    assert_eq!(a.grid(), b.grid(), "comparing value functions on different grids");
    let grid = a.grid();
    let (model, dim) = (a.model(), grid.dim());
    let mut nodes = 0usize;
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut sum = [0.0; 3];
    for ((n, &va), &vb) in grid.nodes().zip(a.values().iter()).zip(b.values().iter()) {
        let s = model.relative(&grid.state(&n)[..dim]);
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
        let grid = Grid::new(vec![Axis::new(0.0, 4.0, 5), Axis::new(0.0, 1.0, 2), Axis::new(0.0, 1.0, 2)]);
        let model = crate::reach::Model::Paper {
            vehicle: crate::reach::sets::InputBox {
                accel: Interval::new(-4.0, 2.0),
                lateral_velocity: Interval::new(-1.0, 1.0),
            },
        };
        let vf =
            |f: fn(&[f64]) -> f64| ValueFunction::new(grid.clone(), model, grid.map_states(|s| f(s) as f32), 1.0, 3.0);
        let (a, b) = (vf(|s| s[0] - 1.5), vf(|s| s[0] - 2.5));
        let d = extra_unsafe(&a, &b);
        assert_eq!(d.nodes, 4); // dx = 2 for all (dv, dy)
        assert_eq!(d.bounds.unwrap()[0], Interval::new(2.0, 2.0));
        assert_eq!(d.centroid.unwrap(), [2.0, 0.5, 0.5]);
        assert_eq!(extra_unsafe(&b, &a).nodes, 0);
    }
}
