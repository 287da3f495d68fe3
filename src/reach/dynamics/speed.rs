//! The game the vehicle can play (docs/model.md section 7): the state `s = (dx, v_c, dy, v)`
//! holds the cyclist's speed `v_c` and the vehicle's speed `v`; the vehicle controls its
//! acceleration `a_v` and its yaw angle `psi`, so its lateral speed is `v sin(psi)`:
//!
//! ```text
//! d/dt (dx, v_c, dy, v) = (v_c - v cos psi, a_c, w_c - v sin psi, a_v)
//! ```
//!
//! Both speeds stay in their intervals: `a_v >= 0` at `v = 0` and `<= 0` at the top speed,
//! `a_c >= 0` at `v_c = 0` and `<= 0` at the cyclist's top speed (the edges of the grid's box,
//! where the dynamics saturate). The Hamiltonian is in closed form: the acceleration switches
//! on the sign of `p_v`, the cyclist's inputs on those of `p_vc` and `p_dy`, and the yaw term
//! `max_psi -v (p_dx cos psi + p_dy sin psi)` is `v |(p_dx, p_dy)|` when the unconstrained
//! maximiser (`(cos psi, sin psi)` along `-(p_dx, p_dy)`) lies within `[-max_yaw, max_yaw]`
//! (then `p_dx < 0`), else its value at the end `psi = -max_yaw sgn(p_dy)`.

use super::boxes::DisturbanceField;
use super::{Dynamics, PlaneDynamics, gather, inverse, padded_planes};
use crate::reach::grid::Grid;
use crate::reach::sets::{InputBox, Interval};

/// The order the solver runs the game's axes in: `(v_c, v, dy, dx)`. The last axis is the
/// longest (`dx`, 121 nodes on the default grid, against `v`'s 21), so that the ghost
/// positions of each row are 5 % of those computed rather than 22 %; `v_c` and `v` are fixed
/// on each plane.
pub const SOLVER_AXES: [usize; 4] = [1, 3, 2, 0];

/// A state or costate in the solver's order, put in the grid's `(dx, v_c, dy, v)`.
#[inline(always)]
fn grid_order(x: [f32; 4]) -> [f32; 4] {
    gather(x, const { inverse(SOLVER_AXES) })
}

/// Per-axis speeds in the grid's order, put in the solver's.
#[inline(always)]
fn solver_order(a: [f32; 4]) -> [f32; 4] {
    gather(a, SOLVER_AXES)
}

/// How close to an end of a speed interval counts as at it [m/s] (the end nodes, up to
/// rounding).
const AT_END: f32 = 1e-3;

/// One step of `dt` [s] at constant acceleration `accel` [m/s^2] from speed `v0` [m/s], the
/// speed kept in `[0, max_speed]`: it changes until it reaches the end it heads for and stays
/// there for the rest of the step. The distance travelled [m] and the speed at the end: the
/// exact integral of `d/dt (x, v) = (v, a)` with the speed saturated, as the game with speed
/// models both the vehicle and the cyclist (and the simulator moves them).
pub fn saturated_step(v0: f64, accel: f64, dt: f64, max_speed: f64) -> (f64, f64) {
    let v0 = v0.clamp(0.0, max_speed);
    let end = if accel < 0.0 { 0.0 } else { max_speed };
    // How long the speed changes before it reaches that end.
    let moving = if accel == 0.0 { dt } else { ((end - v0) / accel).clamp(0.0, dt) };
    let v = v0 + accel * moving;
    (v0 * moving + 0.5 * accel * moving * moving + v * (dt - moving), v)
}

/// The vehicle of the game: what the simulator's vehicle can do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedVehicle {
    /// Longitudinal acceleration `a_v` [m/s^2].
    pub accel: Interval,
    /// Largest yaw angle [rad].
    pub max_yaw: f64,
    /// Top speed [m/s] (the speed stays in `[0, max_speed]`).
    pub max_speed: f64,
}

