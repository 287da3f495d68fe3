#!/usr/bin/env bash
# Rolling out an artifact set under load: two published sets of one configuration (set A
# from the generator's events, set B with a comfort model, comfort value function and
# policies trained on other events), a server on 127.0.0.1, and wrk at 32 connections
# against the value and the recommendation endpoints, first without switching, then while
# the server is switched between the two sets SWITCHES times (default 10) per run through
# POST /v1/artifacts/reload. Prints requests/s, p50 and p99 latency and non-2xx answers (from
# the server's /metrics) of each run, the reloads' own times, and the server's memory at
# start, after the runs without switching and after every switch (the old sets are freed).
#
#   bash scripts/bench-reload.sh [cyclesafe options, e.g. --profile quick]
#   SECONDS_PER_RUN=20 SWITCHES=10 STEPS=4000 bash scripts/bench-reload.sh
#
# Everything lives in a temporary folder; the training budget is cut to STEPS environment
# steps per run (default 4000) so that making the two sets takes minutes: what is measured
# is the switch, not the policies. Loopback only, bounded in time.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
source scripts/lib/serve.sh
source scripts/lib/wrk.sh
ensure_wrk bench-reload
seconds=${SECONDS_PER_RUN:-20}
switches=${SWITCHES:-10}
steps=${STEPS:-4000}
export RUST_LOG=${RUST_LOG:-info,cyclesafe::access=off}
bin=${CYCLESAFE_BIN:-target/release/cyclesafe}
if [ -z "${CYCLESAFE_BIN:-}" ]; then cargo build --release --locked; fi
bash scripts/setup.sh >/dev/null

work=$(mktemp -d)
server=
cleanup() {
  if [ -n "$server" ]; then kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT
live=("$@" --set "artifacts.dir=\"$work/artifacts\"" --set "dqn.max_steps=$steps")
store_a=(--set "store.url=\"sqlite://$work/a.sqlite\"")
store_b=(--set "store.url=\"sqlite://$work/b.sqlite\"" --set "generator.seed=99")

started=$(date +%s)
"$bin" "${live[@]}" "${store_a[@]}" data ensure >/dev/null
"$bin" "${live[@]}" "${store_a[@]}" precompute >/dev/null
a=$("$bin" "${live[@]}" "${store_a[@]}" sets list | head -n1 | cut -d' ' -f1)
# B: the same configuration trained on other events, into the same folder, then published
# into the server's store.
"$bin" "${live[@]}" "${store_b[@]}" data ensure >/dev/null
"$bin" "${live[@]}" "${store_b[@]}" precompute >/dev/null
b=$("$bin" "${live[@]}" "${store_a[@]}" sets publish --produced-by "bench-reload: other events" 2>/dev/null)
[ "$a" != "$b" ] || { echo "bench-reload: the two sets are the same" >&2; exit 1; }
echo "sets A ${a:0:12} and B ${b:0:12} made in $(($(date +%s) - started)) s"

"$bin" "${live[@]}" "${store_a[@]}" serve --bind 127.0.0.1:0 >"$work/serve.out" 2>"$work/serve.log" &
server=$!
wait_for_server bench-reload "$server" "$work/serve.out" "$work/serve.log"
rss_mib() { awk '/^VmRSS/ {printf "%.0f", $2 / 1024}' "/proc/$server/status"; }
reload() {
  curl -s -X POST -H 'Content-Type: application/json' -d "{\"artifact_set\": \"$1\"}" "$url/v1/artifacts/reload"
}
rss_start=$(rss_mib)
reload "$a" >/dev/null
rss_first=$(rss_mib)

observation='{"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}'
scenarios=(
  "single value|/v1/safety/value|{\"function\": \"comfort\", \"state\": {\"dx\": 12.0, \"dv\": -3.0, \"dy\": 1.5, \"speed\": 10.0}}"
  "recommendation (ours)|/v1/actions/recommend|{\"policy\": \"ours\", \"observation\": $observation}"
)

# run NAME ROUTE BODY SWITCH: one wrk run at 32 connections; with SWITCH=1, SWITCHES reloads
# spread over it, alternating B and A. Prints one table row.
run() {
  local name=$1 route=$2 body=$3 switch=$4 k
  lua_for "$route" "$body" >"$work/s.lua"
  read -r ok0 busy0 other0 <<<"$(statuses "$route")"
  wrk -t1 -c32 -d"${seconds}s" --timeout 5s --latency -s "$work/s.lua" "$url" >"$work/wrk.out" 2>&1 &
  local load=$!
  : >"$work/reloads"
  if [ "$switch" = 1 ]; then
    for k in $(seq 1 "$switches"); do
      sleep "$(awk -v s="$seconds" -v n="$switches" 'BEGIN {print s / (n + 1)}')"
      if [ $((k % 2)) = 1 ]; then to=$b; else to=$a; fi
      reload "$to" >>"$work/reloads"
      echo >>"$work/reloads"
      echo "$(rss_mib)" >>"$work/rss"
    done
  fi
  wait "$load" || true
  read -r ok1 busy1 other1 <<<"$(statuses "$route")"
  python3 - "$work/wrk.out" "$work/reloads" "$name" "$switch" $((ok1 - ok0)) $((busy1 - busy0)) $((other1 - other0)) "$(rss_mib)" <<'EOF'
import json, sys
sys.path.insert(0, "scripts/lib")
from wrk_summary import summary
rps, p50, p99, sock = summary(sys.argv[1])
reloads = [json.loads(l) for l in open(sys.argv[2]) if l.strip()]
name, switch, ok, busy, other, rss = sys.argv[3], sys.argv[4] == "1", int(sys.argv[5]), int(sys.argv[6]), int(sys.argv[7]), sys.argv[8]
switched = sum(1 for r in reloads if r.get("switched"))
loads = [r["load_s"] for r in reloads if r.get("switched")]
load = f"{min(loads):.2f}-{max(loads):.2f}" if loads else "-"
bad = [r for r in reloads if "artifact_set" not in r]
if bad:
    print(f"bench-reload: a reload failed: {bad[0]}", file=sys.stderr)
print(f"| {name} | {'yes' if switch else 'no'} | {switched} | {load} | {rps:.0f} | {p50:.3f} | {p99:.3f} | {ok} | {busy + other} | {sock} | {rss} |")
EOF
}

cpu=$(awk -F: '/model name/ {gsub(/^ /, "", $2); print $2; exit}' /proc/cpuinfo)
echo "reload under load at $url: wrk (1 thread, 32 connections, $seconds s per run), on $cpu, $(nproc) vCPUs shared by server and load generator"
echo
echo "| endpoint | switching | switches | reload [s] | requests/s | p50 [ms] | p99 [ms] | 2xx | non-2xx | socket errors | server RSS after [MiB] |"
echo "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|"
: >"$work/rss"
for s in "${scenarios[@]}"; do
  IFS='|' read -r name route body <<<"$s"
  run "$name" "$route" "$body" 0
done
rss_steady=$(rss_mib)
for s in "${scenarios[@]}"; do
  IFS='|' read -r name route body <<<"$s"
  run "$name" "$route" "$body" 1
done
sleep 15
echo
echo "server RSS: $rss_start MiB at start (set B), $rss_first MiB right after the switch to A, $rss_steady MiB after the runs without switching, right after each switch: $(tr '\n' ' ' <"$work/rss")MiB, $(rss_mib) MiB 15 s after the last"
