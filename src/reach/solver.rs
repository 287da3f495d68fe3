//! The avoid-tube solver over `N` axes: upwind derivatives, local Lax-Friedrichs, explicit
//! TVD time steps; to a horizon, or until the value no longer changes.
//!
//! Solves, in `tau = -t` from `tau = 0`,
//!
//! ```text
//! dV/dtau = H(s, grad V),   then V = min(V, g) after every step,   V(s, 0) = g(s)
//! ```
//!
//! and, at every checkpoint (every `checkpoint` seconds of horizon), `V_tau = min(V_tau,
//! V_tau_prev)` (the minimum over time, applied in the last step of each piece in place of
//! `min(V, g)`, as `V_tau_prev <= g`), with the local Lax-Friedrichs numerical Hamiltonian
//! `H(s, (p- + p+)/2) + sum_i alpha_i(s) (p+_i - p-_i) / 2`, where `alpha_i = max |f_i|` over
//! the input boxes. Because `alpha` depends on neither time nor `V`, the CFL step
//! `cfl / max_s sum_i alpha_i / h_i` is computed once; each piece between checkpoints is split
//! into equal steps no longer than it, so the solve lands on every checkpoint exactly.
//!
//! At each checkpoint the solver also notes each node's **time to unsafe** (the first horizon
//! with `V_tau <= 0`, interpolated linearly between checkpoints), keeps a slice of the value
//! every `slice_every` seconds (the tube), and with [`Stop::Converged`] compares the value
//! with that of `every` seconds before (helperOC's `stopConverge`, OptimizedDP's
//! `untilConvergent`): the solve stops once the largest change over the nodes with
//! `|V| <= band` is below the tolerance, or at the cap, saying that it did not converge.
//!
//! The inner loop runs along the contiguous last axis with every stencil read taken from row
//! slices, so it vectorises; planes (the last two axes, for fixed indices of the others) are
//! spread over rayon's pool; three preallocated buffers serve every scheme, so nothing
//! allocates per step. The dimension `N` is a constant of each build of the loop: the same
//! WENO5, LLF and TVD-RK3 pieces over 3 or 4 axes. The solver runs the grid's axes in the
//! order its dynamics ask for ([`Dynamics::AXES`]): the game with speed puts its longest
//! axis last, so that fewer of the positions computed are ghosts. The sums over axes run in
//! the grid's order whatever that order is, so a solve's bits do not depend on it; the
//! results come back in the grid's order.

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use ndarray::{ArrayD, ArrayViewD, Axis as NdAxis, IxDyn};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::boundary::{GHOSTS, PaddedField, Planes, plane_starts};
use super::dynamics::{Dynamics, PlaneDynamics, identity, inverse};
use super::grid::Grid;
use super::time::TimeScheme;
use super::upwind::{Eno2, Stencil, Upwind1, Weno5};

/// Spatial derivative approximation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SpatialScheme {
    /// First-order upwind differences.
    Upwind1,
    /// Second-order essentially non-oscillatory.
    Eno2,
    /// Fifth-order weighted essentially non-oscillatory.
    Weno5,
}

/// When a solve stops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stop {
    /// At this horizon [s].
    At(f64),
    /// Once `max |V_tau - V_(tau - every)|` over the nodes with `|V_tau| <= band` is below
    /// `tolerance` (looked at every `every` seconds), or at the horizon `cap`.
    Converged {
        /// Between comparisons [s].
        every: f64,
        /// [m].
        tolerance: f64,
        /// Nodes compared: `|V| <= band` [m].
        band: f64,
        /// The longest horizon solved [s].
        cap: f64,
    },
}

impl Stop {
    /// The longest horizon the solve may reach [s].
    pub fn cap(&self) -> f64 {
        match *self {
            Self::At(t) => t,
            Self::Converged { cap, .. } => cap,
        }
    }
}

