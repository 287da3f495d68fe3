//! Dynamics handed to the solver, and the cyclist-vehicle games.
//!
//! The solver only sees [`Dynamics`]: per plane of nodes, the Hamiltonian
//! `H(s, p) = max_u min_d p . f(s, u, d)` and the per-axis maximum speeds `max |f_i|` that set
//! the Lax-Friedrichs dissipation and the CFL step. Two games implement it, each with a
//! disturbance box that may differ per node (where the boxes come from, a uniform box,
//! configured regions or a learned comfort map, is decided by the caller):
//!
//! - the paper's, over `s = (dx, dv, dy)` (docs/model.md section 1, [`game`]):
//!   `d/dt (dx, dv, dy) = (dv, a_c - a_v, w_c - w_v)`;
//! - the one the vehicle can play, over `s = (dx, v_c, dy, v)` with the vehicle's speed and
//!   yaw angle (docs/model.md section 7, [`speed`]):
//!   `d/dt (dx, v_c, dy, v) = (v_c - v cos psi, a_c, w_c - v sin psi, a_v)`, both speeds kept
//!   in their intervals.

mod boxes;
mod game;
pub mod speed;

pub use boxes::{BoxCoefficients, DisturbanceField};
pub use game::{CyclistVehicleGame, GameView, PerNodeGame, PerNodePlane, UniformGame};
pub use speed::{SpeedGame, SpeedGameView};

use super::boundary::GHOSTS;

/// What the solver needs of a problem's dynamics over `N` axes, one plane of nodes at a time
/// (a plane: fixed interior indices of the first `N - 2` solver axes, every node of the last
/// two).
///
/// The solver may run the grid's axes in another order than the grid stores them: solver
/// axis `i` is grid axis [`Dynamics::AXES`]`[i]`. Planes and positions are numbered in the
/// solver's order, and states, costates and speeds are handed over in it. A long last axis
/// wastes less: every row of the last axis carries `2 * GHOSTS` ghost positions that the
/// inner loop computes and discards (docs/architecture.md, "A new game").
pub trait Dynamics<const N: usize>: Sync {
    /// The grid axis of each solver axis (a permutation; the grid's own order by default).
    const AXES: [usize; N] = identity();

    /// The dynamics on one plane of nodes.
    type Plane<'a>: PlaneDynamics<N>
    where
        Self: 'a;

    /// Plane `p`: the `p`-th in C order of the first `N - 2` axes' interior indices.
    fn plane(&self, p: usize) -> Self::Plane<'_>;
}

/// `[0, 1, ..., N - 1]`.
pub const fn identity<const N: usize>() -> [usize; N] {
    let mut axes = [0; N];
    let mut i = 0;
    while i < N {
        axes[i] = i;
        i += 1;
    }
    axes
}

/// The inverse of the permutation `axes`: grid axis `k` is solver axis `inverse(axes)[k]`.
pub const fn inverse<const N: usize>(axes: [usize; N]) -> [usize; N] {
    let mut inv = [0; N];
    let mut i = 0;
    while i < N {
        inv[axes[i]] = i;
        i += 1;
    }
    inv
}

/// `[x[at[0]], x[at[1]], ...]`, written out so that with `at` a constant it compiles to
/// register moves in the solver's vectorised loop: `gather(x, inverse(AXES))` puts a
/// solver-order state in the grid's order, `gather(a, AXES)` grid-order speeds in the
/// solver's.
#[inline(always)]
pub fn gather<const N: usize>(x: [f32; N], at: [usize; N]) -> [f32; N] {
    let mut y = [0.0; N];
    y[0] = x[at[0]];
    y[1] = x[at[1]];
    y[2] = x[at[2]];
    if N == 4 {
        y[3] = x[at[3]];
    }
    y
}

/// Dynamics on one plane of nodes.
///
/// Positions are numbered along the plane's padded rows of the last axis,
/// `q = j * (n_last + 2 * GHOSTS) + GHOSTS + k` for node `j` of axis `N - 2` and `k` of the
/// last (see [`plane_position`]); the solver also asks at ghost positions (`k` outside the
/// grid) and discards those answers, which must merely be finite.
pub trait PlaneDynamics<const N: usize> {
    /// `H(s, p) = max_u min_d p . f(s, u, d)` at position `q` with state `x`.
    fn hamiltonian(&self, q: usize, x: [f32; N], p: [f32; N]) -> f32;
    /// `max_{u, d} |f_i(s, u, d)|` for each axis `i` at position `q` with state `x`.
    fn max_speeds(&self, q: usize, x: [f32; N]) -> [f32; N];
}

/// The position of node `j` of the second-to-last axis and `k` of the last in a plane of
/// [`PlaneDynamics`], for a grid whose last axis has `n_last` nodes.
#[inline(always)]
pub fn plane_position(j: usize, k: usize, n_last: usize) -> usize {
    j * (n_last + 2 * GHOSTS) + GHOSTS + k
}

/// A per-node box index laid out plane by plane as [`PlaneDynamics`] numbers positions
/// (ghost positions hold box 0), for a field of `shape` (`index` and `shape` in the solver's
/// axis order).
pub(crate) fn padded_planes(index: &ndarray::ArrayViewD<'_, u8>, shape: &[usize]) -> (Vec<u8>, usize) {
    let n = shape.len();
    let (rows, last) = (shape[n - 2], shape[n - 1]);
    let plane_len = rows * (last + 2 * GHOSTS);
    let planes: usize = shape[..n - 2].iter().product();
    let mut padded = vec![0u8; planes * plane_len];
    for (idx, &b) in index.indexed_iter() {
        let mut p = 0;
        for d in 0..n - 2 {
            p = p * shape[d] + idx[d];
        }
        padded[p * plane_len + plane_position(idx[n - 2], idx[n - 1], last)] = b;
    }
    (padded, plane_len)
}
