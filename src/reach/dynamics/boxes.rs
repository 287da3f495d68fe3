//! The cyclist's disturbance boxes: the coefficients one box gives the Hamiltonian, and the
//! field of boxes over the grid (docs/model.md section 1).

use ndarray::ArrayD;

use crate::reach::grid::Grid;
use crate::reach::sets::{InputBox, Region};

/// The game's constants for one disturbance box, in the form the inner loop uses.
///
/// Along `dv` the Hamiltonian term is `max_{a_v} min_{a_c} p1 (a_c - a_v)`, which is
/// `p1 (a_c_lo - a_v_lo)` when `p1 >= 0` and `p1 (a_c_hi - a_v_hi)` otherwise; likewise
/// along `dy` with the lateral velocities.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BoxCoefficients {
    dv_pos: f32,
    dv_neg: f32,
    dy_pos: f32,
    dy_neg: f32,
    dv_speed: f32,
    dy_speed: f32,
}

impl BoxCoefficients {
    /// The coefficients of the game with vehicle box `u` and cyclist box `d`.
    pub fn new(u: &InputBox, d: &InputBox) -> Self {
        let (a_v, w_v, a_c, w_c) = (u.accel, u.lateral_velocity, d.accel, d.lateral_velocity);
        Self {
            dv_pos: (a_c.lo - a_v.lo) as f32,
            dv_neg: (a_c.hi - a_v.hi) as f32,
            dy_pos: (w_c.lo - w_v.lo) as f32,
            dy_neg: (w_c.hi - w_v.hi) as f32,
            dv_speed: (a_c.hi - a_v.lo).abs().max((a_c.lo - a_v.hi).abs()) as f32,
            dy_speed: (w_c.hi - w_v.lo).abs().max((w_c.lo - w_v.hi).abs()) as f32,
        }
    }

    #[inline(always)]
    pub(super) fn hamiltonian(&self, x: [f32; 3], p: [f32; 3]) -> f32 {
        let dv_term = p[1] * if p[1] >= 0.0 { self.dv_pos } else { self.dv_neg };
        let dy_term = p[2] * if p[2] >= 0.0 { self.dy_pos } else { self.dy_neg };
        p[0] * x[1] + dv_term + dy_term
    }

    #[inline(always)]
    pub(super) fn max_speeds(&self, x: [f32; 3]) -> [f32; 3] {
        [x[1].abs(), self.dv_speed, self.dy_speed]
    }
}

/// Where the cyclist's disturbance box varies over the grid.
#[derive(Clone, Debug, PartialEq)]
pub enum DisturbanceField {
    /// The same box at every node.
    Uniform(InputBox),
    /// Box `boxes[index[node]]` at each node (at most 256 boxes).
    PerNode {
        /// The distinct boxes.
        boxes: Vec<InputBox>,
        /// Index into `boxes` per node, shaped like the grid.
        index: ArrayD<u8>,
    },
}

impl DisturbanceField {
    /// `startled` inside any of `regions` (judged at the node's relative state, which
    /// `relative` gives from its coordinates), `nominal` elsewhere.
    pub fn from_regions(
        grid: &Grid,
        relative: impl Fn(&[f64]) -> [f64; 3],
        nominal: InputBox,
        startled: InputBox,
        regions: &[Region],
    ) -> Self {
        let index = grid.map_states(|s| {
            let r = relative(s);
            u8::from(regions.iter().any(|region| region.contains(r)))
        });
        Self::PerNode { boxes: vec![nominal, startled], index }
    }

    /// The box at node `node` (its first `dim` entries are read).
    pub fn at(&self, node: &[usize]) -> &InputBox {
        match self {
            Self::Uniform(b) => b,
            Self::PerNode { boxes, index } => &boxes[usize::from(index[&node[..index.ndim()]])],
        }
    }

    /// Fraction of nodes whose box is not the first box (for the per-node field: the
    /// startled fraction when built by [`DisturbanceField::from_regions`]).
    pub fn non_first_fraction(&self) -> f64 {
        match self {
            Self::Uniform(_) => 0.0,
            Self::PerNode { index, .. } => index.iter().filter(|&&i| i != 0).count() as f64 / index.len().max(1) as f64,
        }
    }
}
