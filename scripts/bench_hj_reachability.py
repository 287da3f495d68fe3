"""The reference point of the solver benchmark: hj_reachability 0.7.0 (JAX on CPU) on the
same problem, grid and scheme as `cyclesafe bench solver` (WENO5 + TVD-RK3 + local
Lax-Friedrichs, CFL 0.75, T = 3 s, the reference grid 121 x 81 x 33 with dv in [-10, 10]),
and a cross-check of the values and of the tube.

Run through scripts/bench-hj-reachability.sh, which installs the packages and computes
cyclesafe's value function on the reference grid (artifacts/reference-grid/). Prints the wall
time of a first call (with JIT compilation) and of a second call, and how far cyclesafe's
values are from hj_reachability's: at T = 3 s against hj_reachability's single solve, and at
1, 2 and 3 s against hj_reachability solved in 0.1 s pieces with the minimum over time kept
after each (the tube of docs/model.md section 2, as cyclesafe solves it).
"""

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


def compare(what, ours, theirs):
    diff = np.abs(ours - theirs)
    # Away from the grid's edges the two boundary extrapolations do not matter.
    inner = diff[5:-5, 5:-5, 5:-5]
    agree = ((ours <= 0) == (theirs <= 0)).mean()
    print(f"{what}: cyclesafe vs hj_reachability max |dV| {diff.max():.4f} m (interior {inner.max():.4f} m), "
          f"mean {diff.mean():.5f} m; unsafe/safe labels agree on {100.0 * agree:.3f} % of nodes")


if __name__ == "__main__":
    sys.exit(main())
