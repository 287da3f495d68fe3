"""The Python package against the command line: the same answers, bit for bit, on a batch of
states; the Gymnasium environment passes Gymnasium's checker and is reproducible; a policy
written in Python is scored in Table I, and bad policy files are refused."""

import csv
import io
import math
import pathlib
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import onnx
import pytest
from gymnasium.utils.env_checker import check_env
from onnx import TensorProto, helper, numpy_helper

import cyclesafe
from cyclesafe.envs import CyclistPassing, CyclistPassingVector


def states(seed: int = 3, n: int = 300) -> np.ndarray:
    """Random states (dx, dv, dy, speed) over and beyond the quick grid (dx in [-20, 40], the
    cyclist's speed dv + speed in [0, 15], dy in [-4, 4], speed in [0, 30]), grid nodes among
    them."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0, 30, n)
    s = np.column_stack([rng.uniform(-30, 50, n), rng.uniform(-2, 17, n) - speed, rng.uniform(-5, 5, n), speed])
    # Nodes: dx = -20 + 2 i, v_c = 3 j, dy = -4 + k, v = 5 l.
    s[:10] = [[-20 + 2 * k, 3 * (k % 6) - 5 * (k % 7), -4 + k % 9, 5 * (k % 7)] for k in range(10)]
    return s


def cli_values(fixture, s: np.ndarray, *extra: str) -> list[dict]:
    path = fixture.root / "states.csv"
    np.savetxt(path, s, delimiter=",", header="dx,dv,dy,speed", comments="", fmt="%.17g")
    out = fixture.run("value", "--csv", str(path), *extra).stdout
    return list(csv.DictReader(io.StringIO(out)))


def number(text: str) -> float:
    return math.inf if text == "" else float(text)


@pytest.mark.parametrize("name", ["nominal", "comfort"])
@pytest.mark.parametrize("horizon", [None, 1.55])
def test_value_function_answers_what_the_command_line_answers(fixture, name, horizon):
    vf = cyclesafe.ValueFunction.load(fixture.artifacts, name)
    assert vf.name == name and vf.game == "speed-4d" and vf.converged
    assert vf.axes == ["dx", "vc", "dy", "v"] and 0 < vf.horizons[-1] <= vf.horizon
    s = states()
    extra = ["--function", name] + ([] if horizon is None else ["--horizon", str(horizon)])
    rows = cli_values(fixture, s, *extra)
    assert len(rows) == len(s)
    q = vf.query(s, horizon=horizon)
    np.testing.assert_array_equal(q["value"], [float(r["value"]) for r in rows])
    np.testing.assert_array_equal(q["gradient"], [[float(r[f"grad_{a}"]) for a in vf.axes] for r in rows])
    np.testing.assert_array_equal(
        q["optimal_control"], [[float(r["accel"]), float(r["lateral_velocity"]), float(r["yaw"])] for r in rows]
    )
    np.testing.assert_array_equal(q["time_to_unsafe"], [number(r["time_to_unsafe"]) for r in rows])
    np.testing.assert_array_equal(q["unsafe"], [r["unsafe"] == "true" for r in rows])
    np.testing.assert_array_equal(q["inside"], [r["inside"] == "true" for r in rows])
    # The one-purpose methods give the same numbers.
    np.testing.assert_array_equal(vf.value(s, horizon), q["value"])
    np.testing.assert_array_equal(vf.gradient(s, horizon), q["gradient"])
    np.testing.assert_array_equal(vf.optimal_control(s, horizon), q["optimal_control"])
    np.testing.assert_array_equal(vf.time_to_unsafe(s), q["time_to_unsafe"])
    # Both kinds of state occur in the batch.
    assert q["unsafe"].any() and not q["unsafe"].all() and not q["inside"].all()


def test_scene_answers_what_the_command_line_answers(fixture):
    """A scene's value from Python equals `cyclesafe scene --csv`'s, scene by scene; a scene
    of one is the cyclist's own value; the scene's value is the smallest of its cyclists'."""
    vf = cyclesafe.ValueFunction.load(fixture.artifacts)
    rng = np.random.default_rng(5)
    rows, scenes = [], []
    for scene in range(40):
        k = 1 + scene % 4
        speed = float(rng.uniform(0, 30))
        cyclists = np.column_stack([rng.uniform(-10, 30, k), rng.uniform(0, 15, k) - speed, rng.uniform(-3, 3, k)])
        scenes.append((speed, cyclists))
        rows += [[scene, *c, speed] for c in cyclists]
    path = fixture.root / "scenes.csv"
    np.savetxt(path, np.array(rows), delimiter=",", header="scene,dx,dv,dy,speed", comments="", fmt="%.17g")
    out = list(csv.DictReader(io.StringIO(fixture.run("scene", "--csv", str(path), "--conflict").stdout)))
    assert len(out) == len(scenes)
    for row, (speed, cyclists) in zip(out, scenes):
        answer = vf.scene(cyclists, speed=speed, conflict=True)
        np.testing.assert_array_equal(answer["values"], vf.value(np.column_stack([cyclists, np.full(len(cyclists), speed)])))
        assert answer["value"] == float(row["value"]) == answer["values"].min()
        assert answer["critical"] + 1 == int(row["critical"]) and answer["critical"] == int(np.argmin(answer["values"]))
        assert str(answer["conflict"]).lower() == row["conflict"]
        assert "no certificate" in answer["conflict_scope"]
        assert vf.scene(cyclists, speed=speed)["conflict"] is None
    # Without the speed the game with speed refuses; bad scenes are refused naming the row.
    with pytest.raises(ValueError, match="speed"):
        vf.scene(scenes[1][1])
    with pytest.raises(ValueError, match="same state as row 0"):
        vf.scene(np.array([[5.0, -1.0, 1.0], [5.0, -1.0, 1.0]]), speed=10.0)
    with pytest.raises(ValueError, match="shape"):
        vf.scene(np.zeros((0, 3)), speed=10.0)


