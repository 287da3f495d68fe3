#!/usr/bin/env bash
# The domain-size check of docs/model.md section 2: the nominal value of the game with speed
# solved again with the dx extent grown by half (the same spacing, 30 more nodes at each end),
# compared node for node with the default artifacts' over the default grid, in the band
# |V| <= 2 m, over the whole grid and away from its dx ends.
# Usage: bash scripts/domain-check.sh [BIN]   (default target/release/cyclesafe; needs the
# default artifacts, `cyclesafe precompute`)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bin="${1:-target/release/cyclesafe}"
out="$(mktemp -d /tmp/cyclesafe-domain.XXXXXX)"
trap 'rm -rf "$out"' EXIT
"$bin" precompute --values-only \
  --set 'reachability.speed.grid.dx={ min = -35.0, max = 55.0, nodes = 181 }' \
  --set 'comfort.map="none"' --set "artifacts.dir=\"$out/wide\"" --set "store.url=\"sqlite://$out/s.sqlite\""
.cache/venv/bin/python - "$out/wide/value_nominal.npy" artifacts/value_nominal.npy <<'PY'
import sys
import numpy as np
wide, default = np.load(sys.argv[1]), np.load(sys.argv[2])
if wide.shape[0] != default.shape[0] + 60:
    sys.exit(f"domain-check: the default grid is not dx [-20, 40] with 121 nodes: {default.shape}")
w = wide[30:30 + default.shape[0]]
d = np.abs(w - default)
band = np.abs(default) <= 2.0
inner = np.zeros_like(band)
inner[10:-10] = True
print(f"domain-check: |V_wide - V| in the band |V| <= 2 m: max {d[band].max():.2e} m over the grid, "
      f"{d[band & inner].max():.2e} m over dx in [-15, 35] m; sign changes {int(((w > 0) != (default > 0)).sum())} "
      f"({int((((w > 0) != (default > 0)) & inner).sum())} within dx [-15, 35] m)")
PY
