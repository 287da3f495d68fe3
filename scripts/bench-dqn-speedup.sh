#!/usr/bin/env bash
# DQN training speed before and after the project's own MLP (src/nn.rs): builds the last
# revision that trained with candle (BASELINE, default 5d45274) in a git worktree under
# .cache/, prepares its data and artifacts there, then runs both binaries' `bench policy`
# alternately (ROUNDS times, default 3) on the same machine and prints every figure and the
# median ratio. Not part of CI: the baseline's cold build takes several minutes.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
baseline=${BASELINE:-5d45274}
rounds=${ROUNDS:-3}
steps=${STEPS:-20000}
tree=.cache/baseline-$baseline
if [ ! -d "$tree" ]; then
  git worktree add --force --detach "$tree" "$baseline" >/dev/null
fi
(cd "$tree" && cargo build --release --locked)
cargo build --release --locked
old="$tree/target/release/cyclesafe"
new=target/release/cyclesafe
# Each binary needs its own events and a nominal value function and fisac19 policy.
(cd "$tree" && bash scripts/setup.sh >/dev/null 2>&1 && "$PWD/target/release/cyclesafe" data ensure >/dev/null && "$PWD/target/release/cyclesafe" precompute >/dev/null)
"$new" data ensure >/dev/null
"$new" precompute >/dev/null
# The steps/s column of the DQN line matching $1 (the new binary prints the default learner
# and the starting one, plain DQN, which is the baseline's algorithm).
rate() { grep "$1" | awk -F'|' '{gsub(/ /, "", $4); print $4}' | head -n1; }
declare -a olds news
for r in $(seq 1 "$rounds"); do
  o=$(cd "$tree" && "$PWD/target/release/cyclesafe" bench policy --steps "$steps" --batches 1 --seconds 0.1 | rate "^| DQN training")
  out=$("$new" bench policy --steps "$steps" --batches 1 --seconds 0.1)
  n=$(echo "$out" | rate "starting learner")
  d=$(echo "$out" | rate "default learner")
  olds+=("$o"); news+=("$n")
  echo "round $r: baseline ($baseline, candle, plain DQN) $o env steps/s; now, plain DQN $n, default learner $d; plain-DQN ratio $(awk -v a="$n" -v b="$o" 'BEGIN { printf "%.2f", a / b }')"
done
median() { printf '%s\n' "$@" | sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
mo=$(median "${olds[@]}"); mn=$(median "${news[@]}")
echo "median: baseline $mo, now $mn env steps/s: $(awk -v a="$mn" -v b="$mo" 'BEGIN { printf "%.2f", a / b }') times faster per thread"
