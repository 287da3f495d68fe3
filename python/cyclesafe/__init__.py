"""cyclesafe for Python: the safety value functions of the cyclist-vehicle game, the
cyclist-comfort model and the navigation simulator, on cyclesafe's Rust core.

Every number comes from the same Rust functions the cyclesafe server and command line
call, so the answers are the server's, bit for bit. See docs/python.md in the repository.

    >>> import numpy as np, cyclesafe
    >>> vf = cyclesafe.ValueFunction.load("artifacts")           # value_nominal.npy
    >>> vf.value(np.array([[10.0, -2.0, 0.5]]))                  # V [m]; <= 0 is unsafe
    >>> vf.time_to_unsafe(np.array([[10.0, -2.0, 0.5]]))         # [s]; inf: safe for T

The Gymnasium environment ``cyclesafe/CyclistPassing-v0`` (``cyclesafe.envs``) is
registered on ``import cyclesafe`` when Gymnasium is installed.
"""

import glob
import importlib.util
import os


def _find_onnxruntime() -> None:
    """Points the native module at the ``onnxruntime`` wheel's shared library (the comfort
    model runs in ONNX Runtime), unless ORT_DYLIB_PATH says where it is."""
    if os.environ.get("ORT_DYLIB_PATH"):
        return
    spec = importlib.util.find_spec("onnxruntime")
    if spec is None or not spec.submodule_search_locations:
        return
    for root in spec.submodule_search_locations:
        found = sorted(glob.glob(os.path.join(root, "capi", "libonnxruntime.so*")))
        if found:
            os.environ["ORT_DYLIB_PATH"] = found[0]
            return


_find_onnxruntime()

from ._native import ComfortModel, Simulator, ValueFunction, __version__  # noqa: E402

__all__ = ["ComfortModel", "Simulator", "ValueFunction", "__version__"]

# With Gymnasium installed, importing cyclesafe registers cyclesafe/CyclistPassing-v0.
if importlib.util.find_spec("gymnasium") is not None:
    from . import envs  # noqa: E402,F401