def test_value_function_known_answers_and_refusals(fixture):
    vf = cyclesafe.ValueFunction.load(fixture.artifacts / "value_nominal.npy")
    # Inside the collision disc: V = -r there and the cyclist needs no time at all.
    here = np.array([[0.0, 0.0, 0.0, 10.0]])
    assert vf.value(here)[0] < 0 and vf.time_to_unsafe(here)[0] == 0.0
    # The node values are the grid's, and V at a node is the node's value: the first node is
    # (dx, v_c, dy, v) = (-20, 0, -4, 0), the state (dx, dv, dy, speed) = (-20, 0, -4, 0).
    grid = vf.grid
    node = [lo for lo, _, _ in grid]
    assert vf.values.shape == tuple(n for _, _, n in grid)
    assert vf.value(np.array([node]))[0] == np.float64(vf.values[0, 0, 0, 0])
    # The lateral velocity of the control is v sin(yaw).
    u = vf.optimal_control([[10.0, -2.0, 0.5, 12.0]])[0]
    assert abs(u[1] - 12.0 * math.sin(u[2])) < 1e-12 and abs(u[2]) <= 0.1 + 1e-12
    # Lists and float32 arrays are accepted; bad shapes, non-finite rows, missing or
    # impossible speeds and horizons are not.
    assert vf.value([[10.0, -2.0, 0.5, 12.0]]).shape == (1,)
    assert vf.value(np.array([[10.0, -2.0, 0.5, 12.0]], dtype=np.float32)).shape == (1,)
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        vf.value(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="row 1 is not finite"):
        vf.value([[1.0, 2.0, 3.0, 4.0], [math.nan, 0.0, 0.0, 4.0]])
    with pytest.raises(ValueError, match=r"row 0: .*give the speed.*\(n, 4\)"):
        vf.value([[10.0, -2.0, 0.5]])
    with pytest.raises(ValueError, match=r"row 1: the speed 31 m/s lies outside \[0, 30\]"):
        vf.value([[10.0, -2.0, 0.5, 3.0], [10.0, -2.0, 0.5, 31.0]])
    with pytest.raises(ValueError, match=r"horizon 99.*\[0, "):
        vf.value(here, horizon=99.0)
    with pytest.raises(FileNotFoundError, match="give an artifacts folder"):
        cyclesafe.ValueFunction.load(fixture.root / "nowhere")
    (fixture.root / "empty").mkdir(exist_ok=True)
    with pytest.raises(RuntimeError, match="missing"):
        cyclesafe.ValueFunction.load(fixture.root / "empty")
    with pytest.raises(ValueError, match="does not match"):
        cyclesafe.ValueFunction.load(fixture.artifacts / "value_nominal.npy", "comfort")


