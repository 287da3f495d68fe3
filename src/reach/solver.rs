//! The avoid-tube solver: upwind derivatives, local Lax-Friedrichs, explicit TVD time steps.
//!
//! Solves, in `tau = -t` from `tau = 0` to `tau = T`,
//!
//! ```text
//! dV/dtau = H(s, grad V),   then V = min(V, g) after every step,   V(s, 0) = g(s)
//! ```
//!
//! and, at every stored horizon, `V_tau = min(V_tau, V_tau_prev)` (the minimum over time,
//! applied in the last step of each piece in place of `min(V, g)`, as `V_tau_prev <= g`).
//!
//! with the local Lax-Friedrichs numerical Hamiltonian
//! `H(s, (p- + p+)/2) + sum_i alpha_i(s) (p+_i - p-_i) / 2`, where `alpha_i = max |f_i|` over
//! the input boxes (the dissipation has the sign that makes the backward equation stable).
//! Because `alpha` depends on neither time nor `V`, the CFL step
//! `cfl / max_s sum_i alpha_i / h_i` is computed once. With a tube step, the horizon is cut
//! at `tau = step, 2 step, ..., T` and `V_tau` is kept at each cut (the tube, docs/model.md
//! "Time to unsafe"); each piece is split into equal steps no longer than the CFL step, so
//! the solve lands on every stored horizon exactly.
//!
//! The inner loop runs along the contiguous last axis with all 19 stencil reads taken from
//! row slices, so it vectorises; rows are spread over rayon's pool by planes of the first
//! axis; three preallocated buffers serve every scheme, so nothing allocates per step.

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use ndarray::{Array3, Array4, ArrayView3, Axis as NdAxis};
use rayon::prelude::*;

use super::boundary::{GHOSTS, PaddedField};
use super::dynamics::{Dynamics, PlaneDynamics, plane_position};
use super::grid::Grid;
use serde::{Deserialize, Serialize};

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

/// Numerical settings of a solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverSettings {
    /// Spatial derivative scheme.
    pub spatial: SpatialScheme,
    /// Time integrator.
    pub time: TimeScheme,
    /// CFL number in (0, 1].
    pub cfl: f64,
    /// Keep `V_tau` at every multiple of this horizon step [s] (and at `T`); none: only `V_T`.
    pub tube_step: Option<f64>,
}

impl SolverSettings {
    /// WENO5, TVD-RK3, CFL 0.75, no tube: the highest-accuracy scheme.
    pub const ACCURATE: Self =
        Self { spatial: SpatialScheme::Weno5, time: TimeScheme::TvdRk3, cfl: 0.75, tube_step: None };
}

/// The stored horizons of a solve over `horizon` with tube step `step`: `step, 2 step, ...`
/// below `horizon`, then `horizon` itself (only `horizon` without a step).
pub fn tube_horizons(horizon: f64, step: Option<f64>) -> Vec<f64> {
    let Some(step) = step.filter(|s| s.is_finite() && *s > 0.0 && *s < horizon) else { return vec![horizon] };
    let n = (horizon / step - 1e-9).ceil() as usize;
    (1..n).map(|k| k as f64 * step).chain(std::iter::once(horizon)).collect()
}

/// Progress reported to the observer after each time step.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Steps done.
    pub step: usize,
    /// Steps in all.
    pub steps: usize,
    /// Time integrated so far [s].
    pub time: f64,
    /// Wall time since the solve started.
    pub elapsed: Duration,
}

/// A solved tube.
#[derive(Clone, Debug)]
pub struct Solution {
    /// `V(s, -T)` on the grid, axes `(dx, dv, dy)`.
    pub values: Array3<f32>,
    /// The stored horizons `tau_k` [s], ascending, the last `T`.
    pub horizons: Vec<f64>,
    /// `V_tau_k` on the grid, axes `(tau, dx, dv, dy)` (the last slice is `values`).
    pub tube: Array4<f32>,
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
        want: [usize; 3],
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
}

