#!/usr/bin/env bash
# The HTTP service under load from an external load generator (wrk, Debian's package), as a
# user would measure it: starts `cyclesafe serve` on 127.0.0.1 (a free port), runs wrk against
# each model endpoint at 1, 32 and 256 connections for SECONDS each (default 5), and prints
# requests/s, p50 and p99 latency, the share of non-2xx answers (429s and others counted
# from the server's own /metrics), and the server's memory. Ends with the issue's ratios at 32
# connections (each endpoint's throughput over the single value's of the same run; scenes of
# 1, 2 and 4 cyclists against the goal of 1 / (1.2 k)), and the server's memory after eight
# more runs of recommendations at 256 connections.
#
#   bash scripts/bench-load.sh [cyclesafe options, e.g. --profile quick]
#   SECONDS_PER_RUN=10 CONNECTIONS="1 32 256" bash scripts/bench-load.sh
#
# Uses the artifacts and store of the configuration (run `cyclesafe precompute` first; this
# script runs `data ensure` and `precompute`, which keep what is up to date). Loopback only,
# bounded in time. Installs wrk with apt-get when it is missing and this runs as root.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
source scripts/lib/serve.sh
seconds=${SECONDS_PER_RUN:-5}
connections=${CONNECTIONS:-1 32 256}
source scripts/lib/wrk.sh
ensure_wrk bench-load
# The access log (one info line per request) costs throughput at these rates; measure the
# service itself unless RUST_LOG says otherwise (RUST_LOG=info includes the access log).
export RUST_LOG=${RUST_LOG:-info,cyclesafe::access=off}
bin=${CYCLESAFE_BIN:-target/release/cyclesafe}
if [ -z "${CYCLESAFE_BIN:-}" ]; then cargo build --release --locked; fi
"$bin" "$@" data ensure >/dev/null
"$bin" "$@" precompute >/dev/null

work=$(mktemp -d)
server=
cleanup() {
  if [ -n "$server" ]; then kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT
"$bin" "$@" serve --bind 127.0.0.1:0 >"$work/serve.out" 2>"$work/serve.log" &
server=$!
wait_for_server bench-load "$server" "$work/serve.out" "$work/serve.log"

# One wrk script per scenario: name|route|body.
observation='{"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}'
states=$(python3 -c 'import json; print(json.dumps([{"dx": -15 + 0.3 * i, "dv": -2.5, "dy": -3 + 0.06 * i, "speed": 5 + 0.1 * i} for i in range(100)]))')
scenarios=(
  "single value|/v1/safety/value|{\"state\": {\"dx\": 12.0, \"dv\": -3.0, \"dy\": 1.5, \"speed\": 10.0}}"
  "batch of 100 values|/v1/safety/values|{\"function\": \"nominal\", \"states\": $states}"
  "classification (1 sample)|/v1/comfort/classify|{\"samples\": [{\"dx\": 12.0, \"dv\": -3.0, \"dy\": 1.5, \"da\": -0.2}]}"
  "recommendation (ours)|/v1/actions/recommend|{\"policy\": \"ours\", \"observation\": $observation}"
  "recommendation (ours + filter)|/v1/actions/recommend|{\"policy\": \"ours\", \"filter\": true, \"observation\": $observation}"
)
# Scenes of k = 1, 2 and 4 cyclists (docs/model.md section 5a): the scene's value, and the
# filtered recommendation for it.
vehicle='{"speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}'
for k in 1 2 4; do
  cyclists=$(python3 -c "import json; print(json.dumps([{'dx': 12.0 + 6 * i, 'dv': -6.0, 'dy': 0.4 - 0.8 * i} for i in range($k)]))")
  scenarios+=(
    "scene value (k = $k)|/v1/scenes/value|{\"speed\": 11.0, \"cyclists\": $cyclists}"
    "scene recommendation (ours + filter, k = $k)|/v1/scenes/recommend|{\"policy\": \"ours\", \"filter\": true, \"vehicle\": $vehicle, \"cyclists\": $cyclists}"
  )
done

rss_mib() { awk '/^VmRSS/ {printf "%.0f", $2 / 1024}' "/proc/$server/status"; }
hwm_mib() { awk '/^VmHWM/ {printf "%.0f", $2 / 1024}' "/proc/$server/status"; }

cpu=$(awk -F: '/model name/ {gsub(/^ /, "", $2); print $2; exit}' /proc/cpuinfo)
echo "load test of $url with wrk $(wrk -v 2>&1 | head -n1 | awk '{print $2}') (1 thread), $seconds s per run, on $cpu, $(nproc) vCPUs shared by server and load generator"
echo "server RSS at start: $(rss_mib) MiB"
echo
echo "| endpoint | connections | requests/s | p50 [ms] | p99 [ms] | non-2xx [%] | 429 | other non-2xx | socket errors | server RSS after [MiB] |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
declare -A rate
for c in $connections; do
  for s in "${scenarios[@]}"; do
    IFS='|' read -r name route body <<<"$s"
    lua_for "$route" "$body" >"$work/s.lua"
    read -r ok0 busy0 other0 <<<"$(statuses "$route")"
    wrk -t1 -c"$c" -d"${seconds}s" --timeout 5s --latency -s "$work/s.lua" "$url" >"$work/wrk.out" 2>&1 || true
    read -r ok1 busy1 other1 <<<"$(statuses "$route")"
    python3 - "$work/wrk.out" "$name" "$c" $((ok1 - ok0)) $((busy1 - busy0)) $((other1 - other0)) "$(rss_mib)" >"$work/row" <<'EOF'
import sys
sys.path.insert(0, "scripts/lib")
from wrk_summary import summary
rps, p50, p99, sock = summary(sys.argv[1])
name, c, ok, busy, other, rss = sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]), sys.argv[7]
total = ok + busy + other
share = 100.0 * (busy + other) / total if total else 0.0
print(f"| {name} | {c} | {rps:.0f} | {p50:.3f} | {p99:.3f} | {share:.2f} | {busy} | {other} | {sock} | {rss} |")
print(f"RATE {rps:.0f}")
EOF
    grep -v '^RATE' "$work/row"
    rate["$name/$c"]=$(awk '/^RATE/ {print $2}' "$work/row")
  done