def test_comfort_model_classifies_as_the_command_line_does(fixture):
    rng = np.random.default_rng(5)
    samples = np.column_stack(
        [rng.uniform(-10, 10, 200), rng.uniform(-5, 5, 200), rng.uniform(-2.5, 2.5, 200), rng.uniform(-2, 2, 200)]
    ).astype(np.float32)
    path = fixture.root / "samples.csv"
    np.savetxt(path, samples, delimiter=",", header="dx,dv,dy,da", comments="", fmt="%.9g")
    rows = list(csv.DictReader(io.StringIO(fixture.run("classify", "--csv", str(path)).stdout)))
    model = cyclesafe.ComfortModel.load(fixture.artifacts)
    errors, labels = model.classify(samples)
    np.testing.assert_array_equal(errors, np.array([float(r["error"]) for r in rows], dtype=np.float32))
    assert labels == [r["label"] for r in rows]
    assert set(labels) <= {"target", "outlier"}
    assert all((e > model.threshold) == (lab == "outlier") for e, lab in zip(errors, labels))


def test_the_environment_passes_gymnasiums_checker(fixture):
    env = gym.make("cyclesafe/CyclistPassing-v0", split="train", reward="ours", profile="quick", render_mode="rgb_array")
    assert isinstance(env.unwrapped, CyclistPassing)
    check_env(env.unwrapped, skip_render_check=False)
    assert env.action_space.n == 35 and env.observation_space.shape == (7,)
    obs, info = env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (240, 640, 3) and frame.dtype == np.uint8 and frame.std() > 0
    # Either reward, any split of the store; a bad name is refused.
    made = gym.make("cyclesafe/CyclistPassing-v0", profile="quick", reward="fisac19", split="test")
    assert len(made.unwrapped.simulator.event_ids) == 10
    with pytest.raises(ValueError, match="reward"):
        CyclistPassing(profile="quick", reward="best")


def rollout(env, seed: int, steps: int = 400):
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [(obs.tolist(), info["event_id"])]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        out.append((obs.tolist(), reward, terminated, truncated, info["ending"]))
        if terminated or truncated:
            obs, info = env.reset()
            out.append((obs.tolist(), info["event_id"]))
    return out


def test_seeds_make_the_environment_reproducible(fixture):
    a = rollout(CyclistPassing(profile="quick"), seed=7)
    b = rollout(CyclistPassing(profile="quick"), seed=7)
    c = rollout(CyclistPassing(profile="quick"), seed=8)
    assert a == b
    assert a != c
    endings = {step[4] for step in a if len(step) == 5 and step[4] is not None}
    assert endings, "400 random steps end some episodes"
    assert endings <= set(cyclesafe.envs.ENDINGS)


