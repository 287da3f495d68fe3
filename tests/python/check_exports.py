"""Loads a value function's exports back with the tools their users have (numpy, scipy.io)
and checks each against the artifact's .npy: the same values on the same grid.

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
checked = []
if a.npz:
    z = np.load(a.npz)
    assert sorted(z.files) == ["V", "dv", "dx", "dy"], z.files
    assert z["V"].dtype == np.float32 and np.array_equal(z["V"], V)
    assert [len(z[n]) for n in ("dx", "dv", "dy")] == list(V.shape)
    axes = [z[n] for n in ("dx", "dv", "dy")]
    assert all(np.allclose(np.diff(x), x[1] - x[0]) for x in axes), "evenly spaced axes"
    checked.append("npz")
if a.mat:
    m = scipy.io.loadmat(a.mat)
    assert m["V"].shape == V.shape and np.array_equal(m["V"], V.astype(np.float64))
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