impl SpeedVehicle {
    /// The acceleration interval at speed `v` (saturated at the ends).
    pub fn accel_at(&self, v: f64) -> Interval {
        let lo = if v <= f64::from(AT_END) { self.accel.lo.max(0.0) } else { self.accel.lo };
        let hi = if v >= self.max_speed - f64::from(AT_END) { self.accel.hi.min(0.0) } else { self.accel.hi };
        Interval { lo, hi }
    }

    /// The yaw angle maximising `-(p_dx cos psi + p_dy sin psi)` over `[-max_yaw, max_yaw]`.
    pub fn optimal_yaw(&self, p_dx: f64, p_dy: f64) -> f64 {
        let m = self.max_yaw;
        let r = p_dx.hypot(p_dy);
        if p_dx < 0.0 && p_dy.abs() <= r * m.sin() {
            (-p_dy).atan2(-p_dx)
        } else if p_dy > 0.0 {
            -m
        } else {
            m
        }
    }

    /// The HJ optimal safe control `(a_v [m/s^2], psi [rad])` at speed `v` for costate `p` over
    /// `(dx, v_c, dy, v)`: the acceleration by the sign of `p_v`, the yaw by the closed form.
    pub fn optimal_control(&self, v: f64, p: [f64; 4]) -> [f64; 2] {
        [self.accel_at(v).argmax_linear(p[3]), self.optimal_yaw(p[0], p[2])]
    }
}

/// The cyclist's acceleration interval of box `b` at speed `vc` below `vc_max` (saturated at
/// the ends).
pub fn cyclist_accel_at(b: &InputBox, vc: f64, vc_max: f64) -> Interval {
    let lo = if vc <= f64::from(AT_END) { b.accel.lo.max(0.0) } else { b.accel.lo };
    let hi = if vc >= vc_max - f64::from(AT_END) { b.accel.hi.min(0.0) } else { b.accel.hi };
    Interval { lo, hi }
}

/// The cyclist's input `(a_c, w_c)` in box `b` at speed `vc` (below `vc_max`) minimising
/// `p . f` for costate `p` over `(dx, v_c, dy, v)`.
pub fn worst_cyclist(b: &InputBox, vc: f64, vc_max: f64, p: [f64; 4]) -> [f64; 2] {
    [cyclist_accel_at(b, vc, vc_max).argmin_linear(p[1]), b.lateral_velocity.argmin_linear(p[2])]
}

/// The game: the vehicle, the cyclist's top speed and its disturbance box per node.
#[derive(Clone, Debug, PartialEq)]
pub struct SpeedGame {
    /// The vehicle.
    pub vehicle: SpeedVehicle,
    /// The cyclist's top speed [m/s] (its speed stays in `[0, cyclist_max_speed]`).
    pub cyclist_max_speed: f64,
    /// The cyclist's box `(a_c, w_c)` per node.
    pub cyclist: DisturbanceField,
}

/// The game's constants in the inner loop's form (f32).
#[derive(Clone, Copy, Debug, Default)]
struct Vehicle {
    a_lo: f32,
    a_hi: f32,
    cos_m: f32,
    sin_m: f32,
    v_max: f32,
    vc_max: f32,
}

/// One cyclist box in the inner loop's form.
#[derive(Clone, Copy, Debug, Default)]
pub struct CyclistCoefficients {
    a_lo: f32,
    a_hi: f32,
    w_lo: f32,
    w_hi: f32,
}

impl CyclistCoefficients {
    fn new(b: &InputBox) -> Self {
        Self {
            a_lo: b.accel.lo as f32,
            a_hi: b.accel.hi as f32,
            w_lo: b.lateral_velocity.lo as f32,
            w_hi: b.lateral_velocity.hi as f32,
        }
    }
}

impl Vehicle {
    /// The acceleration interval at speed `v`: no braking at rest, none faster at the top.
    #[inline(always)]
    fn accel(&self, v: f32) -> (f32, f32) {
        let lo = if v <= AT_END { self.a_lo.max(0.0) } else { self.a_lo };
        let hi = if v >= self.v_max - AT_END { self.a_hi.min(0.0) } else { self.a_hi };
        (lo, hi)
    }

