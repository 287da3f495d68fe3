#!/usr/bin/env bash
# Step throughput of the Gymnasium environment from Python beside highway-env's
# (scripts/bench_python_env.py): builds the release binary and wheel, installs highway-env
# from PyPI into .cache/venv, and runs the benchmark on the default profile's events and
# artifacts in this checkout (made first when missing: `cyclesafe data ensure` and
# `cyclesafe precompute`, no-ops when up to date), or with PROFILE=quick on quick-profile
# ones made in a temporary folder. ROUNDS (default 3) rounds; not part of CI.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/lib/toolchain.sh
cargo build --release --locked
bash scripts/python-wheel.sh
venv="$root/.cache/venv"
"$venv/bin/python" -c 'import highway_env' 2>/dev/null ||
  "$venv/bin/pip" install --quiet --disable-pip-version-check "highway-env==1.12.2"
profile="${PROFILE:-default}"
if [ "$profile" = quick ]; then
  work="$(mktemp -d)"
  trap 'rm -rf "$work"' EXIT
  cd "$work"
fi
args=()
[ "$profile" = default ] || args=(--profile "$profile")
"$root/target/release/cyclesafe" "${args[@]}" data ensure >/dev/null
"$root/target/release/cyclesafe" "${args[@]}" precompute >/dev/null
echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'); $("$venv/bin/python" --version); profile $profile"
"$venv/bin/python" "$root/scripts/bench_python_env.py" --rounds "${ROUNDS:-3}" --profile "$profile"
