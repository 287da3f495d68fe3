//! The paper's cyclist-vehicle game over `(dx, dv, dy)` as the solver sees it: one
//! disturbance box everywhere, or a box per node (docs/model.md section 1).

use super::boxes::{BoxCoefficients, DisturbanceField};
use super::{Dynamics, PlaneDynamics, gather, inverse, padded_planes};
use crate::reach::grid::Grid;
use crate::reach::sets::InputBox;

/// The order the solver runs the game's axes in: `(dv, dy, dx)`, the longest axis (`dx`)
/// last, so that fewer of the positions computed are ghosts (as the game with speed does).
pub const SOLVER_AXES: [usize; 3] = [1, 2, 0];

/// A state or costate in the solver's order, put in the grid's `(dx, dv, dy)`.
#[inline(always)]
fn grid_order(x: [f32; 3]) -> [f32; 3] {
    gather(x, const { inverse(SOLVER_AXES) })
}

/// Per-axis speeds in the grid's order, put in the solver's.
#[inline(always)]
fn solver_order(a: [f32; 3]) -> [f32; 3] {
    gather(a, SOLVER_AXES)
}

/// The cyclist-vehicle pursuit-evasion game: the vehicle's control box and the cyclist's
/// disturbance field.
#[derive(Clone, Debug, PartialEq)]
pub struct CyclistVehicleGame {
    /// The vehicle's control box.
    pub vehicle: InputBox,
    /// The cyclist's disturbance box per node.
    pub cyclist: DisturbanceField,
}

/// [`CyclistVehicleGame`] with one disturbance box, as the solver sees it (in the order
/// [`SOLVER_AXES`]).
#[derive(Clone, Copy, Debug)]
pub struct UniformGame {
    coefficients: BoxCoefficients,
}

impl Dynamics<3> for UniformGame {
    const AXES: [usize; 3] = SOLVER_AXES;
    type Plane<'a> = UniformGame;

    fn plane(&self, _p: usize) -> UniformGame {
        *self
    }
}

impl PlaneDynamics<3> for UniformGame {
    #[inline(always)]
    fn hamiltonian(&self, _q: usize, x: [f32; 3], p: [f32; 3]) -> f32 {
        self.coefficients.hamiltonian(grid_order(x), grid_order(p))
    }

    #[inline(always)]
    fn max_speeds(&self, _q: usize, x: [f32; 3]) -> [f32; 3] {
        solver_order(self.coefficients.max_speeds(grid_order(x)))
    }
}

/// [`CyclistVehicleGame`] with a box per node, as the solver sees it (in the order
/// [`SOLVER_AXES`]).
#[derive(Debug)]
pub struct PerNodeGame {
    table: Box<[BoxCoefficients; 256]>,
    /// Box index per plane position (ghost positions hold box 0), plane after plane.
    index: Vec<u8>,
    plane_len: usize,
}

/// One plane of a [`PerNodeGame`].
#[derive(Clone, Copy, Debug)]
pub struct PerNodePlane<'a> {
    table: &'a [BoxCoefficients; 256],
    index: &'a [u8],
}

impl Dynamics<3> for PerNodeGame {
    const AXES: [usize; 3] = SOLVER_AXES;
    type Plane<'a> = PerNodePlane<'a>;

    fn plane(&self, p: usize) -> PerNodePlane<'_> {
        PerNodePlane { table: &self.table, index: &self.index[p * self.plane_len..][..self.plane_len] }
    }
}

impl PlaneDynamics<3> for PerNodePlane<'_> {
    #[inline(always)]
    fn hamiltonian(&self, q: usize, x: [f32; 3], p: [f32; 3]) -> f32 {
        self.table[usize::from(self.index[q])].hamiltonian(grid_order(x), grid_order(p))
    }

    #[inline(always)]
    fn max_speeds(&self, q: usize, x: [f32; 3]) -> [f32; 3] {
        solver_order(self.table[usize::from(self.index[q])].max_speeds(grid_order(x)))
    }
}

/// The solver's view of a game: one of the two monomorphic forms.
#[derive(Debug)]
pub enum GameView {
    /// Same box everywhere.
    Uniform(UniformGame),
    /// A box per node.
    PerNode(PerNodeGame),
}

impl CyclistVehicleGame {
    /// The solver's view of the game; panics if a per-node field does not match `grid` or
    /// holds more than 256 boxes (both are construction errors, not input errors).
    pub fn view(&self, grid: &Grid) -> GameView {
        match &self.cyclist {
            DisturbanceField::Uniform(d) => {
                GameView::Uniform(UniformGame { coefficients: BoxCoefficients::new(&self.vehicle, d) })
            }
            DisturbanceField::PerNode { boxes, index } => {
                assert_eq!(index.shape(), &grid.shape()[..], "disturbance field shape differs from the grid");
                assert!(boxes.len() <= 256, "at most 256 distinct disturbance boxes");
                let mut table = Box::new([BoxCoefficients::default(); 256]);
                for (slot, b) in table.iter_mut().zip(boxes) {
                    *slot = BoxCoefficients::new(&self.vehicle, b);
                }
                let shape = grid.shape();
                let index = index.view().permuted_axes(ndarray::IxDyn(&SOLVER_AXES));
                let (padded, plane_len) = padded_planes(&index, &SOLVER_AXES.map(|a| shape[a]));
                GameView::PerNode(PerNodeGame { table, index: padded, plane_len })
            }
        }
    }

