"""The reference point of the solver benchmark: hj_reachability 0.7.0 (JAX on CPU) on the
same problems, grids and scheme as cyclesafe (WENO5 + TVD-RK3 + local Lax-Friedrichs, CFL
0.75), and a cross-check of the values.

    python bench_hj_reachability.py 3d   # the paper's game, T = 3 s, 121 x 81 x 33
    python bench_hj_reachability.py 4d [linear|away-from-zero]
                                         # the game with speed, 12 s, 81 x 41 x 21 x 16
    python bench_hj_reachability.py 4d-kept [linear|away-from-zero]
                                         # where the kept 4-D values differ, without solving
    HJ_WENO=scale-aware python bench_hj_reachability.py 4d
                                         # hj_reachability with cyclesafe's WENO5 epsilon
    HJ_STEPS=equal python bench_hj_reachability.py 4d
                                         # ... and with cyclesafe's equal time steps

Run through scripts/bench-hj-reachability.sh, which installs the packages and computes
cyclesafe's value functions on the reference grids (artifacts/reference-grid/ and
artifacts/reference-grid-4d/).

3d: prints the wall time of a first call (with JIT compilation) and of a second call, and
how far cyclesafe's values are from hj_reachability's: at T = 3 s against hj_reachability's
single solve, and at 1, 2 and 3 s against hj_reachability solved in 0.1 s pieces with the
minimum over time kept after each (the tube of docs/model.md section 2, as cyclesafe solves
it).

4d: the game of docs/model.md section 7 over (dx, vc, dy, v), where the yaw angle does not
enter affinely, so hj_reachability gets custom dynamics (the closed-form optimal yaw and the
saturated accelerations at the speeds' ends). Both solve 12 s in 0.1 s pieces with the
minimum over time after each; printed: both wall times (cyclesafe's from its sidecar) and
their ratio, and the largest difference at the nodes three or more from every edge. The
boundary is cyclesafe's linear extrapolation by default, so that the two solve the same
discrete problem; `away-from-zero` is hj_reachability's own default, whose difference from the
linear rule enters the interior along the speed axes (there the game's speeds only move
inward from the edges, so what the edge holds is carried in).

The two WENO5s differ in one constant: hj_reachability adds a fixed 1e-6 to the smoothness
indicators, cyclesafe 1e-6 times the stencil's largest squared difference (Osher & Fedkiw's
scale-aware form). HJ_WENO=scale-aware gives hj_reachability cyclesafe's (a WENO5 written here
with hj_reachability's array operations, its time stepping, dissipation and boundary
unchanged), which separates that choice from the rest of the two solvers.
"""

import json
import os
import sys
import time

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np

ARTIFACT = "artifacts/reference-grid/value_nominal.npy"
TUBE = "artifacts/reference-grid/value_nominal_tube.npy"
STEP = 0.1