    /// The cyclist's acceleration interval of box `b` at speed `vc`.
    #[inline(always)]
    fn cyclist_accel(&self, b: &CyclistCoefficients, vc: f32) -> (f32, f32) {
        let lo = if vc <= AT_END { b.a_lo.max(0.0) } else { b.a_lo };
        let hi = if vc >= self.vc_max - AT_END { b.a_hi.min(0.0) } else { b.a_hi };
        (lo, hi)
    }

    #[inline(always)]
    fn hamiltonian(&self, b: &CyclistCoefficients, x: [f32; 4], p: [f32; 4]) -> f32 {
        let (vc, v) = (x[1], x[3]);
        let r = (p[0] * p[0] + p[2] * p[2]).sqrt();
        let inside = p[0] < 0.0 && p[2].abs() <= r * self.sin_m;
        let yaw = if inside { r } else { p[2].abs().mul_add(self.sin_m, -p[0] * self.cos_m) };
        let (a_lo, a_hi) = self.accel(v);
        let a_v = p[3] * if p[3] >= 0.0 { a_hi } else { a_lo };
        let (c_lo, c_hi) = self.cyclist_accel(b, vc);
        let a_c = p[1] * if p[1] >= 0.0 { c_lo } else { c_hi };
        let w_c = p[2] * if p[2] >= 0.0 { b.w_lo } else { b.w_hi };
        p[0] * vc + v * yaw + a_v + a_c + w_c
    }

    #[inline(always)]
    fn max_speeds(&self, b: &CyclistCoefficients, x: [f32; 4]) -> [f32; 4] {
        let (vc, v) = (x[1], x[3].abs());
        let (a_lo, a_hi) = self.accel(x[3]);
        let (c_lo, c_hi) = self.cyclist_accel(b, vc);
        [
            (vc - v).abs().max((vc - v * self.cos_m).abs()),
            c_lo.abs().max(c_hi.abs()),
            (b.w_hi + v * self.sin_m).abs().max((b.w_lo - v * self.sin_m).abs()),
            a_lo.abs().max(a_hi.abs()),
        ]
    }
}

/// The game with one cyclist box, as the solver sees it (in the order [`SOLVER_AXES`]).
#[derive(Clone, Copy, Debug)]
pub struct SpeedUniform {
    vehicle: Vehicle,
    cyclist: CyclistCoefficients,
}

impl Dynamics<4> for SpeedUniform {
    const AXES: [usize; 4] = SOLVER_AXES;
    type Plane<'a> = SpeedUniform;

    fn plane(&self, _p: usize) -> SpeedUniform {
        *self
    }
}

impl PlaneDynamics<4> for SpeedUniform {
    #[inline(always)]
    fn hamiltonian(&self, _q: usize, x: [f32; 4], p: [f32; 4]) -> f32 {
        self.vehicle.hamiltonian(&self.cyclist, grid_order(x), grid_order(p))
    }

    #[inline(always)]
    fn max_speeds(&self, _q: usize, x: [f32; 4]) -> [f32; 4] {
        solver_order(self.vehicle.max_speeds(&self.cyclist, grid_order(x)))
    }
}

/// The game with a cyclist box per node, as the solver sees it (in the order
/// [`SOLVER_AXES`]).
#[derive(Debug)]
pub struct SpeedPerNode {
    vehicle: Vehicle,
    table: Box<[CyclistCoefficients; 256]>,
    index: Vec<u8>,
    plane_len: usize,
}

/// One plane of a [`SpeedPerNode`].
#[derive(Clone, Copy, Debug)]
pub struct SpeedPerNodePlane<'a> {
    vehicle: Vehicle,
    table: &'a [CyclistCoefficients; 256],
    index: &'a [u8],
}

impl Dynamics<4> for SpeedPerNode {
    const AXES: [usize; 4] = SOLVER_AXES;
    type Plane<'a> = SpeedPerNodePlane<'a>;

    fn plane(&self, p: usize) -> SpeedPerNodePlane<'_> {
        SpeedPerNodePlane {
            vehicle: self.vehicle,
            table: &self.table,
            index: &self.index[p * self.plane_len..][..self.plane_len],
        }
    }
}

