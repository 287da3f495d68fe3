//! What a comfort map does (docs/model.md section 3): the startled share of the interaction zone, of
//! the grid and of the observed states, and how much of the zone the training data support.

use ndarray::{Array3, ArrayView3};
use serde::{Deserialize, Serialize};

use super::features::Sample;
use crate::reach::grid::Grid;
use crate::reach::sets::Region;

/// The comfort map's figures.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComfortMapReport {
    /// Nodes of the grid.
    pub grid_nodes: usize,
    /// Nodes in the interaction zone.
    pub zone_nodes: usize,
    /// Nodes with the startled box.
    pub startled_nodes: usize,
    /// Startled nodes outside the zone (zero for a learned map).
    pub startled_outside_zone: usize,
    /// Observed states (of every split) measured.
    pub observed_states: usize,
    /// Observed states whose nearest node has the startled box.
    pub observed_startled: usize,
    /// Observed states off the grid (never startled: the zone lies inside the grid).
    #[serde(default)]
    pub observed_off_grid: usize,
    /// Zone nodes with an observed training state (or its mirror image) within one grid
    /// spacing on every axis: the part of the zone the data support.
    pub zone_supported: usize,
}

impl ComfortMapReport {
    /// Measures the map `startled` (1 = startled per node) on `grid`, with the interaction
    /// `zone`, the `observed` states of every split and the `training` states.
    pub fn measure(
        grid: &Grid,
        startled: ArrayView3<'_, u8>,
        zone: &Region,
        observed: &[Sample],
        training: &[Sample],
    ) -> Self {
        let shape = grid.shape();
        let mut zone_nodes = 0;
        let mut startled_nodes = 0;
        let mut startled_outside_zone = 0;
        let mut in_zone = Array3::<bool>::from_elem((shape[0], shape[1], shape[2]), false);
        for ((i, j, k), &b) in startled.indexed_iter() {
            let z = zone.contains(grid.state([i, j, k]));
            in_zone[[i, j, k]] = z;
            zone_nodes += usize::from(z);
            startled_nodes += usize::from(b != 0);
            startled_outside_zone += usize::from(b != 0 && !z);
        }
        let observed_startled =
            observed.iter().filter(|s| nearest_node(grid, s).is_some_and(|n| startled[n] != 0)).count();
        let observed_off_grid = observed.iter().filter(|s| nearest_node(grid, s).is_none()).count();
        let mut supported = Array3::<bool>::from_elem((shape[0], shape[1], shape[2]), false);
        for s in training {
            for dy in [s[2], -s[2]] {
                let locs: Option<Vec<(usize, f64)>> =
                    (0..3).map(|d| grid.axes[d].locate(f64::from([s[0], s[1], dy][d]))).collect();
                if let Some(l) = locs {
                    for corner in 0..8 {
                        let n = [l[0].0 + (corner & 1), l[1].0 + ((corner >> 1) & 1), l[2].0 + ((corner >> 2) & 1)];
                        supported[n] = true;
                    }
                }
            }
        }
        let zone_supported = supported.iter().zip(&in_zone).filter(|(s, z)| **s && **z).count();
        Self {
            grid_nodes: grid.len(),
            zone_nodes,
            startled_nodes,
            startled_outside_zone,
            observed_states: observed.len(),
            observed_startled,
            observed_off_grid,
            zone_supported,
        }
    }

    /// Startled share of the zone's nodes.
    pub fn startled_share_of_zone(&self) -> f64 {
        (self.startled_nodes - self.startled_outside_zone) as f64 / self.zone_nodes.max(1) as f64
    }

    /// Startled share of the grid's nodes.
    pub fn startled_share_of_grid(&self) -> f64 {
        self.startled_nodes as f64 / self.grid_nodes.max(1) as f64
    }

    /// The zone's share of the grid.
    pub fn zone_share_of_grid(&self) -> f64 {
        self.zone_nodes as f64 / self.grid_nodes.max(1) as f64
    }

    /// Startled share of the observed states.
    pub fn startled_share_of_observed(&self) -> f64 {
        self.observed_startled as f64 / self.observed_states.max(1) as f64
    }

    /// Share of the zone's nodes the training data support.
    pub fn supported_share_of_zone(&self) -> f64 {
        self.zone_supported as f64 / self.zone_nodes.max(1) as f64
    }
}

/// The grid node nearest to a sample's `(dx, dv, dy)`, or `None` off the grid.
fn nearest_node(grid: &Grid, s: &Sample) -> Option<[usize; 3]> {
    let mut n = [0; 3];
    for d in 0..3 {
        let (i, t) = grid.axes[d].locate(f64::from(s[d]))?;
        n[d] = i + usize::from(t >= 0.5);
    }
    Some(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::grid::Axis;
    use crate::reach::sets::Interval;

    #[test]
    fn shares_of_zone_grid_observed_and_support() {
        // dx -4..4 (9 nodes), dv -1..1 (3), dy -2..2 (5): 135 nodes.
        let grid = Grid::new([Axis::new(-4.0, 4.0, 9), Axis::new(-1.0, 1.0, 3), Axis::new(-2.0, 2.0, 5)]);
        let zone = Region { bounds: [Some(Interval::new(-1.0, 1.0)), None, Some(Interval::new(-1.0, 1.0))] };
        // Startled: the zone's nodes with dv = 1 (3 x 1 x 3 = 9 nodes).
        let startled = Array3::from_shape_fn((9, 3, 5), |(i, j, k)| {
            let s = grid.state([i, j, k]);
            u8::from(zone.contains(s) && s[1] == 1.0)
        });
        let observed = [[0.1, 0.9, 0.2, 0.0], [3.0, 0.0, 0.0, 0.0], [0.0, 1.0, -0.4, 0.0], [9.0, 0.0, 0.0, 0.0]];
        // One training state at a node: its cell's 8 corners, and its mirror's 8 (4 shared).
        let training = [[0.0, 0.0, 0.5, 0.0]];
        let r = ComfortMapReport::measure(&grid, startled.view(), &zone, &observed, &training);
        assert_eq!((r.grid_nodes, r.zone_nodes, r.startled_nodes, r.startled_outside_zone), (135, 27, 9, 0));
        assert!((r.startled_share_of_zone() - 9.0 / 27.0).abs() < 1e-12);
        assert!((r.startled_share_of_grid() - 9.0 / 135.0).abs() < 1e-12);
        // Two of four observed states are nearest a startled node; one is off the grid.
        assert_eq!((r.observed_states, r.observed_startled, r.observed_off_grid), (4, 2, 1));
        // dy = 0.5 lies in the cell [0, 1] and its mirror in [-1, 0]: nodes dx {0, 1},
        // dv {0, 1}, dy {-1, 0, 1}: 12 nodes, all in the zone.
        assert_eq!(r.zone_supported, 12);
    }
}
