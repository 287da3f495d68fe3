//! What a comfort map does (docs/model.md section 3): the startled share of the interaction zone, of
//! the grid and of the observed states, and how much of the zone the training data support.

use ndarray::{ArrayD, ArrayViewD, IxDyn};
use serde::{Deserialize, Serialize};

use crate::reach::grid::{Grid, Point};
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
    /// Measures the map `startled` (1 = startled per node) on `grid`, whose nodes' relative
    /// states `relative` gives, with the interaction `zone`, the `observed` states of every
    /// split and the `training` states (both in the grid's coordinates; the training states
    /// with their mirror images in `dy` already among them).
    pub fn measure(
        grid: &Grid,
        relative: impl Fn(&[f64]) -> [f64; 3],
        startled: ArrayViewD<'_, u8>,
        zone: &Region,
        observed: &[Point],
        training: &[Point],
    ) -> Self {
        let dim = grid.dim();
        let mut zone_nodes = 0;
        let mut startled_nodes = 0;
        let mut startled_outside_zone = 0;
        let in_zone = grid.map_states(|s| zone.contains(relative(s)));
        for (&b, &z) in startled.iter().zip(in_zone.iter()) {
            zone_nodes += usize::from(z);
            startled_nodes += usize::from(b != 0);
            startled_outside_zone += usize::from(b != 0 && !z);
        }
        let observed_startled = observed
            .iter()
            .filter(|s| grid.contains(&s[..dim]) && startled[&grid.nearest(&s[..dim])[..dim]] != 0)
            .count();
        let observed_off_grid = observed.iter().filter(|s| !grid.contains(&s[..dim])).count();
        let mut supported = ArrayD::<bool>::from_elem(IxDyn(&grid.shape()), false);
        for s in training {
            let cells: Option<Vec<(usize, f64)>> = (0..dim).map(|d| grid.axes[d].locate(s[d])).collect();
            if let Some(cells) = cells {
                for corner in 0..1usize << dim {
                    let n: Vec<usize> = (0..dim).map(|d| cells[d].0 + ((corner >> d) & 1)).collect();
                    supported[&n[..]] = true;
                }
            }
        }
        let zone_supported = supported.iter().zip(in_zone.iter()).filter(|(s, z)| **s && **z).count();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::grid::Axis;
    use crate::reach::sets::Interval;

    #[test]
    fn shares_of_zone_grid_observed_and_support() {
        // dx -4..4 (9 nodes), dv -1..1 (3), dy -2..2 (5): 135 nodes.
        let grid = Grid::new(vec![Axis::new(-4.0, 4.0, 9), Axis::new(-1.0, 1.0, 3), Axis::new(-2.0, 2.0, 5)]);
        let zone = Region { bounds: [Some(Interval::new(-1.0, 1.0)), None, Some(Interval::new(-1.0, 1.0))] };
        let relative = |s: &[f64]| [s[0], s[1], s[2]];
        // Startled: the zone's nodes with dv = 1 (3 x 1 x 3 = 9 nodes).
        let startled = grid.map_states(|s| u8::from(zone.contains(relative(s)) && s[1] == 1.0));
        let observed = [[0.1, 0.9, 0.2, 0.0], [3.0, 0.0, 0.0, 0.0], [0.0, 1.0, -0.4, 0.0], [9.0, 0.0, 0.0, 0.0]];
        // One training state at a node and its mirror: the cells' 8 corners each (4 shared).
        let training = [[0.0, 0.0, 0.5, 0.0], [0.0, 0.0, -0.5, 0.0]];
        let r = ComfortMapReport::measure(&grid, relative, startled.view(), &zone, &observed, &training);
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