/// Numerical settings of a solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverSettings {
    /// Spatial derivative scheme.
    pub spatial: SpatialScheme,
    /// Time integrator.
    pub time: TimeScheme,
    /// CFL number in (0, 1].
    pub cfl: f64,
    /// Take the minimum over time and note the time to unsafe every this horizon [s].
    pub checkpoint: f64,
    /// Keep a slice of `V_tau` every this horizon [s] (none: no tube).
    pub slice_every: Option<f64>,
    /// When to stop.
    pub stop: Stop,
}

impl SolverSettings {
    /// WENO5, TVD-RK3, CFL 0.75, checkpoints every 0.1 s, no tube, to `horizon`: the
    /// highest-accuracy scheme.
    pub fn accurate(horizon: f64) -> Self {
        Self {
            spatial: SpatialScheme::Weno5,
            time: TimeScheme::TvdRk3,
            cfl: 0.75,
            checkpoint: 0.1,
            slice_every: None,
            stop: Stop::At(horizon),
        }
    }
}

/// The checkpoints of a solve up to `cap` every `step`: `step, 2 step, ...` below `cap`,
/// then `cap` itself.
pub fn checkpoints(cap: f64, step: f64) -> Vec<f64> {
    if !(step.is_finite() && step > 0.0 && step < cap) {
        return vec![cap];
    }
    let n = (cap / step - 1e-9).ceil() as usize;
    (1..n).map(|k| k as f64 * step).chain(std::iter::once(cap)).collect()
}

/// Whether horizon `tau` is a multiple of `every` (up to rounding), or the last checkpoint.
fn on_multiple(tau: f64, every: f64) -> bool {
    let k = (tau / every).round();
    k >= 1.0 && (tau - k * every).abs() < 1e-9
}

/// Progress reported to the observer after each time step.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Steps done.
    pub step: usize,
    /// Steps to the longest horizon the solve may reach.
    pub steps: usize,
    /// Time integrated so far [s].
    pub time: f64,
    /// Wall time since the solve started.
    pub elapsed: Duration,
    /// The last convergence check's `max |V_tau - V_(tau - every)|` [m], once there is one.
    pub change: Option<f64>,
}

/// A solved value function.
#[derive(Clone, Debug)]
pub struct Solution {
    /// `V` at the horizon reached, on the grid.
    pub values: ArrayD<f32>,
    /// The horizon reached [s].
    pub horizon: f64,
    /// With [`Stop::Converged`]: whether the value settled before the cap.
    pub converged: Option<bool>,
    /// With [`Stop::Converged`]: `(tau, max |V_tau - V_(tau - every)|)` at each comparison.
    pub changes: Vec<(f64, f64)>,
    /// The time to unsafe of each node [s]: `+inf` where `V` stayed above 0 up to the horizon.
    pub time_to_unsafe: ArrayD<f32>,
    /// The horizons of the tube's slices [s], ascending.
    pub slice_horizons: Vec<f64>,
    /// `V` at each of those horizons, axes `(slice, grid...)`.
    pub tube: ArrayD<f32>,
    /// Time steps taken.
    pub steps: usize,
    /// The longest step [s].
    pub dt: f64,
    /// Wall time of the solve.
    pub wall_time: Duration,
}

/// Why a solve did not finish.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SolveError {
    /// The observer asked to stop.
    #[error("the solve was cancelled after {step} of {steps} steps")]
    Cancelled {
        /// Steps done.
        step: usize,
        /// Steps in all.
        steps: usize,
    },
    /// The target does not match the grid.
    #[error("target shape {got:?} differs from the grid shape {want:?}")]
    ShapeMismatch {
        /// The target's shape.
        got: Vec<usize>,
        /// The grid's shape.
        want: Vec<usize>,
    },
    /// The target holds NaN or infinite values.
    #[error("the target function holds {0} non-finite values")]
    NonFiniteTarget(usize),
    /// The horizon is not a positive finite number.
    #[error("the horizon must be finite and > 0, got {0}")]
    BadHorizon(f64),
    /// An axis is too short for the stencil.
    #[error("every axis needs at least {needed} nodes for this scheme")]
    GridTooSmall {
        /// Minimum node count.
        needed: usize,
    },
    /// The solver is built for another number of axes.
    #[error("a grid of {0} axes: the solver solves 3 or 4")]
    Dimension(usize),
}