/// The largest stable step: `cfl / max_s sum_i alpha_i(s) / h_i` (infinite if nothing moves).
pub fn max_time_step<D: Dynamics>(grid: &Grid, dynamics: &D, cfl: f64) -> f64 {
    let [n0, n1, n2] = grid.shape();
    let inv_h = grid.spacings().map(|h| 1.0 / h);
    let rate = (0..n0)
        .into_par_iter()
        .map(|i| {
            let plane = dynamics.plane(i);
            let mut worst = 0.0f64;
            for j in 0..n1 {
                for k in 0..n2 {
                    let x = grid.state([i, j, k]).map(|c| c as f32);
                    let a = plane.max_speeds(plane_position(j, k, n2), x);
                    let r = f64::from(a[0]) * inv_h[0] + f64::from(a[1]) * inv_h[1] + f64::from(a[2]) * inv_h[2];
                    worst = worst.max(r);
                }
            }
            worst
        })
        .reduce(|| 0.0, f64::max);
    if rate > 0.0 { cfl / rate } else { f64::INFINITY }
}

/// Solves the avoid tube of `target` (the failure set is `target <= 0`) over `horizon`.
///
/// `observer` sees progress after every step and may stop the solve.
pub fn solve_avoid_tube<D: Dynamics>(
    grid: &Grid,
    dynamics: &D,
    target: ArrayView3<'_, f32>,
    horizon: f64,
    settings: SolverSettings,
    mut observer: impl FnMut(Progress) -> ControlFlow<()>,
) -> Result<Solution, SolveError> {
    let start = Instant::now();
    if target.shape() != grid.shape() {
        return Err(SolveError::ShapeMismatch { got: target.shape().to_vec(), want: grid.shape() });
    }
    let bad = target.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(SolveError::NonFiniteTarget(bad));
    }
    if !(horizon.is_finite() && horizon > 0.0) {
        return Err(SolveError::BadHorizon(horizon));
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
    let dt_max = max_time_step(grid, dynamics, settings.cfl);
    let horizons = tube_horizons(horizon, settings.tube_step);
    // Each piece between stored horizons in equal steps no longer than the CFL step.
    let pieces: Vec<(usize, f64)> = horizons
        .iter()
        .scan(0.0, |from, &to| {
            let length = to - *from;
            *from = to;
            let n = if dt_max.is_finite() { (length / dt_max).ceil().max(1.0) as usize } else { 1 };
            Some((n, length / n as f64))
        })
        .collect();
    let steps: usize = pieces.iter().map(|p| p.0).sum();
    let dt = pieces.iter().map(|p| p.1).fold(0.0, f64::max);

    let target = PaddedField::from_interior(target);
    let mut buffers = [target.clone(), target.clone(), target.clone()];
    let [n0, n1, n2] = grid.shape();
    let mut tube = Array4::<f32>::zeros((horizons.len(), n0, n1, n2));
    let (mut step, mut time) = (0, 0.0);
    let mut kernel: Option<Kernel> = None;
    // The value at the last stored horizon (padded), once there is one: the last step of each
    // piece bounds `V` by it instead of by `g` (it is below `g`), which keeps the minimum over
    // time at every stored horizon at the cost of one copy per horizon.
    let mut previous: Option<PaddedField> = None;
    for (k, &(n, piece_dt)) in pieces.iter().enumerate() {
        if kernel.as_ref().is_none_or(|kn| kn.dt != piece_dt as f32) {
            kernel = Some(Kernel::new(grid, piece_dt as f32));
        }
        let kernel = kernel.as_ref().expect("set above");
        for m in 0..n {
            let bound = if m + 1 == n { previous.as_ref().unwrap_or(&target) } else { &target };
            match settings.spatial {
                SpatialScheme::Upwind1 => time_step::<Upwind1, D>(kernel, dynamics, settings.time, &mut buffers, bound),
                SpatialScheme::Eno2 => time_step::<Eno2, D>(kernel, dynamics, settings.time, &mut buffers, bound),
                SpatialScheme::Weno5 => time_step::<Weno5, D>(kernel, dynamics, settings.time, &mut buffers, bound),
            }
            step += 1;
            time += piece_dt;
            let progress = Progress { step, steps, time, elapsed: start.elapsed() };
            if observer(progress).is_break() && step < steps {
                return Err(SolveError::Cancelled { step, steps });
            }
        }
        buffers[0].copy_interior_into(tube.index_axis_mut(NdAxis(0), k));
        if k + 1 < pieces.len() {
            match previous.as_mut() {
                Some(p) => p.data.copy_from_slice(&buffers[0].data),
                None => previous = Some(buffers[0].clone()),
            }
        }
    }
    let values = tube.index_axis(NdAxis(0), horizons.len() - 1).to_owned();
    Ok(Solution { values, horizons, tube, steps, dt, wall_time: start.elapsed() })
}