impl PlaneDynamics<4> for SpeedPerNodePlane<'_> {
    #[inline(always)]
    fn hamiltonian(&self, q: usize, x: [f32; 4], p: [f32; 4]) -> f32 {
        self.vehicle.hamiltonian(&self.table[usize::from(self.index[q])], grid_order(x), grid_order(p))
    }

    #[inline(always)]
    fn max_speeds(&self, q: usize, x: [f32; 4]) -> [f32; 4] {
        solver_order(self.vehicle.max_speeds(&self.table[usize::from(self.index[q])], grid_order(x)))
    }
}

/// The solver's view of a [`SpeedGame`]: one of the two monomorphic forms.
#[derive(Debug)]
pub enum SpeedGameView {
    /// Same box everywhere.
    Uniform(SpeedUniform),
    /// A box per node.
    PerNode(SpeedPerNode),
}

impl SpeedGame {
    fn constants(&self) -> Vehicle {
        let v = &self.vehicle;
        Vehicle {
            a_lo: v.accel.lo as f32,
            a_hi: v.accel.hi as f32,
            cos_m: v.max_yaw.cos() as f32,
            sin_m: v.max_yaw.sin() as f32,
            v_max: v.max_speed as f32,
            vc_max: self.cyclist_max_speed as f32,
        }
    }

    /// The solver's view of the game; panics if a per-node field does not match `grid` or
    /// holds more than 256 boxes (construction errors, not input errors).
    pub fn view(&self, grid: &Grid) -> SpeedGameView {
        let vehicle = self.constants();
        match &self.cyclist {
            DisturbanceField::Uniform(d) => {
                SpeedGameView::Uniform(SpeedUniform { vehicle, cyclist: CyclistCoefficients::new(d) })
            }
            DisturbanceField::PerNode { boxes, index } => {
                assert_eq!(index.shape(), &grid.shape()[..], "disturbance field shape differs from the grid");
                assert!(boxes.len() <= 256, "at most 256 distinct disturbance boxes");
                let mut table = Box::new([CyclistCoefficients::default(); 256]);
                for (slot, b) in table.iter_mut().zip(boxes) {
                    *slot = CyclistCoefficients::new(b);
                }
                let shape = grid.shape();
                let index = index.view().permuted_axes(ndarray::IxDyn(&SOLVER_AXES));
                let (index, plane_len) = padded_planes(&index, &SOLVER_AXES.map(|a| shape[a]));
                SpeedGameView::PerNode(SpeedPerNode { vehicle, table, index, plane_len })
            }
        }
    }

    /// The HJ optimal safe control `(a_v [m/s^2], psi [rad])` at speed `v` for costate `p` over
    /// `(dx, v_c, dy, v)` (the vehicle's: [`SpeedVehicle::optimal_control`]).
    pub fn optimal_control(&self, v: f64, p: [f64; 4]) -> [f64; 2] {
        self.vehicle.optimal_control(v, p)
    }

    /// The cyclist's disturbance `(a_c, w_c)` minimising `p . f` at node `node` with the
    /// cyclist at speed `vc`.
    pub fn worst_disturbance(&self, node: &[usize], vc: f64, p: [f64; 4]) -> [f64; 2] {
        worst_cyclist(self.cyclist.at(node), vc, self.cyclist_max_speed, p)
    }

