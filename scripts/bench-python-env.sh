#!/usr/bin/env bash
# Step throughput of the Gymnasium environment from Python beside highway-env's
# (scripts/bench_python_env.py): builds the release binary and wheel, installs highway-env
# from PyPI into .cache/venv, makes quick-profile data and artifacts in a temporary folder
# and runs the benchmark there. ROUNDS (default 3) rounds; not part of CI.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/lib/toolchain.sh
cargo build --release --locked
bash scripts/python-wheel.sh
venv="$root/.cache/venv"
"$venv/bin/python" -c 'import highway_env' 2>/dev/null ||
  "$venv/bin/pip" install --quiet --disable-pip-version-check "highway-env==1.12.2"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
"$root/target/release/cyclesafe" --profile quick data ensure >/dev/null
"$root/target/release/cyclesafe" --profile quick precompute >/dev/null
echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'); $("$venv/bin/python" --version)"
"$venv/bin/python" "$root/scripts/bench_python_env.py" --rounds "${ROUNDS:-3}"