def test_the_vector_form_steps_like_single_environments(fixture):
    n = 6
    vec = gym.make_vec("cyclesafe/CyclistPassing-v0", num_envs=n, vectorization_mode="vector_entry_point", profile="quick")
    assert isinstance(vec, CyclistPassingVector) and vec.num_envs == n
    obs, _ = vec.reset(seed=3)
    sim = vec.simulator
    singles = []
    for i in range(n):
        env = CyclistPassing(profile="quick")
        env.reset(seed=0)
        singles.append(env)
    # Replay each vector slot's event in a single environment with the same actions.
    events = [sim.info(i)["event_id"] for i in range(n)]
    for env, event, o in zip(singles, events, obs):
        first, _ = env.reset(options={"event_id": event})
        np.testing.assert_array_equal(first, o)
    rng = np.random.default_rng(0)
    live = [True] * n
    for _ in range(300):
        ended = [not x for x in live]
        actions = rng.integers(35, size=n)
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        for i, env in enumerate(singles):
            if ended[i]:
                continue
            o, r, term, trunc, _ = env.step(int(actions[i]))
            np.testing.assert_array_equal(obs[i], o)
            assert (rewards[i], terminated[i], truncated[i]) == (r, term, trunc)
            if term or trunc:
                live[i] = False
                assert infos["_ending"][i]
        if not any(live):
            break
    assert not any(live), "every slot's episode ended within 300 steps"
    # Next-step autoreset: the step after the last ending starts each such slot on a new
    # event, with reward 0, neither flag, and the event's first observation.
    obs, rewards, terminated, truncated, _ = vec.step(rng.integers(35, size=n))
    fresh = [i for i in range(n) if sim.info(i)["steps"] == 0]
    assert fresh, "the slots whose episodes ended at the last step start again"
    for i in fresh:
        assert (rewards[i], terminated[i], truncated[i]) == (0.0, False, False)
        first, _ = singles[i].reset(options={"event_id": sim.info(i)["event_id"]})
        np.testing.assert_array_equal(obs[i], first)


def test_seeds_make_the_vector_form_reproducible(fixture):
    def run(seed):
        vec = CyclistPassingVector(num_envs=4, profile="quick")
        obs, _ = vec.reset(seed=seed)
        rng = np.random.default_rng(1)
        out = [obs.copy()]
        for _ in range(150):
            obs, rewards, terminated, truncated, _ = vec.step(rng.integers(35, size=4))
            out.append(np.concatenate([obs.ravel(), rewards, terminated, truncated]))
        return np.concatenate([x.ravel() for x in out]), vec.np_random_seed

    (a, seed_a), (b, _), (c, _) = run(5), run(np.int64(5)), run(6)
    np.testing.assert_array_equal(a, b)
    assert seed_a == 5 and not np.array_equal(a, c)
    with pytest.raises(RuntimeError, match="not been reset"):
        CyclistPassingVector(num_envs=2, profile="quick").step([0, 0])
    # A refused step changes nothing: the run goes on as if it had not been asked.
    vec = CyclistPassingVector(num_envs=4, profile="quick")
    obs, _ = vec.reset(seed=5)
    with pytest.raises(ValueError, match="action 99"):
        vec.step([0, 99, 0, 0])
    rng = np.random.default_rng(1)
    out = [obs.copy()]
    for _ in range(150):
        obs, rewards, terminated, truncated, _ = vec.step(rng.integers(35, size=4))
        out.append(np.concatenate([obs.ravel(), rewards, terminated, truncated]))
    np.testing.assert_array_equal(np.concatenate([x.ravel() for x in out]), a)