    /// The Hamiltonian at node `node` with state `s` and costate `p`, in f64 (for queries
    /// and tests; the solver uses the f32 row form).
    pub fn hamiltonian(&self, node: &[usize], s: [f64; 3], p: [f64; 3]) -> f64 {
        let (u, d) = (self.optimal_control(p), self.worst_disturbance(node, p));
        p[0] * s[1] + p[1] * (d[0] - u[0]) + p[2] * (d[1] - u[1])
    }

    /// The control `(a_v, w_v)` maximising `p . f`: brake when safety grows with `dv`
    /// (`p1 > 0`), move right when it grows with `dy` (`p2 > 0`).
    pub fn optimal_control(&self, p: [f64; 3]) -> [f64; 2] {
        [self.vehicle.accel.argmin_linear(p[1]), self.vehicle.lateral_velocity.argmin_linear(p[2])]
    }

    /// The cyclist's disturbance `(a_c, w_c)` minimising `p . f` at node `node`.
    pub fn worst_disturbance(&self, node: &[usize], p: [f64; 3]) -> [f64; 2] {
        let d = self.cyclist.at(node);
        [d.accel.argmin_linear(p[1]), d.lateral_velocity.argmin_linear(p[2])]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::sets::Interval;
    use crate::reach::sets::Region;

    fn boxes() -> (InputBox, InputBox) {
        (
            InputBox { accel: Interval::new(-4.0, 2.0), lateral_velocity: Interval::new(-1.0, 1.0) },
            InputBox { accel: Interval::new(-2.0, 1.0), lateral_velocity: Interval::new(-0.5, 0.5) },
        )
    }

    /// max over the control box's vertices of min over the disturbance box's vertices.
    fn brute_force_hamiltonian(u: &InputBox, d: &InputBox, s: [f64; 3], p: [f64; 3]) -> f64 {
        let mut best = f64::NEG_INFINITY;
        for a_v in [u.accel.lo, u.accel.hi] {
            for w_v in [u.lateral_velocity.lo, u.lateral_velocity.hi] {
                let mut worst = f64::INFINITY;
                for a_c in [d.accel.lo, d.accel.hi] {
                    for w_c in [d.lateral_velocity.lo, d.lateral_velocity.hi] {
                        worst = worst.min(p[0] * s[1] + p[1] * (a_c - a_v) + p[2] * (w_c - w_v));
                    }
                }
                best = best.max(worst);
            }
        }
        best
    }

    #[test]
    fn closed_form_hamiltonian_matches_brute_force() {
        let (u, d) = boxes();
        let c = BoxCoefficients::new(&u, &d);
        let game = CyclistVehicleGame { vehicle: u, cyclist: DisturbanceField::Uniform(d) };
        for p in [[1.0, 0.5, -0.3], [-0.2, -1.0, 0.7], [0.0, 0.0, 0.0], [0.3, 2.0, 1.0], [-1.0, -0.1, -2.0]] {
            let s = [5.0, -3.0, 1.0];
            let want = brute_force_hamiltonian(&u, &d, s, p);
            let got = c.hamiltonian(s.map(|x| x as f32), p.map(|x| x as f32));
            assert!((f64::from(got) - want).abs() < 1e-5, "p = {p:?}: {got} vs {want}");
            assert!((game.hamiltonian(&[0, 0, 0], s, p) - want).abs() < 1e-12);
        }
    }

    #[test]
    fn max_speeds_bound_every_vertex() {
        let (u, d) = boxes();
        let c = BoxCoefficients::new(&u, &d);
        let [_, sv, sy] = c.max_speeds([0.0, -7.0, 0.0]);
        assert_eq!(sv, 5.0); // a_c = 1, a_v = -4
        assert_eq!(sy, 1.5); // w_c = 0.5, w_v = -1
        assert_eq!(c.max_speeds([0.0, -7.0, 0.0])[0], 7.0);
    }

    #[test]
    fn optimal_control_is_bang_bang_by_gradient_sign() {
        let (u, d) = boxes();
        let game = CyclistVehicleGame { vehicle: u, cyclist: DisturbanceField::Uniform(d) };
        // Safety grows with dv (cyclist pulling away): brake hardest.
        assert_eq!(game.optimal_control([0.0, 1.0, 0.0])[0], -4.0);
        assert_eq!(game.optimal_control([0.0, -1.0, 0.0])[0], 2.0);
        // Safety grows with dy (cyclist further left): move right (negative w_v).
        assert_eq!(game.optimal_control([0.0, 0.0, 1.0])[1], -1.0);
        assert_eq!(game.worst_disturbance(&[0, 0, 0], [0.0, 1.0, -1.0]), [-2.0, 0.5]);
    }

    #[test]
    fn field_from_regions_marks_nodes_inside() {
        use crate::reach::grid::Axis;
        let (_, d) = boxes();
        let startled = InputBox { accel: Interval::new(-5.0, 1.5), lateral_velocity: Interval::new(-1.2, 1.2) };
        let grid = Grid::new(vec![Axis::new(-10.0, 10.0, 21), Axis::new(-1.0, 1.0, 3), Axis::new(-2.0, 2.0, 5)]);
        let region = Region { bounds: [Some(Interval::new(-2.0, 2.0)), None, None] };
        let field = DisturbanceField::from_regions(&grid, |s| [s[0], s[1], s[2]], d, startled, &[region]);
        assert_eq!(field.at(&[10, 0, 0]), &startled);
        assert_eq!(field.at(&[0, 0, 0]), &d);
        assert!((field.non_first_fraction() - 5.0 / 21.0).abs() < 1e-12);
    }
}
