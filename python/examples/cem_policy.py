"""Train a policy on the Gymnasium environment with any learner, export it as ONNX and
score it in Table I: here the cross-entropy method over a linear Q-network
(scores = observation @ W + b, the action of the largest score), in NumPy, evaluated in
cyclesafe's vector environment, written with the onnx package.

    python python/examples/cem_policy.py --out cem.onnx          # in a folder with data and artifacts
    cyclesafe evaluate --policy cem=cem.onnx --no-store          # its row of Table I

Each generation draws `population` networks around the mean, runs each in its own slot of
the vector environment for `episodes` episodes of the training split, and refits the mean
and spread to the best quarter.
"""

import argparse

import gymnasium as gym
import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

import cyclesafe  # noqa: F401  (registers cyclesafe/CyclistPassing-v0)

OBS, ACTIONS = 7, 35


def returns(vec, params: np.ndarray, episodes: int, seed: int) -> np.ndarray:
    """The mean return of each network (one per slot) over its first `episodes` episodes."""
    w = params[:, : OBS * ACTIONS].reshape(-1, OBS, ACTIONS)
    b = params[:, OBS * ACTIONS :]
    obs, _ = vec.reset(seed=seed)
    total = np.zeros(len(params))
    done = np.zeros(len(params), dtype=int)
    while done.min() < episodes:
        actions = np.argmax(np.einsum("pi,pia->pa", obs, w) + b, axis=1)
        obs, reward, terminated, truncated, _ = vec.step(actions)
        total += reward * (done < episodes)
        done += terminated | truncated
    return total / episodes


def export(params: np.ndarray, path: str) -> None:
    w = params[: OBS * ACTIONS].reshape(OBS, ACTIONS).astype(np.float32)
    b = params[OBS * ACTIONS :].astype(np.float32)
    graph = helper.make_graph(
        [helper.make_node("Gemm", ["observation", "W", "b"], ["scores"])],
        "cem-linear-q",
        [helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", OBS])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["batch", ACTIONS])],
        [numpy_helper.from_array(w, "W"), numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="cem_policy.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="cem.onnx")
    p.add_argument("--profile", default=None, help="the configuration profile, as --profile of cyclesafe")
    p.add_argument("--reward", default="ours", choices=["ours", "fisac19"])
    p.add_argument("--generations", type=int, default=40)
    p.add_argument("--population", type=int, default=64)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    vec = gym.make_vec(
        "cyclesafe/CyclistPassing-v0",
        num_envs=a.population,
        vectorization_mode="vector_entry_point",
        profile=a.profile,
        reward=a.reward,
    )
    rng = np.random.default_rng(a.seed)
    mean = np.zeros(OBS * ACTIONS + ACTIONS)
    std = np.full_like(mean, 0.5)
    elite = max(2, a.population // 4)
    for g in range(a.generations):
        params = mean + std * rng.standard_normal((a.population, mean.size))
        r = returns(vec, params, a.episodes, seed=a.seed + g)
        best = params[np.argsort(r)[-elite:]]
        mean, std = best.mean(axis=0), best.std(axis=0) + 0.02
        print(f"generation {g + 1}: mean return {r.mean():.2f}, best {r.max():.2f}", flush=True)
    export(mean, a.out)
    print(f"wrote {a.out}: score it with `cyclesafe evaluate --policy cem={a.out}`")


if __name__ == "__main__":
    main()