/// What [`solve_avoid_tube`] holds at once on a grid of `shape` keeping `slices` slices
/// [bytes]: three padded work buffers, the padded target, the padded value at the last
/// checkpoint and (converging) at the last comparison (f32 each), the per-node box index of
/// a disturbance field (u8, padded and not), the tube, the final value and the time to
/// unsafe, and one of them again while it is put back in the grid's axis order (f32).
pub fn memory_bytes(shape: &[usize], slices: usize) -> u64 {
    let nodes: u64 = shape.iter().map(|&n| n as u64).product();
    let padded: u64 = shape.iter().map(|&n| (n + 2 * GHOSTS) as u64).product();
    4 * (6 * padded + (slices as u64 + 3) * nodes) + padded + nodes
}

/// Grid constants of a solve over `N` axes.
struct Layout<const N: usize> {
    shape: [usize; N],
    mins: [f64; N],
    h: [f64; N],
    planes: Planes,
}

impl<const N: usize> Layout<N> {
    fn new(grid: &Grid) -> Self {
        let shape: [usize; N] = std::array::from_fn(|d| grid.axes[d].nodes);
        let mut strides = [1usize; N];
        for d in (0..N - 1).rev() {
            strides[d] = strides[d + 1] * (shape[d + 1] + 2 * GHOSTS);
        }
        Self {
            shape,
            mins: std::array::from_fn(|d| grid.axes[d].min),
            h: std::array::from_fn(|d| grid.axes[d].spacing()),
            planes: plane_starts(shape, strides),
        }
    }

    /// The coordinates of the first `N - 2` axes of interior plane `p` (the rest zero).
    fn plane_coordinates(&self, p: usize) -> [f32; N] {
        let mut x = [0.0f32; N];
        let mut rest = p;
        for d in (0..N - 2).rev() {
            let i = rest % self.shape[d];
            rest /= self.shape[d];
            x[d] = (self.mins[d] + i as f64 * self.h[d]) as f32;
        }
        x
    }

    /// The coordinates of the last two axes at every position of a plane's padded rows
    /// (ghost positions hold extrapolated coordinates).
    fn row_coordinates(&self) -> (Vec<f32>, Vec<f32>) {
        let (rows, last) = (self.shape[N - 2], self.shape[N - 1]);
        let row = last + 2 * GHOSTS;
        let mut x_row = Vec::with_capacity(rows * row);
        let mut x_last = Vec::with_capacity(rows * row);
        for j in 0..rows {
            for m in 0..row {
                x_row.push((self.mins[N - 2] + j as f64 * self.h[N - 2]) as f32);
                x_last.push((self.mins[N - 1] + (m as f64 - GHOSTS as f64) * self.h[N - 1]) as f32);
            }
        }
        (x_row, x_last)
    }
}

/// `grid` with its axes in the order the solver runs them for `D`.
fn solver_grid<const N: usize, D: Dynamics<N>>(grid: &Grid) -> Grid {
    Grid { axes: D::AXES.iter().map(|&a| grid.axes[a]).collect() }
}

/// The largest stable step: `cfl / max_s sum_i alpha_i(s) / h_i` (infinite if nothing moves).
pub fn max_time_step<const N: usize, D: Dynamics<N>>(grid: &Grid, dynamics: &D, cfl: f64) -> f64 {
    max_step(&Layout::<N>::new(&solver_grid::<N, D>(grid)), dynamics, cfl)
}

/// [`max_time_step`] on the solver's layout.
fn max_step<const N: usize, D: Dynamics<N>>(layout: &Layout<N>, dynamics: &D, cfl: f64) -> f64 {
    let inv_h = layout.h.map(|h| 1.0 / h);
    let grid_order = inverse(D::AXES);
    let (x_row, x_last) = layout.row_coordinates();
    let (rows, last) = (layout.shape[N - 2], layout.shape[N - 1]);
    let rate = (0..layout.planes.starts.len())
        .into_par_iter()
        .map(|p| {
            let plane = dynamics.plane(p);
            let mut x = layout.plane_coordinates(p);
            let mut worst = 0.0f64;
            for j in 0..rows {
                for k in 0..last {
                    let q = super::dynamics::plane_position(j, k, last);
                    (x[N - 2], x[N - 1]) = (x_row[q], x_last[q]);
                    let a = plane.max_speeds(q, x);
                    let r: f64 = grid_order.iter().map(|&d| f64::from(a[d]) * inv_h[d]).sum();
                    worst = worst.max(r);
                }
            }
            worst
        })
        .reduce(|| 0.0, f64::max);
    if rate > 0.0 { cfl / rate } else { f64::INFINITY }
}

