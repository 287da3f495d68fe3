#!/usr/bin/env bash
# Times hj_reachability 0.7.0 (JAX, CPU) on the reference problems and cross-checks
# cyclesafe's nominal value functions against it: the paper's 3-D game (`3d`) and the game
# with the vehicle's speed (`4d`), or both (no argument). Installs into .cache/hj-venv from
# PyPI.
#   bash scripts/bench-hj-reachability.sh [3d|4d]
# The 4-D comparison uses cyclesafe's boundary rule (linear extrapolation); set
# HJ_BOUNDARY=away-from-zero for hj_reachability's own default.
# HJ_WENO=scale-aware and HJ_STEPS=equal give hj_reachability cyclesafe's WENO5 epsilon and
# time steps, so that the two solve the same discrete problem (see bench_hj_reachability.py).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
venv=.cache/hj-venv
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import hj_reachability" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check hj-reachability==0.7.0 jax==0.10.2 jaxlib==0.10.2
fi
games=("${@:-3d 4d}")
# shellcheck disable=SC2206 # the default is a word list
games=(${games[*]})
cargo build --release --locked
for game in "${games[@]}"; do
  case "$game" in
    3d) grid=config/reference-grid.toml ;;
    4d) grid=config/reference-grid-4d.toml ;;
    *) echo "unknown game $game: 3d or 4d" >&2; exit 2 ;;
  esac
  # cyclesafe's nominal value function on the reference grid, to cross-check (solved anew:
  # its wall time is compared).
  target/release/cyclesafe --config "$grid" --set 'comfort.map="none"' precompute --values-only --force
  "$venv/bin/python" scripts/bench_hj_reachability.py "$game" "${HJ_BOUNDARY:-linear}"
done
