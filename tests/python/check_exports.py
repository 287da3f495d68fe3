"""Loads a value function's exports back with the tools their users have (numpy, scipy.io)
and checks each against the artifact's .npy: the same values on the same grid, and the same
tube (ARTIFACT_tube.npy beside it) at the same horizons.

    python check_exports.py ARTIFACT.npy [--npz F] [--mat F] [--csv F] [--npy F --grid "dx=..; dv=..; dy=.."]
"""
import argparse
import csv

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
tube = np.load(a.artifact.replace(".npy", "_tube.npy"))
assert tube.shape[1:] == V.shape and np.array_equal(tube[-1], V)
checked = []
if a.npz:
    z = np.load(a.npz)
    assert sorted(z.files) == ["V", "V_tube", "dv", "dx", "dy", "tau"], z.files
    assert z["V"].dtype == np.float32 and np.array_equal(z["V"], V)
    assert z["V_tube"].dtype == np.float32 and np.array_equal(z["V_tube"], tube)
    tau = z["tau"]
    assert len(tau) == len(tube) and np.all(np.diff(tau) > 0), tau
    assert [len(z[n]) for n in ("dx", "dv", "dy")] == list(V.shape)
    axes = [z[n] for n in ("dx", "dv", "dy")]
    assert all(np.allclose(np.diff(x), x[1] - x[0]) for x in axes), "evenly spaced axes"
    checked.append("npz")
if a.mat:
    m = scipy.io.loadmat(a.mat)
    assert m["V"].shape == V.shape and np.array_equal(m["V"], V.astype(np.float64))
    # helperOC's layout: data(:,:,:,k) is V at tau(k).
    assert m["V_tube"].dtype == np.float32 and m["V_tube"].shape == V.shape + (len(tube),)
    assert np.array_equal(np.moveaxis(m["V_tube"], -1, 0), tube)
    if a.npz:
        assert np.array_equal(m["tau"].ravel(), z["tau"])
    if a.npz:
        for n in ("dx", "dv", "dy"):
            assert m[n].shape == (len(z[n]), 1) and np.array_equal(m[n].ravel(), z[n])
    checked.append("mat")
if a.csv:
    with open(a.csv) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == V.size
    values = np.array([float(r["value"]) for r in rows], dtype=np.float32).reshape(V.shape)
    assert np.array_equal(values, V)
    # The time to unsafe: empty exactly where V_T > 0; otherwise between the last stored
    # horizon with V > 0 and the first with V <= 0 (0 inside the collision disc).
    ttu = np.array([float(r["time_to_unsafe"]) if r["time_to_unsafe"] else np.nan for r in rows]).reshape(V.shape)
    assert np.array_equal(np.isnan(ttu), V > 0)
    if a.npz:
        first_unsafe = np.argmax(tube <= 0, axis=0)
        hit = ~np.isnan(ttu) & (ttu > 0)
        after = z["tau"][first_unsafe]
        before = np.where(first_unsafe > 0, z["tau"][np.maximum(first_unsafe - 1, 0)], 0.0)
        assert np.all((ttu[hit] > before[hit] - 1e-9) & (ttu[hit] <= after[hit] + 1e-9))
    if a.npz:
        first = rows[0]
        assert (float(first["dx"]), float(first["dv"]), float(first["dy"])) == (z["dx"][0], z["dv"][0], z["dy"][0])
    checked.append("csv")
if a.npy:
    served = np.load(a.npy)
    assert served.dtype == np.float32 and np.array_equal(served, V)
    if a.grid:
        grid = dict(part.strip().split("=") for part in a.grid.split(";"))
        for axis, n in zip(("dx", "dv", "dy"), V.shape):
            lo, hi, nodes = grid[axis].split(":")
            assert int(nodes) == n, (axis, nodes, n)
    checked.append("npy")
print("exports load back:", ", ".join(checked))
