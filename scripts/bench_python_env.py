"""Step throughput from Python: cyclesafe's CyclistPassing (one environment, and the vector
form stepping many in one call) beside highway-env's highway-fast-v0, on this machine, with
random actions and resets as episodes end. Prints steps/s of each round and the medians.

Run by scripts/bench-python-env.sh (which builds the wheel, installs highway-env and makes
the profile's data and artifacts; the working directory is where they are)."""

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import cyclesafe.envs  # noqa: F401  (registers cyclesafe/CyclistPassing-v0)


def single(env, steps: int, seed: int) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector(env, steps: int, seed: int) -> float:
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n = env.num_envs
    calls = max(1, steps // n)
    actions = rng.integers(env.single_action_space.n, size=(calls, n))
    start = time.perf_counter()
    for k in range(calls):
        env.step(actions[k])
    return calls * n / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=20000, help="cyclesafe steps per round")
    p.add_argument("--highway-steps", type=int, default=1000, help="highway-env steps per round")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--profile", default=None, help="the configuration profile (default: the default one)")
    a = p.parse_args()
    import highway_env  # noqa: F401  (registers highway-fast-v0)

    profile = None if a.profile in (None, "default") else a.profile
    ours = gym.make("cyclesafe/CyclistPassing-v0", profile=profile)
    vec = gym.make_vec(
        "cyclesafe/CyclistPassing-v0", num_envs=a.num_envs, vectorization_mode="vector_entry_point", profile=profile
    )
    highway = gym.make("highway-fast-v0")
    rates: dict[str, list[float]] = {"cyclesafe": [], f"cyclesafe vector x{a.num_envs}": [], "highway-fast-v0": []}
    for r in range(a.rounds):
        rates["cyclesafe"].append(single(ours, a.steps, r))
        rates[f"cyclesafe vector x{a.num_envs}"].append(vector(vec, 10 * a.steps, r))
        rates["highway-fast-v0"].append(single(highway, a.highway_steps, r))
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.0f} steps/s" for k, v in rates.items()), flush=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    base = med["highway-fast-v0"]
    print("median steps/s (environment steps per second of wall time, one Python thread):")
    for k, v in med.items():
        print(f"  {k:<28} {v:>12.0f}   {v / base:8.1f} x highway-fast-v0")


if __name__ == "__main__":
    main()
