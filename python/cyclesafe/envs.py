"""Gymnasium environments on cyclesafe's navigation simulator (docs/python.md).

``CyclistPassing`` (registered as ``cyclesafe/CyclistPassing-v0``) replays the recorded
cyclist events of a split of the store around an automated vehicle driven by the 35
discrete actions that cyclesafe's trained policies use. The observation is theirs too:
seven float32 entries, each over its scale (``OBSERVATION_SCALE``): dx [m], dv [m/s],
dy [m], the vehicle's speed [m/s], its distances to the left and right lane lines [m] and
to the goal [m]. The reward is docs/model.md section 4's, its safety term from the value
function of ``reward``: ``"fisac19"`` (V_nominal) or ``"ours"`` (V_comfort). An episode
terminates at the goal, a collision or leaving the road and is truncated at the event's
time limit.

``CyclistPassingVector`` steps ``num_envs`` of them in one call into Rust, with Gymnasium's
next-step autoreset: ``gymnasium.make_vec("cyclesafe/CyclistPassing-v0", num_envs=64,
vectorization_mode="vector_entry_point")``.

With ``scenes=True`` each episode is one of the split's scenes (docs/model.md section 5a):
every cyclist of it replayed, the episode ending at a collision with any of them, the
reward's safety term and the observation those of the critical cyclist (the smallest
value). ``nearest=k`` appends the ``k - 1`` other cyclists nearest the vehicle, each as
``(seen, dx, dv, dy)`` over the scales (zeros where the scene has fewer): ``7 + 4 (k - 1)``
entries, the first seven still the policies' observation.

Both read the configuration as the command line does (``profile``, ``config``,
``overrides``), relative to the working directory: the store's events (``cyclesafe data
ensure``) and the value function artifacts (``cyclesafe precompute``).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from ._native import ENDINGS, Simulator

__all__ = ["CyclistPassing", "CyclistPassingVector", "ENDINGS"]

_ENDING_NAMES = np.array([""] + list(ENDINGS), dtype=object)


def _spaces(sim: Simulator) -> tuple[spaces.Box, spaces.Discrete]:
    observation = spaces.Box(low=-np.inf, high=np.inf, shape=(sim.observation_size,), dtype=np.float32)
    return observation, spaces.Discrete(len(sim.actions))


def _simulator(metadata: dict, num_envs: int, render_mode: str | None, split, reward, profile, config, overrides, scenes, nearest):
    if render_mode is not None and render_mode not in metadata["render_modes"]:
        raise ValueError(f"render_mode {render_mode!r}: None or 'rgb_array'")
    return Simulator(num_envs, split, reward, profile, config, list(overrides), scenes, nearest)


def _event_index(sim: Simulator, options: dict[str, Any] | None) -> int | None:
    """The event ``options["event_id"]`` asks for (a store id of the split), if any."""
    if not options or "event_id" not in options:
        return None
    ids = sim.event_ids
    try:
        return ids.index(int(options["event_id"]))
    except ValueError:
        raise ValueError(f"event {options['event_id']} is not in this split ({len(ids)} events)") from None


class CyclistPassing(gym.Env):
    """One vehicle passing or following one recorded cyclist at a time.

    Args:
        split: the store's split whose events are replayed: ``train``, ``validation``, ``test``.
        reward: ``"ours"`` (V_comfort) or ``"fisac19"`` (V_nominal) in the reward's safety term.
        profile, config, overrides: the configuration, as ``--profile``, ``--config`` and
            ``--set`` of the command line.
        render_mode: ``None`` or ``"rgb_array"`` (a (240, 640, 3) uint8 view from above).
        scenes: replay the split's scenes, all their cyclists at once, instead of its events.
        nearest: cyclists observed (the critical one, then the nearest others), 1 to 8.

    ``reset(options={"event_id": ID})`` replays that event; otherwise the event is drawn
    from the split with the environment's seeded generator.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        split: str = "train",
        reward: str = "ours",
        profile: str | None = None,
        config: str | None = None,
        overrides: Sequence[str] = (),
        render_mode: str | None = None,
        scenes: bool = False,
        nearest: int = 1,
    ) -> None:
        self._sim = _simulator(self.metadata, 1, render_mode, split, reward, profile, config, overrides, scenes, nearest)
        self.observation_space, self.action_space = _spaces(self._sim)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._sim.dt)}
        self._ended = True
        self._no_event = np.zeros(1, dtype=np.int64)

    @property
    def simulator(self) -> Simulator:
        """The Rust simulator (its ``actions``, ``event_ids``, ``observation_scale``)."""
        return self._sim

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        event = _event_index(self._sim, options)
        if event is None:
            event = int(self.np_random.integers(len(self._sim.event_ids)))
        obs = self._sim.reset(0, event)
        self._ended = False
        return obs, self._sim.info(0)

    def step(self, action):
        if self._ended:
            raise RuntimeError("the episode has ended (or not begun): call reset() first")
        actions = np.asarray([action], dtype=np.int64)
        obs, reward, terminated, truncated, _, _ = self._sim.step(actions, self._no_event)
        self._ended = bool(terminated[0] or truncated[0])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._sim.info(0)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._sim.render(0)
        return None