class CyclistVehicle(hj.ControlAndDisturbanceAffineDynamics):
    """d/dt (dx, dv, dy) = (dv, a_c - a_v, w_c - w_v); vehicle maximises, cyclist minimises."""

    def __init__(self):
        super().__init__(
            control_mode="max",
            disturbance_mode="min",
            control_space=hj.sets.Box(jnp.array([-4.0, -1.0]), jnp.array([2.0, 1.0])),
            disturbance_space=hj.sets.Box(jnp.array([-2.0, -0.5]), jnp.array([1.0, 0.5])),
        )

    def open_loop_dynamics(self, state, time):
        return jnp.array([state[1], 0.0, 0.0])

    def control_jacobian(self, state, time):
        return jnp.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.0]])

    def disturbance_jacobian(self, state, time):
        return jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def main():
    game = sys.argv[1] if len(sys.argv) > 1 else "3d"
    if game == "4d":
        return main_4d(sys.argv[2] if len(sys.argv) > 2 else "linear")
    if game == "4d-kept":
        return compare_kept_4d(sys.argv[2] if len(sys.argv) > 2 else "linear")
    if game != "3d":
        print(f"unknown game {game!r}: 3d or 4d")
        return 2
    shape = (121, 81, 33)
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(np.array([-20.0, -10.0, -4.0]), np.array([40.0, 10.0, 4.0])), shape
    )
    target = jnp.sqrt(grid.states[..., 0] ** 2 + grid.states[..., 2] ** 2) - 1.0
    # WENO5 + TVD-RK3, local Lax-Friedrichs, and V = min(V, g) after every step: the
    # scheme of docs/model.md section 2 (hj_reachability's defaults are global Lax-Friedrichs
    # and no tube post-processing).
    settings = hj.SolverSettings.with_accuracy(
        "very_high",
        artificial_dissipation_scheme=hj.artificial_dissipation.local_lax_friedrichs,
        value_postprocessor=lambda t, v: jnp.minimum(v, target),
    )
    dynamics = CyclistVehicle()
    print(f"hj_reachability {getattr(hj, '__version__', '?')}, jax {jax.__version__}, devices {jax.devices()}")
    for run in ("first (with JIT compilation)", "second"):
        start = time.perf_counter()
        values = hj.step(settings, dynamics, grid, 0.0, target, -3.0, progress_bar=False)
        values.block_until_ready()
        print(f"{run}: {time.perf_counter() - start:.2f} s for {np.prod(shape)} nodes")
    values = np.asarray(values)
    print(f"unsafe volume: {100.0 * (values <= 0).mean():.2f} %")
    try:
        ours = np.load(ARTIFACT)
    except FileNotFoundError:
        print(f"no {ARTIFACT}: run `cyclesafe --config config/reference-grid.toml precompute --values-only`")
        return 0
    if ours.shape != values.shape:
        print(f"{ARTIFACT} has shape {ours.shape}, not {values.shape}: not compared")
        return 0
    compare("V_T, single solve", ours, values)
    # The tube: 0.1 s pieces, the minimum over time after each, as cyclesafe keeps it.
    try:
        tube = np.load(TUBE)
    except FileNotFoundError:
        print(f"no {TUBE}: the tube is not compared")
        return 0
    start = time.perf_counter()
    v = target
    slices = {}
    for k in range(1, round(3.0 / STEP) + 1):
        nxt = hj.step(settings, dynamics, grid, -(k - 1) * STEP, v, -k * STEP, progress_bar=False)
        v = jnp.minimum(nxt, v)
        if k % 10 == 0:
            slices[k // 10] = np.asarray(v)
    print(f"tube in 0.1 s pieces with the minimum over time: {time.perf_counter() - start:.2f} s")
    for seconds, theirs in slices.items():
        compare(f"V_tau at tau = {seconds} s", tube[round(seconds / STEP) - 1], theirs)
    return 0


class SpeedGame(hj.dynamics.Dynamics):
    """d/dt (dx, vc, dy, v) = (vc - v cos psi, a_c, w_c - v sin psi, a_v); the vehicle
    (a_v in [-4, 2] m/s^2, |psi| <= 0.1 rad) maximises, the nominal cyclist (a_c in [-2, 1]
    m/s^2, w_c in [-0.5, 0.5] m/s) minimises; a_v >= 0 at v = 0 and <= 0 at 30 m/s, a_c >= 0
    at vc = 0 and <= 0 at 15 m/s (docs/model.md section 7)."""

    A_V, MAX_YAW, V_MAX = (-4.0, 2.0), 0.1, 30.0
    A_C, W_C, VC_MAX = (-2.0, 1.0), (-0.5, 0.5), 15.0
    AT_END = 1e-3

    def __init__(self):
        super().__init__(
            control_mode="max",
            disturbance_mode="min",
            control_space=hj.sets.Box(jnp.array([self.A_V[0], -self.MAX_YAW]), jnp.array([self.A_V[1], self.MAX_YAW])),
            disturbance_space=hj.sets.Box(jnp.array([self.A_C[0], self.W_C[0]]), jnp.array([self.A_C[1], self.W_C[1]])),
        )

    def accel_bounds(self, speed, bounds, top):
        lo = jnp.where(speed <= self.AT_END, jnp.maximum(bounds[0], 0.0), bounds[0])
        hi = jnp.where(speed >= top - self.AT_END, jnp.minimum(bounds[1], 0.0), bounds[1])
        return lo, hi

    def __call__(self, state, control, disturbance, time):
        vc, v = state[1], state[3]
        a_v, psi = control
        a_c, w_c = disturbance
        return jnp.array([vc - v * jnp.cos(psi), a_c, w_c - v * jnp.sin(psi), a_v])

    def optimal_control_and_disturbance(self, state, time, grad_value):
        p_dx, p_vc, p_dy, p_v = grad_value
        lo, hi = self.accel_bounds(state[3], self.A_V, self.V_MAX)
        a_v = jnp.where(p_v >= 0.0, hi, lo)
        # The maximiser of -(p_dx cos psi + p_dy sin psi) over |psi| <= max_yaw: along
        # -(p_dx, p_dy) when that lies within the cone, else the end away from p_dy.
        r = jnp.sqrt(p_dx**2 + p_dy**2)
        inside = (p_dx < 0.0) & (jnp.abs(p_dy) <= r * jnp.sin(self.MAX_YAW))
        end = jnp.where(p_dy > 0.0, -self.MAX_YAW, self.MAX_YAW)
        psi = jnp.where(inside, jnp.arctan2(-p_dy, -p_dx), end)
        c_lo, c_hi = self.accel_bounds(state[1], self.A_C, self.VC_MAX)
        a_c = jnp.where(p_vc >= 0.0, c_lo, c_hi)
        w_c = jnp.where(p_dy >= 0.0, self.W_C[0], self.W_C[1])
        return jnp.array([a_v, psi]), jnp.array([a_c, w_c])

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        del value, grad_value_box  # the same per-node bounds as cyclesafe's
        vc, v = state[1], state[3]
        lo, hi = self.accel_bounds(v, self.A_V, self.V_MAX)
        c_lo, c_hi = self.accel_bounds(vc, self.A_C, self.VC_MAX)
        sin_m, cos_m = np.sin(self.MAX_YAW), np.cos(self.MAX_YAW)
        return jnp.array([
            jnp.maximum(jnp.abs(vc - v), jnp.abs(vc - v * cos_m)),
            jnp.maximum(jnp.abs(c_lo), jnp.abs(c_hi)),
            jnp.maximum(jnp.abs(self.W_C[1] + v * sin_m), jnp.abs(self.W_C[0] - v * sin_m)),
            jnp.maximum(jnp.abs(lo), jnp.abs(hi)),
        ])


ARTIFACT_4D = "artifacts/reference-grid-4d/value_nominal.npy"
HORIZON_4D = 12.0
THEIRS_4D = "artifacts/reference-grid-4d/hj_reachability_value_nominal_{boundary}.npy"


# The boundary conditions hj_reachability may use: cyclesafe's (linear extrapolation from the
# two outermost nodes, src/reach/boundary.rs) and hj_reachability's default, which reflects
# the slope where the value falls towards an edge.
BOUNDARIES = {
    "linear": hj.boundary_conditions.extrapolate,
    "away-from-zero": hj.boundary_conditions.extrapolate_away_from_zero,
}


def weno5_scale_aware(values, spacing, boundary_condition):
    """hj_reachability's WENO5 with cyclesafe's epsilon (src/reach/upwind.rs): `1e-6` times
    the largest squared first difference of the node's six, instead of a fixed `1e-6`. The
    same weights `c_k / (S_k + eps)^2` and candidates otherwise."""
    n = values.shape[0]
    d = jnp.diff(boundary_condition(values, 3)) / spacing
    d = [d[k:k + n] for k in range(6)]
    eps = 1e-6 * jnp.max(jnp.stack([x * x for x in d]), axis=0) + 1e-20

    def combine(v1, v2, v3, v4, v5):
        phi = (v1 / 3 - 7 * v2 / 6 + 11 * v3 / 6, -v2 / 6 + 5 * v3 / 6 + v4 / 3, v3 / 3 + 5 * v4 / 6 - v5 / 6)
        s = (13 / 12 * (v1 - 2 * v2 + v3) ** 2 + 0.25 * (v1 - 4 * v2 + 3 * v3) ** 2,
             13 / 12 * (v2 - 2 * v3 + v4) ** 2 + 0.25 * (v2 - v4) ** 2,
             13 / 12 * (v3 - 2 * v4 + v5) ** 2 + 0.25 * (3 * v3 - 4 * v4 + v5) ** 2)
        # c_k / (S_k + eps)^2 scaled by eps^2 (as cyclesafe evaluates it), which f32 holds
        # where eps^2 itself would underflow.
        w = [c / (sk / eps + 1) ** 2 for c, sk in zip((0.1, 0.6, 0.3), s)]
        return sum(wk * pk for wk, pk in zip(w, phi)) / sum(w)

    return combine(*d[:5]), combine(*d[:0:-1])


# The WENO5 epsilons the 4-D comparison may use: hj_reachability's own (a fixed 1e-6) and
# cyclesafe's scale-aware one (HJ_WENO=scale-aware).
WENO = {"fixed": hj.finite_differences.upwind_first.WENO5, "scale-aware": weno5_scale_aware}


def main_4d(boundary):
    if boundary not in BOUNDARIES:
        print(f"unknown boundary {boundary!r}: {' or '.join(BOUNDARIES)}")
        return 2
    shape = (81, 41, 21, 16)
    lo, hi = np.array([-20.0, 0.0, -4.0, 0.0]), np.array([40.0, 15.0, 4.0, 30.0])
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(lo, hi), shape, boundary_conditions=(BOUNDARIES[boundary],) * len(shape)
    )
    target = jnp.sqrt(grid.states[..., 0] ** 2 + grid.states[..., 2] ** 2) - 1.0
    weno = os.environ.get("HJ_WENO", "fixed")
    settings = hj.SolverSettings(
        upwind_scheme=WENO[weno],
        time_integrator=hj.time_integration.third_order_total_variation_diminishing_runge_kutta,
        artificial_dissipation_scheme=hj.artificial_dissipation.local_lax_friedrichs,
        value_postprocessor=lambda t, v: jnp.minimum(v, target),
    )
    dynamics = SpeedGame()
    print(f"hj_reachability {getattr(hj, '__version__', '?')}, jax {jax.__version__}, devices {jax.devices()}")
    print(f"the game with speed on {' x '.join(map(str, shape))} = {np.prod(shape)} nodes, {HORIZON_4D} s, "
          f"boundary: {boundary} extrapolation, WENO5 epsilon: {weno}")
    steps = os.environ.get("HJ_STEPS", "own")
    if steps not in ("own", "equal"):
        print(f"unknown HJ_STEPS {steps!r}: own or equal")
        return 2
    # hj_reachability's own stepping takes CFL-sized steps and a shorter last one in each
    # piece; `equal` splits each piece into the fewest equal steps no longer than the CFL
    # step, as cyclesafe does (src/reach/solver.rs), so that both take the same steps.
    rate = jnp.max(jnp.sum(jax.vmap(lambda x: dynamics.partial_max_magnitudes(x, 0.0, None, None))(
        grid.states.reshape(-1, 4)) / jnp.array(grid.spacings), axis=-1))
    sub = int(np.ceil(STEP / (0.75 / float(rate)))) if steps == "equal" else 1
    print(f"time steps: {steps} ({sub} per {STEP} s piece)" if steps == "equal" else "time steps: hj_reachability's own")
    start = time.perf_counter()
    v = target
    for k in range(1, round(HORIZON_4D / STEP) + 1):
        nxt = v
        for m in range(sub):
            t0, t1 = -((k - 1) * STEP + m * STEP / sub), -((k - 1) * STEP + (m + 1) * STEP / sub)
            nxt = hj.step(settings, dynamics, grid, t0, nxt, t1, progress_bar=False)
        v = jnp.minimum(nxt, v)
    v.block_until_ready()
    theirs_s = time.perf_counter() - start
    theirs = np.asarray(v)
    print(f"hj_reachability: {theirs_s:.1f} s (0.1 s pieces, the minimum over time after each; JIT included)")
    # Kept beside cyclesafe's, so that differences can be looked at without solving again.
    kept = kept_path(boundary)
    np.save(kept, theirs)
    print(f"hj_reachability's value written to {kept}")
    print(f"unsafe volume: {100.0 * (theirs <= 0).mean():.2f} %")
    try:
        ours = np.load(ARTIFACT_4D)
        meta = json.load(open(ARTIFACT_4D.replace(".npy", ".json")))
    except FileNotFoundError:
        print(f"no {ARTIFACT_4D}: run `cyclesafe --config config/reference-grid-4d.toml precompute --values-only`")
        return 0
    if ours.shape != theirs.shape or abs(meta["horizon"] - HORIZON_4D) > 1e-9:
        print(f"{ARTIFACT_4D}: shape {ours.shape} at {meta['horizon']} s, not {theirs.shape} at {HORIZON_4D} s")
        return 1
    ours_s = meta["wall_time_s"]
    print(f"cyclesafe: {ours_s:.2f} s (its solve, from the sidecar): hj_reachability / cyclesafe = {theirs_s / ours_s:.1f}")
    diff = np.abs(ours - theirs)
    inner = diff[3:-3, 3:-3, 3:-3, 3:-3]
    agree = ((ours <= 0) == (theirs <= 0)).mean()
    print(f"max |dV| at nodes three or more from every edge: {inner.max():.4f} m (mean {inner.mean():.5f} m); "
          f"everywhere {diff.max():.4f} m; unsafe/safe labels agree on {100.0 * agree:.3f} % of nodes")
    worst = np.unravel_index(np.argmax(np.pad(inner, 3)), diff.shape)
    print(f"largest interior difference at node {tuple(int(i) for i in worst)}: "
          f"(dx, vc, dy, v) = {tuple(round(float(x), 3) for x in np.asarray(grid.states[worst]))}")
    where_differ(ours, theirs)
    return 0