/// Solves the avoid tube of `target` (the failure set is `target <= 0`) on `grid` of 3 or 4
/// axes, with `dynamics` of as many. `observer` sees progress after every step and may stop
/// the solve.
pub fn solve_avoid_tube<const N: usize, D: Dynamics<N>>(
    grid: &Grid,
    dynamics: &D,
    target: ArrayViewD<'_, f32>,
    settings: SolverSettings,
    mut observer: impl FnMut(Progress) -> ControlFlow<()>,
) -> Result<Solution, SolveError> {
    let start = Instant::now();
    if grid.dim() != N || !(3..=4).contains(&N) {
        return Err(SolveError::Dimension(grid.dim()));
    }
    if target.shape() != grid.shape() {
        return Err(SolveError::ShapeMismatch { got: target.shape().to_vec(), want: grid.shape() });
    }
    let bad = target.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(SolveError::NonFiniteTarget(bad));
    }
    let cap = settings.stop.cap();
    if !(cap.is_finite() && cap > 0.0) {
        return Err(SolveError::BadHorizon(cap));
    }
    // A stencil reaching r nodes to each side needs r + 1 nodes along every axis.
    let needed = 1 + match settings.spatial {
        SpatialScheme::Upwind1 => Upwind1::REACH,
        SpatialScheme::Eno2 => Eno2::REACH,
        SpatialScheme::Weno5 => Weno5::REACH,
    };
    if grid.shape().iter().any(|&n| n < needed) {
        return Err(SolveError::GridTooSmall { needed });
    }
    debug_assert_eq!(inverse(inverse(D::AXES)), D::AXES, "the solver's axes are a permutation");
    let layout = Layout::<N>::new(&solver_grid::<N, D>(grid));
    let target = target.permuted_axes(IxDyn(&D::AXES));
    let dt_max = max_step(&layout, dynamics, settings.cfl);
    let marks = checkpoints(cap, settings.checkpoint);
    // Each piece between checkpoints in equal steps no longer than the CFL step.
    let pieces: Vec<(f64, usize, f64)> = marks
        .iter()
        .scan(0.0, |from, &to| {
            let length = to - *from;
            *from = to;
            let n = if dt_max.is_finite() { (length / dt_max).ceil().max(1.0) as usize } else { 1 };
            Some((to, n, length / n as f64))
        })
        .collect();
    let steps: usize = pieces.iter().map(|p| p.1).sum();

    let target = PaddedField::<N>::from_interior(target);
    let mut buffers = [target.clone(), target.clone(), target.clone()];
    let mut checks = Checkpoints::new(&target, &layout, settings);
    let (mut step, mut time, mut dt) = (0, 0.0, 0.0f64);
    let mut kernel: Option<Kernel<N>> = None;
    let mut converged = None;
    for &(to, n, piece_dt) in &pieces {
        if kernel.as_ref().is_none_or(|kn| kn.dt != piece_dt as f32) {
            kernel = Some(Kernel::new(&layout, piece_dt as f32));
        }
        let kernel = kernel.as_ref().expect("set above");
        dt = dt.max(piece_dt);
        for m in 0..n {
            // The last step of a piece is bounded by the value at the last checkpoint: the
            // minimum over time.
            let bound = if m + 1 == n { checks.previous.as_ref().unwrap_or(&target) } else { &target };
            match settings.spatial {
                SpatialScheme::Upwind1 => {
                    time_step::<N, Upwind1, D>(kernel, dynamics, settings.time, &mut buffers, bound)
                }
                SpatialScheme::Eno2 => time_step::<N, Eno2, D>(kernel, dynamics, settings.time, &mut buffers, bound),
                SpatialScheme::Weno5 => time_step::<N, Weno5, D>(kernel, dynamics, settings.time, &mut buffers, bound),
            }
            step += 1;
            time += piece_dt;
            let change = checks.changes.last().map(|c| c.1);
            let progress = Progress { step, steps, time, elapsed: start.elapsed(), change };
            if observer(progress).is_break() && !(m + 1 == n && to >= cap - 1e-9) {
                return Err(SolveError::Cancelled { step, steps });
            }
        }
        time = to;
        if let Some(settled) = checks.reached(to, &buffers[0], &target, &layout) {
            converged = Some(settled);
            if settled {
                break;
            }
        }
    }
    let done = checks.finish::<D>(buffers[0].to_interior(), time, converged, step, dt, start.elapsed());
    Ok(done)
}

