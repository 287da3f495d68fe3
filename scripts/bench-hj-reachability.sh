#!/usr/bin/env bash
# Times hj_reachability 0.7.0 (JAX, CPU) on the reference problem and cross-checks
# cyclesafe's nominal value function against it. Installs into .cache/hj-venv from PyPI.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
venv=.cache/hj-venv
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import hj_reachability" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check hj-reachability==0.7.0 jax==0.10.2 jaxlib==0.10.2
fi
# cyclesafe's nominal value function on the reference grid, to cross-check.
cargo build --release --locked
target/release/cyclesafe --config config/reference-grid.toml --set 'comfort.map="none"' precompute --values-only
exec "$venv/bin/python" scripts/bench_hj_reachability.py