    /// The Hamiltonian at node `node` with state `s` and costate `p`, in f64 (for queries and
    /// tests; the solver uses the f32 form).
    pub fn hamiltonian(&self, node: &[usize], s: [f64; 4], p: [f64; 4]) -> f64 {
        let [a_v, psi] = self.optimal_control(s[3], p);
        let [a_c, w_c] = self.worst_disturbance(node, s[1], p);
        let v = s[3];
        p[0] * (s[1] - v * psi.cos()) + p[1] * a_c + p[2] * (w_c - v * psi.sin()) + p[3] * a_v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_saturated_step_is_the_exact_integral() {
        // Within the interval: x = v0 t + a t^2 / 2.
        let (x, v) = saturated_step(10.0, -4.0, 0.1, 30.0);
        assert!((x - 0.98).abs() < 1e-12 && (v - 9.6).abs() < 1e-12, "{x} {v}");
        // Stops after 0.05 s and stays: x = v0^2 / (2 |a|).
        let (x, v) = saturated_step(0.2, -4.0, 0.1, 30.0);
        assert!((x - 0.005).abs() < 1e-12 && v == 0.0, "{x} {v}");
        // Reaches the top speed after 0.05 s, then holds it.
        let (x, v) = saturated_step(29.9, 2.0, 0.1, 30.0);
        assert!((x - (29.9 * 0.05 + 0.5 * 2.0 * 0.0025 + 30.0 * 0.05)).abs() < 1e-12 && v == 30.0, "{x} {v}");
        // At rest, braking moves nothing; a speed beyond the interval is taken at its end.
        assert_eq!(saturated_step(0.0, -4.0, 0.1, 30.0), (0.0, 0.0));
        assert_eq!(saturated_step(31.0, 0.0, 0.1, 30.0), (3.0, 30.0));
    }

    fn game() -> SpeedGame {
        SpeedGame {
            vehicle: SpeedVehicle { accel: Interval::new(-4.0, 2.0), max_yaw: 0.1, max_speed: 30.0 },
            cyclist_max_speed: 15.0,
            cyclist: DisturbanceField::Uniform(InputBox {
                accel: Interval::new(-2.0, 1.0),
                lateral_velocity: Interval::new(-0.5, 0.5),
            }),
        }
    }

    /// max over a fine yaw grid and the acceleration's ends of min over the box's vertices.
    fn brute_force(g: &SpeedGame, s: [f64; 4], p: [f64; 4]) -> f64 {
        let d = g.cyclist.at(&[0, 0, 0, 0]);
        let (a, c) = (g.vehicle.accel_at(s[3]), cyclist_accel_at(d, s[1], g.cyclist_max_speed));
        let mut best = f64::NEG_INFINITY;
        for k in 0..=20_000 {
            let psi = -0.1 + 0.2 * k as f64 / 20_000.0;
            for a_v in [a.lo, a.hi] {
                let mut worst = f64::INFINITY;
                for a_c in [c.lo, c.hi] {
                    for w_c in [d.lateral_velocity.lo, d.lateral_velocity.hi] {
                        let f = [s[1] - s[3] * psi.cos(), a_c, w_c - s[3] * psi.sin(), a_v];
                        worst = worst.min((0..4).map(|i| p[i] * f[i]).sum());
                    }
                }
                best = best.max(worst);
            }
        }
        best
    }

    #[test]
    fn the_closed_form_hamiltonian_is_the_max_min_over_yaw_and_the_boxes() {
        let g = game();
        let c = CyclistCoefficients::new(g.cyclist.at(&[0]));
        let k = g.constants();
        for (s, p) in [
            ([5.0, 4.0, 1.0, 12.0], [-1.0, 0.5, 0.05, 0.3]),
            ([5.0, 4.0, 1.0, 12.0], [-1.0, 0.5, -0.5, -0.3]),
            ([5.0, 0.0, -1.0, 0.0], [0.8, 1.0, -0.2, 1.0]),
            ([5.0, 15.0, 0.3, 30.0], [0.2, -1.0, 0.9, -0.7]),
            ([-3.0, 7.0, 0.0, 8.0], [-0.3, 0.0, 0.0, 0.0]),
        ] {
            let want = brute_force(&g, s, p);
            let got = g.hamiltonian(&[0, 0, 0, 0], s, p);
            assert!((got - want).abs() < 1e-6, "{s:?} {p:?}: {got} vs {want}");
            let fast = k.hamiltonian(&c, s.map(|x| x as f32), p.map(|x| x as f32));
            assert!((f64::from(fast) - want).abs() < 1e-4, "{s:?} {p:?}: {fast} vs {want}");
        }
    }

    /// [`SpeedUniform`] solved in the grid's own axis order.
    struct InGridOrder(SpeedUniform);

    impl Dynamics<4> for InGridOrder {
        type Plane<'a> = &'a InGridOrder;

        fn plane(&self, _p: usize) -> &InGridOrder {
            self
        }
    }

    impl PlaneDynamics<4> for &InGridOrder {
        fn hamiltonian(&self, _q: usize, x: [f32; 4], p: [f32; 4]) -> f32 {
            self.0.vehicle.hamiltonian(&self.0.cyclist, x, p)
        }

        fn max_speeds(&self, _q: usize, x: [f32; 4]) -> [f32; 4] {
            self.0.vehicle.max_speeds(&self.0.cyclist, x)
        }
    }

    #[test]
    fn the_solvers_axis_order_changes_no_bit_of_the_solution() {
        use crate::reach::grid::Axis;
        use crate::reach::solver::{SolverSettings, solve_avoid_tube};
        let grid = Grid::new(vec![
            Axis::new(-10.0, 20.0, 16),
            Axis::new(0.0, 15.0, 7),
            Axis::new(-3.0, 3.0, 9),
            Axis::new(0.0, 30.0, 8),
        ]);
        let target = crate::reach::problem::collision_target(&grid, 1.0);
        let SpeedGameView::Uniform(fast) = game().view(&grid) else { panic!("a uniform box") };
        let settings = SolverSettings { slice_every: Some(0.5), ..SolverSettings::accurate(2.0) };
        let go = |_| std::ops::ControlFlow::Continue(());
        let permuted = solve_avoid_tube::<4, _>(&grid, &fast, target.view(), settings, go).expect("solves");
        let plain = InGridOrder(fast);
        let in_order = solve_avoid_tube::<4, _>(&grid, &plain, target.view(), settings, go).expect("solves");
        assert_ne!(SOLVER_AXES, crate::reach::dynamics::identity(), "the game runs its axes in another order");
        let bits = |a: &ndarray::ArrayD<f32>| (a.shape().to_vec(), a.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        assert_eq!(bits(&permuted.values), bits(&in_order.values));
        assert_eq!(bits(&permuted.time_to_unsafe), bits(&in_order.time_to_unsafe));
        assert_eq!(bits(&permuted.tube), bits(&in_order.tube));
        assert_eq!((permuted.steps, permuted.dt), (in_order.steps, in_order.dt));
        assert!(permuted.values.iter().any(|&v| v <= 0.0) && permuted.tube.shape()[0] == 4, "a solve with content");
    }

    #[test]
    fn the_speeds_saturate_at_their_ends() {
        let g = game();
        // At rest the vehicle cannot brake; at the top it cannot speed up.
        assert_eq!(g.optimal_control(0.0, [0.0, 0.0, 0.0, -1.0])[0], 0.0);
        assert_eq!(g.optimal_control(30.0, [0.0, 0.0, 0.0, 1.0])[0], 0.0);
        assert_eq!(g.optimal_control(10.0, [0.0, 0.0, 0.0, -1.0])[0], -4.0);
        // A cyclist at rest cannot ride backwards, nor one at its top speed faster.
        assert_eq!(g.worst_disturbance(&[0], 0.0, [0.0, 1.0, 0.0, 0.0])[0], 0.0);
        assert_eq!(g.worst_disturbance(&[0], 15.0, [0.0, -1.0, 0.0, 0.0])[0], 0.0);
        assert_eq!(g.worst_disturbance(&[0], 7.0, [0.0, 1.0, 0.0, 0.0])[0], -2.0);
        // Yaw: the interior optimum when it lies within the bound, an end otherwise.
        let v = g.vehicle;
        assert!((v.optimal_yaw(-1.0, 0.05) - (-0.05f64).atan2(1.0)).abs() < 1e-12);
        assert_eq!(v.optimal_yaw(-1.0, 0.5), -0.1);
        assert_eq!(v.optimal_yaw(1.0, -0.01), 0.1);
        // The dissipation bounds every vertex's speed.
        let k = g.constants();
        let c = CyclistCoefficients::new(g.cyclist.at(&[0]));
        let a = k.max_speeds(&c, [0.0, 3.0, 0.0, 20.0]);
        assert!((f64::from(a[0]) - 17.0).abs() < 1e-5, "{a:?}");
        assert!((f64::from(a[2]) - (0.5 + 20.0 * 0.1f64.sin())).abs() < 1e-5, "{a:?}");
        assert_eq!((a[1], a[3]), (2.0, 4.0));
    }
}
