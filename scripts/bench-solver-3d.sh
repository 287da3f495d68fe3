#!/usr/bin/env bash
# The paper's 3-D game before and after the dimension-generic solver: builds the last
# revision whose solver was 3-D only (BASELINE, default 1e12de8) from a git worktree under
# .cache/ (with a copy of this tree's compiled dependencies), then runs both binaries'
# `bench solver` on the paper's default grid (121 x 121 x 33, T = 3 s), with the tube kept
# and without it, on 1 and 2 threads, alternately (ROUNDS times, default 3, each the best
# of REPEAT runs, default 3), and prints every figure, the medians and their ratios. Not
# part of CI.
#   bash scripts/bench-solver-3d.sh
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
baseline=${BASELINE:-1e12de8}
rounds=${ROUNDS:-3}
repeat=${REPEAT:-3}
tree=.cache/baseline-$baseline
if [ ! -d "$tree" ]; then
  git worktree add --force --detach "$tree" "$baseline" >/dev/null
fi
old="$tree/cyclesafe"
if [ ! -x "$old" ]; then
  # In a target folder of its own, seeded with a copy of this tree's compiled dependencies
  # so that only the crate itself compiles: the two trees' crates have the same names and
  # hashes, so one folder would mix their builds.
  base_target=.cache/baseline-target
  if [ ! -d "$base_target/release" ]; then
    mkdir -p "$base_target"
    cp -a target/release "$base_target/"
  fi
  cargo build --release --locked --manifest-path "$tree/Cargo.toml" --target-dir "$base_target"
  cp "$base_target/release/cyclesafe" "$old"
fi
cargo build --release --locked
new=target/release/cyclesafe
# `threads tube seconds` per line, from a `bench solver` table: the columns are found by
# their headers (`threads`, `wall time [s]`), which the two builds place differently.
cases() {
  awk -F'|' -v tube="$1" '
    $0 ~ /threads/ && $0 ~ /wall time/ {
      for (i = 1; i <= NF; i++) { h = $i; gsub(/^ +| +$/, "", h); if (h == "threads") t = i; if (h == "wall time [s]") w = i }
      next }
    t && NF > 8 && $2 ~ /121/ { a = $t; b = $w; gsub(/ /, "", a); gsub(/ /, "", b); print a, tube, b }'
}
run_old() {
  for tube in kept none; do
    (cd "$tree" && "$PWD/cyclesafe" bench solver --grids default --tubes "$tube" --threads 1,2 --repeat "$repeat") |
      cases "$tube"
  done
}
run_new() {
  for tube in kept none; do
    "$new" bench solver --grids paper --tubes "$tube" --threads 1,2 --repeat "$repeat" | cases "$tube"
  done
}
results=$(mktemp)
trap 'rm -f "$results"' EXIT
for r in $(seq 1 "$rounds"); do
  run_old | sed "s/^/old /" >>"$results"
  run_new | sed "s/^/new /" >>"$results"
  echo "round $r:"
  tail -n 8 "$results" | sed 's/^/  /'
done
# Medians per (build, threads, tube), then the ratios now / before and kept / none.
python3 - "$results" <<'PY'
import statistics, sys
runs = {}
for line in open(sys.argv[1]):
    build, threads, tube, seconds = line.split()
    runs.setdefault((build, threads, tube), []).append(float(seconds))
m = {k: statistics.median(v) for k, v in runs.items()}
for t in ("1", "2"):
    print(f"{t} thread(s), medians: before {m['old', t, 'kept']:.3f} s with the tube, {m['old', t, 'none']:.3f} s without; "
          f"now {m['new', t, 'kept']:.3f} s and {m['new', t, 'none']:.3f} s; now / before {m['new', t, 'kept'] / m['old', t, 'kept']:.3f} "
          f"(tube kept) {m['new', t, 'none'] / m['old', t, 'none']:.3f} (none); kept / none now {m['new', t, 'kept'] / m['new', t, 'none']:.3f}")
PY