/// What the solver keeps at its checkpoints: the value there (the minimum over time), the
/// time to unsafe, the tube's slices and the convergence check.
struct Checkpoints<const N: usize> {
    settings: SolverSettings,
    /// `V` at the last checkpoint (padded), once there is one.
    previous: Option<PaddedField<N>>,
    /// The horizon of `previous` (0: the target).
    previous_tau: f64,
    /// `V` at the last comparison (converging).
    compared: Option<PaddedField<N>>,
    /// Per interior node, C order.
    ttu: Vec<f32>,
    starts: Vec<usize>,
    slices: Vec<(f64, ArrayD<f32>)>,
    changes: Vec<(f64, f64)>,
}

impl<const N: usize> Checkpoints<N> {
    fn new(target: &PaddedField<N>, layout: &Layout<N>, settings: SolverSettings) -> Self {
        let starts = runs(target);
        let n = layout.shape[N - 1];
        let mut ttu = vec![f32::INFINITY; starts.len() * n];
        for (run, &at) in starts.iter().enumerate() {
            for k in 0..n {
                if target.data[at + k] <= 0.0 {
                    ttu[run * n + k] = 0.0;
                }
            }
        }
        let compared = matches!(settings.stop, Stop::Converged { .. }).then(|| target.clone());
        Self {
            settings,
            previous: None,
            previous_tau: 0.0,
            compared,
            ttu,
            starts,
            slices: Vec::new(),
            changes: Vec::new(),
        }
    }

    /// Notes checkpoint `tau` with value `v`; with a convergence check due, whether the value
    /// has settled.
    fn reached(&mut self, tau: f64, v: &PaddedField<N>, target: &PaddedField<N>, layout: &Layout<N>) -> Option<bool> {
        let n = layout.shape[N - 1];
        let before = self.previous.as_ref().unwrap_or(target);
        let (t0, t1) = (self.previous_tau as f32, tau as f32);
        // Time to unsafe: the first crossing of zero, linear between checkpoints.
        self.ttu.par_chunks_mut(n).zip(self.starts.par_iter()).for_each(|(ttu, &at)| {
            let rows = before.data[at..at + n].iter().zip(&v.data[at..at + n]);
            for (t, (&a, &b)) in ttu.iter_mut().zip(rows) {
                if t.is_infinite() && b <= 0.0 {
                    *t = if a > b { t0 + (t1 - t0) * a / (a - b) } else { t1 };
                }
            }
        });
        if let Some(every) = self.settings.slice_every
            && on_multiple(tau, every)
        {
            self.slices.push((tau, v.to_interior()));
        }
        let mut settled = None;
        if let (Stop::Converged { every, tolerance, band, cap }, Some(compared)) =
            (self.settings.stop, &mut self.compared)
            && (on_multiple(tau, every) || tau >= cap - 1e-9)
        {
            let band = band as f32;
            let change = self
                .starts
                .par_iter()
                .map(|&at| {
                    (0..n)
                        .filter(|&k| v.data[at + k].abs() <= band)
                        .map(|k| (v.data[at + k] - compared.data[at + k]).abs())
                        .fold(0.0f32, f32::max)
                })
                .reduce(|| 0.0, f32::max);
            self.changes.push((tau, f64::from(change)));
            compared.data.copy_from_slice(&v.data);
            settled = Some(f64::from(change) < tolerance);
        }
        match self.previous.as_mut() {
            Some(p) => p.data.copy_from_slice(&v.data),
            None => self.previous = Some(v.clone()),
        }
        self.previous_tau = tau;
        settled
    }