done
echo
echo "server peak RSS: $(hwm_mib) MiB"
# Bounded memory: the same heavy load again and again must not grow the server.
IFS='|' read -r _ route body <<<"${scenarios[3]}"
lua_for "$route" "$body" >"$work/s.lua"
sizes=()
for _ in $(seq 1 "${MEMORY_RUNS:-8}"); do
  wrk -t1 -c256 -d"${seconds}s" --timeout 5s -s "$work/s.lua" "$url" >/dev/null 2>&1 || true
  sizes+=("$(rss_mib)")
done
echo "server RSS after each of ${#sizes[@]} more ${seconds} s runs of recommendations at 256 connections: ${sizes[*]} MiB"
if [[ " $connections " == *" 32 "* ]]; then
  base=${rate["single value/32"]}
  for n in "classification (1 sample)" "recommendation (ours)" "recommendation (ours + filter)"; do
    r=${rate["$n/32"]}
    awk -v n="$n" -v r="$r" -v b="$base" 'BEGIN {printf "at 32 connections, %s: %.0f requests/s = %.0f %% of the single value'"'"'s %.0f\n", n, r, 100 * r / b, b}'
  done
  # A scene value of k cyclists costs about k value queries: the goal is at least 1 / (1.2 k)
  # of the single value's throughput.
  for k in 1 2 4; do
    r=${rate["scene value (k = $k)/32"]}
    awk -v k="$k" -v r="$r" -v b="$base" 'BEGIN {printf "at 32 connections, scene value (k = %d): %.0f requests/s = %.3f of the single value'"'"'s %.0f (goal: at least 1 / (1.2 k) = %.3f): %s\n", k, r, r / b, b, 1 / (1.2 * k), (r / b >= 1 / (1.2 * k)) ? "met" : "NOT met"}'
  done
  single=${rate["recommendation (ours + filter)/32"]}
  for k in 1 2 4; do
    r=${rate["scene recommendation (ours + filter, k = $k)/32"]}
    awk -v k="$k" -v r="$r" -v b="$single" 'BEGIN {printf "at 32 connections, scene recommendation (ours + filter, k = %d): %.0f requests/s = %.3f of the filtered recommendation'"'"'s %.0f\n", k, r, r / b, b}'
  done
fi