def where_differ(ours, theirs, bound=0.02):
    """Where the two 4-D values differ by more than `bound`: the largest difference at the
    nodes `m` or more from every edge, for each m, and the axes' nodes of those over the bound
    three or more from every edge."""
    diff = np.abs(ours - theirs)
    for m in range(3, 8):
        inner = diff[(slice(m, -m),) * diff.ndim]
        print(f"  {m} or more nodes from every edge: max |dV| {inner.max():.4f} m")
    inner = diff[(slice(3, -3),) * diff.ndim]
    over = np.argwhere(inner > bound) + 3
    values = ours[tuple(over.T)]
    print(f"  {len(over)} nodes three or more from every edge differ by more than {bound} m"
          + (f", with V in [{values.min():.1f}, {values.max():.1f}] m" if len(over) else ""))
    for k, name in enumerate(["dx", "vc", "dy", "v"]):
        if len(over):
            print(f"    their {name} nodes: {sorted(set(int(i) for i in over[:, k]))}")
    band = np.abs(ours) <= 2.0
    inner_band = band[(slice(3, -3),) * diff.ndim]
    print(f"  where |V| <= 2 m: max |dV| {diff[band].max():.4f} m at all nodes, "
          f"{inner[inner_band].max():.4f} m three or more from every edge")


