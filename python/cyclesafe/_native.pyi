"""Type stubs of cyclesafe's native module (the Rust core). Units in brackets."""

from os import PathLike
from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str
#: How an episode can end, in the order of the simulator's ending codes (code = index + 1).
ENDINGS: list[str]

_States = npt.ArrayLike  # shape (n, 4): dx [m], dv = v_c - v [m/s], dy [m], speed v [m/s]; (n, 3) for the paper's game

class ValueFunction:
    """A safety value function [m] of the cyclist-vehicle game, over (dx, vc, dy, v) in the game
    with the vehicle's speed (the default) or (dx, dv, dy) in the paper's; V <= 0 is unsafe."""

    @staticmethod
    def load(path: str | PathLike[str], name: str | None = None) -> ValueFunction:
        """An artifacts folder (with name "nominal" or "comfort", default nominal) or its
        value_<name>.npy, checked as the server checks it."""
    def value(self, states: _States, horizon: float | None = None) -> npt.NDArray[np.float64]:
        """V [m] of each state at horizon [s] (default: the full horizon T); shape (n,)."""
    def gradient(self, states: _States, horizon: float | None = None) -> npt.NDArray[np.float64]:
        """D_s V per unit of each axis of `axes`; shape (n, len(axes))."""
    def optimal_control(self, states: _States, horizon: float | None = None) -> npt.NDArray[np.float64]:
        """The HJ optimal safe control (acceleration [m/s^2], lateral velocity [m/s], yaw [rad]; the yaw nan in the
        paper's game); shape (n, 3)."""
    def time_to_unsafe(self, states: _States) -> npt.NDArray[np.float64]:
        """Time to unsafe [s] (0 inside the collision disc, inf: safe for the whole horizon); shape (n,)."""
    def query(self, states: _States, horizon: float | None = None) -> dict[str, npt.NDArray[Any]]:
        """value, gradient, optimal_control, unsafe, inside, time_to_unsafe, as arrays."""
    def scene(
        self, cyclists: _States, speed: float | None = None, horizon: float | None = None, conflict: bool = False
    ) -> dict[str, Any]:
        """A scene's value: cyclists (k, 3) of dx, dv, dy, the vehicle's speed once; values and time_to_unsafe per
        cyclist, critical (index of the smallest), value (the smallest), conflict (bool or None), conflict_scope."""
    @property
    def name(self) -> str: ...
    @property
    def game(self) -> str:
        """"speed-4d" or "paper-3d"."""
    @property
    def axes(self) -> list[str]:
        """The grid's axes in the array's order: ["dx", "vc", "dy", "v"] or ["dx", "dv", "dy"]."""
    @property
    def horizon(self) -> float:
        """T [s]: where the solve converged, or the paper's game's fixed horizon."""
    @property
    def converged(self) -> bool | None:
        """Whether the solve converged (None: a fixed horizon)."""
    @property
    def horizons(self) -> list[float]:
        """The tube's stored horizons [s]."""
    @property
    def collision_radius(self) -> float:
        """r [m]."""
    @property
    def grid(self) -> list[tuple[float, float, int]]:
        """(min, max, nodes) of each axis of `axes`."""
    @property
    def values(self) -> npt.NDArray[np.float32]:
        """Node values [m], shaped like the grid."""

class ComfortModel:
    """The cyclist-comfort autoencoder: a sample is "target" (comfortable) when its
    reconstruction error is at most the threshold, else "outlier"."""

    @staticmethod
    def load(path: str | PathLike[str]) -> ComfortModel:
        """comfort_model.onnx of an artifacts folder (needs the onnxruntime wheel)."""
    def classify(self, samples: npt.ArrayLike) -> tuple[npt.NDArray[np.float32], list[str]]:
        """Errors and labels of samples shaped (n, 4): dx [m], dv [m/s], dy [m], da [m/s^2]."""
    @property
    def threshold(self) -> float: ...

class Simulator:
    """num_envs navigation episodes of the recorded events of a split (see cyclesafe.envs)."""

    def __init__(
        self,
        num_envs: int = 1,
        split: str = "train",
        reward: str = "ours",
        profile: str | None = None,
        config: str | PathLike[str] | None = None,
        overrides: list[str] = ...,
        scenes: bool = False,
        nearest: int = 1,
    ) -> None: ...
    @property
    def dt(self) -> float:
        """The step [s]."""
    @property
    def num_envs(self) -> int: ...
    @property
    def event_ids(self) -> list[int]:
        """The store's ids of the split's events."""
    @property
    def actions(self) -> list[tuple[float, float]]:
        """(acceleration [m/s^2], yaw angle to the road [rad]) of each discrete action."""
    @property
    def observation_scale(self) -> list[float]:
        """What each of the 7 observation entries is divided by."""
    @property
    def observation_size(self) -> int:
        """Entries of an observation: 7, and 4 per cyclist observed beyond the critical one."""
    def reset(self, i: int, event: int) -> npt.NDArray[np.float32]:
        """Starts environment i on the event at index `event` of event_ids."""
    def step(
        self, actions: npt.ArrayLike, next_events: npt.ArrayLike
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.uint8],
        npt.NDArray[np.bool_],
    ]:
        """observations, rewards, terminated, truncated, ending codes, reset (next-step autoreset)."""
    def info(self, i: int) -> dict[str, Any]:
        """event_id, time [s], steps, ending, relative_state, value [m], cyclists."""
    def render(self, i: int, width: int = 640, height: int = 240) -> npt.NDArray[np.uint8]:
        """A (height, width, 3) view from above."""