/// One time step: `buffers[0]` holds `V` before and after; the others are scratch.
fn time_step<S: Stencil, D: Dynamics>(
    kernel: &Kernel,
    dynamics: &D,
    scheme: TimeScheme,
    buffers: &mut [PaddedField; 3],
    target: &PaddedField,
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
struct Kernel {
    shape: [usize; 3],
    min0: f32,
    h0: f32,
    inv_h: [f32; 3],
    dt: f32,
    /// `dv` and `dy` at every position of a plane's padded rows (the same for all planes;
    /// ghost positions hold extrapolated coordinates).
    x1: Vec<f32>,
    x2: Vec<f32>,
}

impl Kernel {
    fn new(grid: &Grid, dt: f32) -> Self {
        let h = grid.spacings();
        let [_, n1, n2] = grid.shape();
        let row = n2 + 2 * GHOSTS;
        let (a1, a2) = (grid.axes[1], grid.axes[2]);
        let mut x1 = Vec::with_capacity(n1 * row);
        let mut x2 = Vec::with_capacity(n1 * row);
        for j in 0..n1 {
            for m in 0..row {
                x1.push(a1.coordinate(j) as f32);
                x2.push((a2.min + (m as f64 - GHOSTS as f64) * a2.spacing()) as f32);
            }
        }
        Self {
            shape: grid.shape(),
            min0: grid.axes[0].min as f32,
            h0: h[0] as f32,
            inv_h: h.map(|h| (1.0 / h) as f32),
            dt,
            x1,
            x2,
        }
    }

    /// `output = keep * base + advance * (input + dt * L(input))`, then `min(., target)` if
    /// a tube target is given; ghosts filled.
    #[allow(clippy::too_many_arguments)]
    fn stage<S: Stencil, D: Dynamics>(
        &self,
        dynamics: &D,
        input: &PaddedField,
        base: &PaddedField,
        keep: f32,
        advance: f32,
        tube: Option<&PaddedField>,
        output: &mut PaddedField,
    ) {
        let n0 = self.shape[0];
        let s0 = input.stride0;
        let interior = &mut output.data[GHOSTS * s0..(GHOSTS + n0) * s0];
        let kernels = crate::cpu::kernels();
        interior.par_chunks_mut(s0).enumerate().for_each(|(i, plane)| {
            let args = PlaneArgs { input, base, tube, keep, advance, i };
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
    fn plane_avx2<S: Stencil, D: Dynamics>(&self, dynamics: &D, args: &PlaneArgs<'_>, plane: &mut [f32]) {
        self.plane::<S, D>(dynamics, args, plane);
    }

    /// [`Kernel::plane`] compiled for AVX-512.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    fn plane_avx512<S: Stencil, D: Dynamics>(&self, dynamics: &D, args: &PlaneArgs<'_>, plane: &mut [f32]) {
        self.plane::<S, D>(dynamics, args, plane);
    }

    /// One plane `i` of a stage, then the ghosts within the plane.
    #[inline(always)]
    fn plane<S: Stencil, D: Dynamics>(&self, dynamics: &D, args: &PlaneArgs<'_>, plane: &mut [f32]) {
        match args.tube {
            Some(_) => self.plane_positions::<S, D::Plane<'_>, true>(&dynamics.plane(args.i), args, plane),
            None => self.plane_positions::<S, D::Plane<'_>, false>(&dynamics.plane(args.i), args, plane),
        }
        PaddedField::fill_plane_ghosts(plane, self.shape);
    }

    /// The update at every position of the plane's padded rows, ghost positions included:
    /// one long contiguous loop that vectorises without a scalar tail per row.
    #[inline(always)]
    fn plane_positions<S: Stencil, P: PlaneDynamics, const TUBE: bool>(
        &self,
        dynamics: &P,
        args: &PlaneArgs<'_>,
        plane: &mut [f32],
    ) {
        let (s0, s1) = (args.input.stride0, args.input.stride1);
        let len = self.shape[1] * s1;
        let data = &args.input.data[..];
        // Global index of the first position of the first interior row of plane i.
        let c = (args.i + GHOSTS) * s0 + GHOSTS * s1;
        let line = |start: usize| &data[start..start + len];
        let along0: [&[f32]; 7] = std::array::from_fn(|m| line(c + m * s0 - 3 * s0));
        let along1: [&[f32]; 7] = std::array::from_fn(|m| line(c + m * s1 - 3 * s1));
        let along2: [&[f32]; 7] = std::array::from_fn(|m| line(c + m - 3));
        let base = &args.base.data[c..c + len];
        let target = match args.tube {
            Some(t) => &t.data[c..c + len],
            None => base,
        };
        let out = &mut plane[GHOSTS * s1..GHOSTS * s1 + len];
        let (x1, x2) = (&self.x1[..len], &self.x2[..len]);
        let x0 = self.min0 + args.i as f32 * self.h0;
        let [ih0, ih1, ih2] = self.inv_h;
        let (keep, advance, dt) = (args.keep, args.advance, self.dt);
        for q in 0..len {
            let (l0, r0) = S::left_right(stencil_at(&along0, q), ih0);
            let (l1, r1) = S::left_right(stencil_at(&along1, q), ih1);
            let (l2, r2) = S::left_right(stencil_at(&along2, q), ih2);
            let x = [x0, x1[q], x2[q]];
            let p = [0.5 * (l0 + r0), 0.5 * (l1 + r1), 0.5 * (l2 + r2)];
            let alpha = dynamics.max_speeds(q, x);
            let rate = dynamics.hamiltonian(q, x, p)
                + 0.5 * (alpha[0] * (r0 - l0) + alpha[1] * (r1 - l1) + alpha[2] * (r2 - l2));
            let mut v = keep * base[q] + advance * (along2[3][q] + dt * rate);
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
struct PlaneArgs<'a> {
    input: &'a PaddedField,
    base: &'a PaddedField,
    tube: Option<&'a PaddedField>,
    keep: f32,
    advance: f32,
    i: usize,
}

/// What [`solve_avoid_tube`] holds at once on a grid of `shape` keeping `horizons` slices
/// [bytes]: three padded work buffers, the padded target and the padded value at the last
/// stored horizon (f32 each), the per-node box index of a disturbance field (u8, padded and
/// not), the tube and the final slice (f32).
pub fn memory_bytes(shape: &[usize], horizons: usize) -> u64 {
    let nodes: u64 = shape.iter().map(|&n| n as u64).product();
    let padded: u64 = shape.iter().map(|&n| (n + 2 * GHOSTS) as u64).product();
    4 * (5 * padded + (horizons as u64 + 1) * nodes) + padded + nodes
}