    /// The solution, its arrays in the grid's order (`values` in the solver's, of `D`).
    fn finish<D: Dynamics<N>>(
        self,
        values: ArrayD<f32>,
        horizon: f64,
        converged: Option<bool>,
        steps: usize,
        dt: f64,
        wall_time: Duration,
    ) -> Solution {
        let back = inverse(D::AXES);
        let in_grid_order = |a: ArrayD<f32>| {
            if D::AXES == identity() { a } else { a.permuted_axes(IxDyn(&back)).as_standard_layout().into_owned() }
        };
        let time_to_unsafe = ArrayD::from_shape_vec(values.raw_dim(), self.ttu).expect("one time per node");
        let (values, time_to_unsafe) = (in_grid_order(values), in_grid_order(time_to_unsafe));
        let slice_horizons: Vec<f64> = self.slices.iter().map(|(t, _)| *t).collect();
        let mut tube_shape = vec![self.slices.len()];
        tube_shape.extend_from_slice(values.shape());
        let mut tube = ArrayD::zeros(IxDyn(&tube_shape));
        for (k, (_, slice)) in self.slices.iter().enumerate() {
            tube.index_axis_mut(NdAxis(0), k).assign(&slice.view().permuted_axes(IxDyn(&back)));
        }
        let converged = match self.settings.stop {
            Stop::At(_) => None,
            Stop::Converged { .. } => Some(converged.unwrap_or(false)),
        };
        Solution {
            values,
            horizon,
            converged,
            changes: self.changes,
            time_to_unsafe,
            slice_horizons,
            tube,
            steps,
            dt,
            wall_time,
        }
    }
}

/// Where each run of interior nodes along the last axis starts in a field's data.
fn runs<const N: usize>(f: &PaddedField<N>) -> Vec<usize> {
    let outer: usize = f.shape[..N - 1].iter().product();
    (0..outer)
        .map(|flat| {
            let mut rest = flat;
            let mut at = GHOSTS;
            for d in (0..N - 1).rev() {
                at += (rest % f.shape[d] + GHOSTS) * f.strides[d];
                rest /= f.shape[d];
            }
            at
        })
        .collect()
}

/// One time step: `buffers[0]` holds `V` before and after; the others are scratch.
fn time_step<const N: usize, S: Stencil, D: Dynamics<N>>(
    kernel: &Kernel<N>,
    dynamics: &D,
    scheme: TimeScheme,
    buffers: &mut [PaddedField<N>; 3],
    target: &PaddedField<N>,
) {
    let [v, s1, s2] = buffers;
    let stages = scheme.stages();
    // Stage inputs alternate between the scratch buffers; every stage combines with `v`.
    for (n, stage) in stages.iter().enumerate() {
        let last = n + 1 == stages.len();
        let (input, output) = match n {
            0 => (&*v, &mut *s1),
            1 => (&*s1, &mut *s2),
            _ => (&*s2, &mut *s1),
        };
        let tube = if last { Some(target) } else { None };
        kernel.stage::<S, D>(dynamics, input, v, stage.keep, stage.advance, tube, output);
    }
    // The last stage wrote into s1 (stages 1 and 3) or s2 (stage 2).
    if stages.len() == 2 {
        std::mem::swap(v, s2);
    } else {
        std::mem::swap(v, s1);
    }
}

/// Grid constants used by every stage.
struct Kernel<const N: usize> {
    shape: [usize; N],
    inv_h: [f32; N],
    dt: f32,
    /// Per interior plane, the coordinates of the first `N - 2` axes.
    plane_x: Vec<[f32; N]>,
    /// The last two axes' coordinates at every position of a plane's padded rows (the same
    /// for all planes; ghost positions hold extrapolated coordinates).
    x_row: Vec<f32>,
    x_last: Vec<f32>,
    /// Padded positions of the first `N - 2` axes per plane-sized chunk of the data.
    plane_len: usize,
}