def kept_path(boundary):
    """Where a 4-D solve of hj_reachability is kept: named by its boundary, and by its WENO5
    epsilon and time steps where they are not hj_reachability's own."""
    weno, steps = os.environ.get("HJ_WENO", "fixed"), os.environ.get("HJ_STEPS", "own")
    return THEIRS_4D.format(boundary=boundary + ("" if weno == "fixed" else f"_{weno}")
                            + ("" if steps == "own" else f"_{steps}-steps"))


def compare_kept_4d(boundary):
    """The comparison of the kept arrays alone, without solving again."""
    kept = kept_path(boundary)
    ours, theirs = np.load(ARTIFACT_4D), np.load(kept)
    print(f"{ARTIFACT_4D} against {kept}")
    where_differ(ours, theirs)
    return 0


def compare(what, ours, theirs):
    diff = np.abs(ours - theirs)
    # Away from the grid's edges the two boundary extrapolations do not matter.
    inner = diff[5:-5, 5:-5, 5:-5]
    agree = ((ours <= 0) == (theirs <= 0)).mean()
    print(f"{what}: cyclesafe vs hj_reachability max |dV| {diff.max():.4f} m (interior {inner.max():.4f} m), "
          f"mean {diff.mean():.5f} m; unsafe/safe labels agree on {100.0 * agree:.3f} % of nodes")


if __name__ == "__main__":
    sys.exit(main())
