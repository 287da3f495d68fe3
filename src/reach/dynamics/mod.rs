//! Dynamics handed to the solver, and the cyclist-vehicle game.
//!
//! The solver only sees [`Dynamics`]: per row of nodes, the Hamiltonian
//! `H(s, p) = max_u min_d p . f(s, u, d)` and the per-axis maximum speeds `max |f_i|` that set
//! the Lax-Friedrichs dissipation and the CFL step. The cyclist-vehicle game of docs/model.md
//! section 1 implements it with a disturbance box that may differ per node; where the boxes
//! come from (a uniform box, configured regions, a learned comfort map) is decided by the
//! caller.
//!
//! Relative state `s = (dx, dv, dy)`, control `u = (a_v, w_v)`, disturbance `d = (a_c, w_c)`:
//!
//! ```text
//! d/dt (dx, dv, dy) = (dv, a_c - a_v, w_c - w_v)
//! ```

mod boxes;
mod game;

pub use boxes::{BoxCoefficients, DisturbanceField};
pub use game::{CyclistVehicleGame, GameView, PerNodeGame, PerNodePlane, UniformGame};

use super::boundary::GHOSTS;

/// What the solver needs of a problem's dynamics, one plane of nodes `(i, ., .)` at a time.
pub trait Dynamics: Sync {
    /// The dynamics on one plane of nodes.
    type Plane<'a>: PlaneDynamics
    where
        Self: 'a;

    /// The plane of nodes `(i, j, k)` for all `j`, `k`.
    fn plane(&self, i: usize) -> Self::Plane<'_>;
}

/// Dynamics on one plane of nodes.
///
/// Positions are numbered along the plane's padded rows,
/// `q = j * (n_dy + 2 * GHOSTS) + GHOSTS + k` (see [`plane_position`]); the solver also asks
/// at ghost positions (`k` outside the grid) and discards those answers, which must merely
/// be finite.
pub trait PlaneDynamics {
    /// `H(s, p) = max_u min_d p . f(s, u, d)` at position `q` with state `x`.
    fn hamiltonian(&self, q: usize, x: [f32; 3], p: [f32; 3]) -> f32;
    /// `max_{u, d} |f_i(s, u, d)|` for each axis `i` at position `q` with state `x`.
    fn max_speeds(&self, q: usize, x: [f32; 3]) -> [f32; 3];
}

/// The position of node `(., j, k)` in a plane of [`PlaneDynamics`] for a grid whose last
/// axis has `n2` nodes.
#[inline(always)]
pub fn plane_position(j: usize, k: usize, n2: usize) -> usize {
    j * (n2 + 2 * GHOSTS) + GHOSTS + k
}
