"""Loads a value function's exports back with the tools their users have (numpy, scipy.io)
and checks each against the artifact's .npy: the same values on the same grid (the game's
axes, from the artifact's sidecar: dx, dv, dy or dx, vc, dy, v), and the same tube
(ARTIFACT_tube.npy beside it) at the same horizons.

    python check_exports.py ARTIFACT.npy [--npz F] [--mat F] [--csv F] [--npy F --grid "dx=..; vc=..; ..."]
"""
import argparse
import csv
import json

import numpy as np
import scipy.io

p = argparse.ArgumentParser()
p.add_argument("artifact")
p.add_argument("--npz")
p.add_argument("--mat")
p.add_argument("--csv")
p.add_argument("--npy")
p.add_argument("--grid")
a = p.parse_args()
V = np.load(a.artifact)
meta = json.load(open(a.artifact.replace(".npy", ".json")))
names = meta["axis_order"]
assert len(names) == V.ndim, (names, V.shape)
tube = np.load(a.artifact.replace(".npy", "_tube.npy"))
# The tube's slices at horizons up to the value's own: each at least V (the tube only grows).
assert tube.shape[1:] == V.shape and np.all(tube >= V)
checked = []
if a.npz:
    z = np.load(a.npz)
    assert sorted(z.files) == sorted(["V", "V_tube", "tau"] + names), z.files
    assert z["V"].dtype == np.float32 and np.array_equal(z["V"], V)
    assert z["V_tube"].dtype == np.float32 and np.array_equal(z["V_tube"], tube)
    tau = z["tau"]
    assert len(tau) == len(tube) and np.all(np.diff(tau) > 0) and tau[-1] <= meta["horizon"] + 1e-9, tau
    assert [len(z[n]) for n in names] == list(V.shape)
    axes = [z[n] for n in names]
    assert all(np.allclose(np.diff(x), x[1] - x[0]) for x in axes), "evenly spaced axes"
    checked.append("npz")
if a.mat:
    m = scipy.io.loadmat(a.mat)
    assert m["V"].shape == V.shape and np.array_equal(m["V"], V.astype(np.float64))
    # helperOC's layout: data(:,...,:,k) is V at tau(k).
    assert m["V_tube"].dtype == np.float32 and m["V_tube"].shape == V.shape + (len(tube),)
    assert np.array_equal(np.moveaxis(m["V_tube"], -1, 0), tube)
    if a.npz:
        assert np.array_equal(m["tau"].ravel(), z["tau"])
        for n in names:
            assert m[n].shape == (len(z[n]), 1) and np.array_equal(m[n].ravel(), z[n])
    checked.append("mat")
if a.csv:
    with open(a.csv) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == V.size
    assert list(rows[0].keys()) == names + ["value", "time_to_unsafe"], list(rows[0].keys())
    values = np.array([float(r["value"]) for r in rows], dtype=np.float32).reshape(V.shape)
    assert np.array_equal(values, V)
    # The time to unsafe: empty exactly where V > 0; otherwise at most the horizon, 0 inside
    # the collision disc, and at a kept slice's horizon the slice is unsafe exactly where the
    # time has come.
    ttu = np.array([float(r["time_to_unsafe"]) if r["time_to_unsafe"] else np.nan for r in rows]).reshape(V.shape)
    assert np.array_equal(np.isnan(ttu), V > 0)
    assert np.all(ttu[~np.isnan(ttu)] <= meta["horizon"] + 1e-9)
    if a.npz:
        for k, t in enumerate(z["tau"]):
            soon = ~np.isnan(ttu) & (ttu <= t + 1e-6)
            assert np.array_equal(soon, tube[k] <= 0), (t, int((soon != (tube[k] <= 0)).sum()))
        first = rows[0]
        assert tuple(float(first[n]) for n in names) == tuple(z[n][0] for n in names)
    checked.append("csv")
if a.npy:
    served = np.load(a.npy)
    assert served.dtype == np.float32 and np.array_equal(served, V)
    if a.grid:
        grid = dict(part.strip().split("=") for part in a.grid.split(";"))
        assert list(grid) == names, (list(grid), names)
        for axis, n in zip(names, V.shape):
            lo, hi, nodes = grid[axis].split(":")
            assert int(nodes) == n, (axis, nodes, n)
    checked.append("npy")
print("exports load back:", ", ".join(checked))