impl<const N: usize> Kernel<N> {
    fn new(layout: &Layout<N>, dt: f32) -> Self {
        let (x_row, x_last) = layout.row_coordinates();
        Self {
            shape: layout.shape,
            inv_h: layout.h.map(|h| (1.0 / h) as f32),
            dt,
            plane_x: (0..layout.planes.starts.len()).map(|p| layout.plane_coordinates(p)).collect(),
            x_row,
            x_last,
            plane_len: layout.planes.plane,
        }
    }

    /// The interior plane index of padded chunk `c` (chunks of one plane's length), or
    /// `None` for a chunk of ghost positions.
    #[inline(always)]
    fn interior_plane(&self, c: usize) -> Option<usize> {
        let mut rest = c;
        let mut p = 0;
        let mut scale = 1;
        for d in (0..N - 2).rev() {
            let padded = self.shape[d] + 2 * GHOSTS;
            let i = rest % padded;
            rest /= padded;
            if !(GHOSTS..GHOSTS + self.shape[d]).contains(&i) {
                return None;
            }
            p += (i - GHOSTS) * scale;
            scale *= self.shape[d];
        }
        Some(p)
    }

    /// `output = keep * base + advance * (input + dt * L(input))`, then `min(., target)` if
    /// a tube target is given; ghosts filled.
    #[allow(clippy::too_many_arguments)]
    fn stage<S: Stencil, D: Dynamics<N>>(
        &self,
        dynamics: &D,
        input: &PaddedField<N>,
        base: &PaddedField<N>,
        keep: f32,
        advance: f32,
        tube: Option<&PaddedField<N>>,
        output: &mut PaddedField<N>,
    ) {
        let kernels = crate::cpu::kernels();
        output.data.par_chunks_mut(self.plane_len).enumerate().for_each(|(c, plane)| {
            let Some(p) = self.interior_plane(c) else { return };
            let args = PlaneArgs { input, base, tube, keep, advance, p, start: c * self.plane_len };
            match kernels {
                // SAFETY: `cpu::kernels` checked at run time that this CPU has every feature
                // the chosen build is compiled for.
                #[cfg(target_arch = "x86_64")]
                crate::cpu::Kernels::Avx512 => unsafe { self.plane_avx512::<S, D>(dynamics, &args, plane) },
                #[cfg(target_arch = "x86_64")]
                crate::cpu::Kernels::Avx2 => unsafe { self.plane_avx2::<S, D>(dynamics, &args, plane) },
                _ => self.plane::<S, D>(dynamics, &args, plane),
            }
        });
        output.fill_outer_ghosts();
    }