def linear_policy(path: pathlib.Path, inputs: int = 7, outputs: int = 35, name: str = "observation", prefer: int = 0):
    """A Q-network written with the onnx package: scores = observation @ W + b, b preferring
    action `prefer`, W small (so the observation matters a little)."""
    rng = np.random.default_rng(11)
    w = (0.01 * rng.standard_normal((inputs, outputs))).astype(np.float32)
    b = np.zeros(outputs, dtype=np.float32)
    b[prefer] = 1.0
    graph = helper.make_graph(
        [helper.make_node("Gemm", [name, "W", "b"], ["scores"])],
        "linear-policy",
        [helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", inputs])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["batch", outputs])],
        [numpy_helper.from_array(w, "W"), numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def test_a_python_policy_is_scored_in_table_one(fixture):
    env = CyclistPassing(profile="quick")
    steady = next(i for i, (a, yaw) in enumerate(env.simulator.actions) if a == 0.0 and yaw == 0.0)
    path = linear_policy(fixture.root / "steady.onnx", prefer=steady)
    out = fixture.run("evaluate", "--policy", f"steady={path}", "--no-store").stdout
    assert "your steady" in out
    for row in ("| steady | 0 |", "| steady - human |", "| steady - fisac19 |", "| steady - ours |"):
        assert row in out, f"{row} in\n{out}"


def garbage(path: pathlib.Path) -> pathlib.Path:
    path.write_bytes(b"this is not an ONNX model")
    return path


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: garbage(p), "not an ONNX model"),
        (lambda p: linear_policy(p, inputs=5), r"input `observation` has shape \[batch, 5\]; the contract is \[batch, 7\]"),
        (lambda p: linear_policy(p, outputs=9), r"has shape \[batch, 9\]; the contract is \[batch, 35\]"),
        (lambda p: linear_policy(p, name="x"), "its input is named `x`"),
    ],
    ids=["malformed", "wrong-input-shape", "wrong-output-shape", "wrong-name"],
)
def test_a_policy_that_breaks_the_contract_is_refused(fixture, make, message):
    path = make(fixture.root / "bad.onnx")
    done = fixture.run("evaluate", "--policy", f"bad={path}", "--no-store", check=False)
    assert done.returncode != 0
    assert "does not meet the policy contract" in done.stderr
    assert re.search(message, done.stderr), done.stderr
    assert "Table I" not in done.stdout, "nothing was evaluated"


def test_the_example_learner_trains_on_the_environment_and_exports_a_scorable_policy(fixture):
    script = pathlib.Path(__file__).resolve().parents[1] / "examples" / "cem_policy.py"
    out = fixture.root / "cem.onnx"
    args = ["--profile", "quick", "--generations", "2", "--population", "4", "--episodes", "1", "--out", str(out)]
    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "generation 2:" in done.stdout
    table = fixture.run("evaluate", "--policy", f"cem={out}", "--no-store").stdout
    assert "| cem | 0 |" in table and "| cem - ours |" in table


def test_the_frame_example_writes_a_png_of_the_scene(fixture):
    script = pathlib.Path(__file__).resolve().parents[1] / "examples" / "render_frame.py"
    out = fixture.root / "frame.png"
    args = ["--profile", "quick", "--steps", "3", "--out", str(out)]
    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 1000


def test_the_environment_replays_scenes_with_all_their_cyclists(fixture):
    # A store of the quick profile's events, all of them in scenes of 1 to 4 cyclists.
    sets = ["store.url=sqlite://data/quick-scenes.sqlite", "generator.scene_share=1"]
    fixture.run(*[a for s in sets for a in ("--set", s)], "data", "ensure")
    plain = CyclistPassing(profile="quick", overrides=sets)
    env = CyclistPassing(profile="quick", overrides=sets, scenes=True, nearest=3)
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (7 + 2 * 4,)
    scenes, events = env.simulator.event_ids, plain.simulator.event_ids
    assert len(scenes) < len(events) and set(scenes) <= set(events), "a scene is one episode under its first event"
    # Held at constant speed, some scene shows a second cyclist: the observation then holds
    # it as (1, dx, dv, dy) after the critical cyclist's seven entries.
    keep = next(i for i, (a, yaw) in enumerate(env.simulator.actions) if a == 0 and yaw == 0)
    seen_two = False
    for scene in scenes[:20]:
        obs, info = env.reset(options={"event_id": scene})
        while True:
            if info["cyclists"] >= 2:
                seen_two = True
                assert obs[7] == 1.0 and obs.shape == (15,)
                assert obs[11] == (1.0 if info["cyclists"] >= 3 else 0.0)
            else:
                assert (obs[7:] == 0).all()
            obs, _, terminated, truncated, info = env.step(keep)
            if terminated or truncated:
                break
        if seen_two:
            break
    assert seen_two, "some scene of the first 20 shows two cyclists at once"
    frame = CyclistPassing(profile="quick", overrides=sets, scenes=True, render_mode="rgb_array")
    frame.reset(options={"event_id": scene})
    assert frame.render().shape == (240, 640, 3)
    with pytest.raises(ValueError, match="nearest"):
        CyclistPassing(profile="quick", overrides=sets, scenes=True, nearest=0)