class CyclistPassingVector(VectorEnv):
    """``num_envs`` ``CyclistPassing`` environments stepped together in Rust.

    Next-step autoreset: the step after an episode ends starts a new event in that
    environment (its reward 0, neither flag set). ``infos["ending"]`` says how episodes
    ended at this step (``"goal"``, ``"collision"``, ``"off-road"``, ``"time-limit"``), with
    the mask ``infos["_ending"]``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        split: str = "train",
        reward: str = "ours",
        profile: str | None = None,
        config: str | None = None,
        overrides: Sequence[str] = (),
        render_mode: str | None = None,
        scenes: bool = False,
        nearest: int = 1,
    ) -> None:
        self._sim = _simulator(
            self.metadata, num_envs, render_mode, split, reward, profile, config, overrides, scenes, nearest
        )
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self._sim)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._sim.dt)}
        self._events = len(self._sim.event_ids)
        self._np_random, self._np_random_seed = seeding.np_random(None)

    @property
    def simulator(self) -> Simulator:
        """The Rust simulator."""
        return self._sim

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        """Starts every environment: on ``options["event_id"]``, or on events drawn by the
        environment's generator, which ``seed`` seeds (an int, or a sequence of ints that
        together seed it)."""
        if seed is not None:
            if isinstance(seed, (int, np.integer)):
                self._np_random, self._np_random_seed = seeding.np_random(int(seed))
            else:
                entropy = [int(s) for s in seed]
                self._np_random = np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))
                self._np_random_seed = -1
        event = _event_index(self._sim, options)
        obs = np.empty((self.num_envs, self._sim.observation_size), dtype=np.float32)
        for i in range(self.num_envs):
            e = event if event is not None else int(self._np_random.integers(self._events))
            obs[i] = self._sim.reset(i, e)
        return obs, {}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64)
        # A refused step changes nothing, the generator included.
        before = self._np_random.bit_generator.state
        following = self._np_random.integers(self._events, size=self.num_envs)
        try:
            obs, rewards, terminated, truncated, ending, _ = self._sim.step(actions, following)
        except Exception:
            self._np_random.bit_generator.state = before
            raise
        ended = ending > 0
        infos: dict[str, Any] = {}
        if ended.any():
            infos = {"ending": _ENDING_NAMES[ending], "_ending": ended}
        return obs, rewards, terminated, truncated, infos

    def render(self):
        if self.render_mode == "rgb_array":
            return tuple(self._sim.render(i) for i in range(self.num_envs))
        return None


def _register() -> None:
    if "cyclesafe/CyclistPassing-v0" not in gym.registry:
        gym.register(
            id="cyclesafe/CyclistPassing-v0",
            entry_point="cyclesafe.envs:CyclistPassing",
            vector_entry_point="cyclesafe.envs:CyclistPassingVector",
        )


_register()