    /// [`Kernel::plane`] compiled for AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn plane_avx2<S: Stencil, D: Dynamics<N>>(&self, dynamics: &D, args: &PlaneArgs<'_, N>, plane: &mut [f32]) {
        self.plane::<S, D>(dynamics, args, plane);
    }

    /// [`Kernel::plane`] compiled for AVX-512.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    fn plane_avx512<S: Stencil, D: Dynamics<N>>(&self, dynamics: &D, args: &PlaneArgs<'_, N>, plane: &mut [f32]) {
        self.plane::<S, D>(dynamics, args, plane);
    }

    /// One interior plane `p` of a stage, then the ghosts within the plane.
    #[inline(always)]
    fn plane<S: Stencil, D: Dynamics<N>>(&self, dynamics: &D, args: &PlaneArgs<'_, N>, plane: &mut [f32]) {
        match args.tube {
            Some(_) => self.plane_positions::<S, D, true>(&dynamics.plane(args.p), args, plane),
            None => self.plane_positions::<S, D, false>(&dynamics.plane(args.p), args, plane),
        }
        PaddedField::<N>::fill_plane_ghosts(plane, self.shape);
    }

    /// The update at every position of the plane's padded rows, ghost positions included:
    /// one long contiguous loop that vectorises without a scalar tail per row.
    #[inline(always)]
    fn plane_positions<S: Stencil, D: Dynamics<N>, const TUBE: bool>(
        &self,
        dynamics: &D::Plane<'_>,
        args: &PlaneArgs<'_, N>,
        plane: &mut [f32],
    ) {
        let strides = args.input.strides;
        let row = strides[N - 2];
        let len = self.shape[N - 2] * row;
        let data = &args.input.data[..];
        // Global index of the first position of the plane's first interior row.
        let c = args.start + GHOSTS * row;
        let line = |start: usize| &data[start..start + len];
        let along: [[&[f32]; 7]; N] =
            std::array::from_fn(|d| std::array::from_fn(|m| line(c + m * strides[d] - 3 * strides[d])));
        let base = &args.base.data[c..c + len];
        let target = match args.tube {
            Some(t) => &t.data[c..c + len],
            None => base,
        };
        let out = &mut plane[GHOSTS * row..GHOSTS * row + len];
        let (x_row, x_last) = (&self.x_row[..len], &self.x_last[..len]);
        let mut x = self.plane_x[args.p];
        let inv_h = self.inv_h;
        let (keep, advance, dt) = (args.keep, args.advance, self.dt);
        // The solver axis of each grid axis, known when the loop is compiled.
        let grid_order = const { inverse(D::AXES) };
        for q in 0..len {
            // The axes written out with constant indices (the fourth only when there is one):
            // a loop over them, or the closures of `array::from_fn`, keeps the arrays in memory
            // and the loop over `q` scalar.
            let (mut l, mut r, mut p) = ([0.0f32; N], [0.0f32; N], [0.0f32; N]);
            (l[0], r[0]) = S::left_right(stencil_at(&along[0], q), inv_h[0]);
            (l[1], r[1]) = S::left_right(stencil_at(&along[1], q), inv_h[1]);
            (l[2], r[2]) = S::left_right(stencil_at(&along[2], q), inv_h[2]);
            if N == 4 {
                (l[3], r[3]) = S::left_right(stencil_at(&along[3], q), inv_h[3]);
            }
            p[0] = 0.5 * (l[0] + r[0]);
            p[1] = 0.5 * (l[1] + r[1]);
            p[2] = 0.5 * (l[2] + r[2]);
            if N == 4 {
                p[3] = 0.5 * (l[3] + r[3]);
            }
            (x[N - 2], x[N - 1]) = (x_row[q], x_last[q]);
            let alpha = dynamics.max_speeds(q, x);
            // Summed in the grid's axis order, as the 3-D solver always has.
            let mut t = [0.0f32; N];
            t[0] = alpha[0] * (r[0] - l[0]);
            t[1] = alpha[1] * (r[1] - l[1]);
            t[2] = alpha[2] * (r[2] - l[2]);
            if N == 4 {
                t[3] = alpha[3] * (r[3] - l[3]);
            }
            let mut dissipation = t[grid_order[0]] + t[grid_order[1]] + t[grid_order[2]];
            if N == 4 {
                dissipation += t[grid_order[3]];
            }
            let rate = dynamics.hamiltonian(q, x, p) + 0.5 * dissipation;
            let mut v = keep * base[q] + advance * (along[N - 1][3][q] + dt * rate);
            if TUBE {
                v = v.min(target[q]);
            }
            out[q] = v;
        }
    }
}

/// The seven stencil values at position `q` (written out: `array::map` is not reliably
/// inlined into the vectorised loop).
#[inline(always)]
fn stencil_at(lines: &[&[f32]; 7], q: usize) -> [f32; 7] {
    [lines[0][q], lines[1][q], lines[2][q], lines[3][q], lines[4][q], lines[5][q], lines[6][q]]
}

/// What one plane of a stage reads.
struct PlaneArgs<'a, const N: usize> {
    input: &'a PaddedField<N>,
    base: &'a PaddedField<N>,
    tube: Option<&'a PaddedField<N>>,
    keep: f32,
    advance: f32,
    /// The interior plane's index.
    p: usize,
    /// Where its chunk starts in the data.
    start: usize,
}
