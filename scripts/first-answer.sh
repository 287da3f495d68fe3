#!/usr/bin/env bash
# How soon a fresh clone answers: clones this repository's HEAD into DIR (default: a
# temporary folder, removed at the end), runs `bash scripts/run.sh` there from nothing (set-up,
# cold build, data, artifacts), and prints, counted from the end of its build: the first value
# answered (POST /v1/safety/value, asked every second), the first recommendation of `ours`
# (the complete artifact set served), and Table I printed; then stops run.sh and its server.
# Needs the port of service.bind (127.0.0.1:8080) free, and curl.
#   bash scripts/first-answer.sh [DIR]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
command -v curl >/dev/null || { echo "first-answer: needs curl (apt-get install -y curl)" >&2; exit 2; }
if (exec 3<>/dev/tcp/127.0.0.1/8080) 2>/dev/null; then
  echo "first-answer: 127.0.0.1:8080 is taken; stop what serves there first" >&2
  exit 2
fi
keep=true
dir=${1:-}
if [ -z "$dir" ]; then
  dir=$(mktemp -d)/clone
  keep=false
fi
[ ! -e "$dir" ] || { echo "first-answer: $dir exists" >&2; exit 2; }
log=$(mktemp)
pidfile=$(mktemp)
cloned=$EPOCHREALTIME
git clone -q "$repo" "$dir"
commit=$(git -C "$dir" rev-parse --short HEAD)
# run.sh in a session of its own, each output line stamped with the time it came.
setsid bash -c 'echo $$ >"$2"; cd "$1" && exec bash scripts/run.sh' _ "$dir" "$pidfile" 2>&1 |
  while IFS= read -r line; do printf '%s %s\n' "$EPOCHREALTIME" "$line"; done >"$log" &
pipeline=$!
stop() {
  # run.sh's own EXIT trap stops its server.
  [ ! -s "$pidfile" ] || kill -TERM "$(cat "$pidfile")" 2>/dev/null || true
  wait "$pipeline" 2>/dev/null || true
  $keep || rm -rf "$(dirname "$dir")"
  rm -f "$log" "$pidfile"
}
trap stop EXIT
asks() { curl -s -m 2 -o /dev/null -w '%{http_code}' -X POST "localhost:8080$1" -H 'content-type: application/json' -d "$2"; }
when() { grep -m1 -F -- "$1" "$log" | cut -d' ' -f1; }
first_value= first_ours=
deadline=$((SECONDS + 5400))
while [ -z "$(when 'run.sh: Table I')" ]; do
  ((SECONDS < deadline)) || { echo "first-answer: no Table I within 90 minutes" >&2; tail -20 "$log" >&2; exit 1; }
  kill -0 "$pipeline" 2>/dev/null || { echo "first-answer: run.sh stopped" >&2; tail -20 "$log" >&2; exit 1; }
  if [ -z "$first_value" ] &&
    [ "$(asks /v1/safety/value '{"state": {"dx": 5, "dv": 0, "dy": 1, "speed": 10}}')" = 200 ]; then
    first_value=$EPOCHREALTIME
  fi
  if [ -n "$first_value" ] && [ -z "$first_ours" ] && [ "$(asks /v1/actions/recommend \
    '{"policy": "ours", "observation": {"dx": 12, "dv": -6, "dy": 0.4, "speed": 11, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60}}')" = 200 ]; then
    first_ours=$EPOCHREALTIME
  fi
  sleep 1
done
built=$(when 'Finished `release`')
table=$(when 'run.sh: Table I')
after() { awk -v a="$1" -v b="$built" 'BEGIN { printf "%.0f s", a - b }'; }
echo "first-answer: a fresh clone of $commit, $(nproc) CPUs ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs))"
grep -m1 -F 'Finished `release`' "$log" | cut -d' ' -f2- | sed 's/^ */first-answer: cold build: /'
echo "first-answer: the first value answered $(after "$first_value") after the build"
echo "first-answer: the first ours recommendation (the complete set) $(after "${first_ours:-$table}") after the build"
echo "first-answer: Table I $(after "$table") after the build, $(awk -v a="$table" -v b="$cloned" 'BEGIN { printf "%.1f", (a - b) / 60 }') min after the clone"
grep -m1 -o 'artifact set [0-9a-f]*: published' "$log" | sed 's/^/first-answer: /' || true
