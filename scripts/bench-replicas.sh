#!/usr/bin/env bash
# Replicas over one PostgreSQL store, measured: evaluation-job throughput with one and with
# two `cyclesafe serve` replicas (JOBS evaluation jobs submitted to the first, timed until
# all succeeded), and value-query throughput (wrk, 32 connections, SECONDS_PER_RUN s) of a
# replica on the SQLite store and of one on PostgreSQL (the query path does not touch the
# store, so they should match).
#
#   bash scripts/bench-replicas.sh [cyclesafe options, e.g. --profile quick]
#   JOBS=40 SECONDS_PER_RUN=10 bash scripts/bench-replicas.sh --profile quick
#
# Starts a throwaway PostgreSQL cluster on loopback (scripts/lib/postgres.sh), imports the
# configuration's events into it (`data ensure`: the same synthetic events, so the same
# splits and the same artifacts serve both stores), and stops everything at the end.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
source scripts/lib/serve.sh
source scripts/lib/postgres.sh
jobs_n=${JOBS:-20}
seconds=${SECONDS_PER_RUN:-5}
command -v wrk >/dev/null || { echo "bench-replicas: wrk is missing: sudo apt-get install -y wrk" >&2; exit 1; }
export RUST_LOG=${RUST_LOG:-info,cyclesafe::access=off}   # as bench-load.sh
bin=${CYCLESAFE_BIN:-target/release/cyclesafe}
if [ -z "${CYCLESAFE_BIN:-}" ]; then cargo build --release --locked; fi
"$bin" "$@" data ensure >/dev/null
"$bin" "$@" precompute >/dev/null

work=$(mktemp -d)
servers=()
stop_servers() {
  for pid in "${servers[@]}"; do kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; done
  servers=()
}
cleanup() { stop_servers; pg_throwaway_stop; rm -rf "$work"; }
trap cleanup EXIT
pg_throwaway_start
psql -q "$PG_THROWAWAY_URL" -c "CREATE DATABASE bench" >/dev/null
pg_url="${PG_THROWAWAY_URL%/postgres}/bench"
"$bin" "$@" --store-url "$pg_url" data ensure >/dev/null

# start STORE_URL NAME: a replica on that store; sets `url`.
start() {
  local i=${#servers[@]}
  CYCLESAFE_REPLICA=$2 "$bin" "${opts[@]}" --store-url "$1" --set service.job_lease_s=3 serve --bind 127.0.0.1:0 \
    >"$work/serve$i.out" 2>"$work/serve$i.log" &
  servers+=($!)
  wait_for_server bench-replicas "$!" "$work/serve$i.out" "$work/serve$i.log"
}
opts=("$@")

# submit_and_time URL: JOBS evaluation jobs to URL; prints the seconds until all succeeded.
submit_and_time() {
  python3 - "$1" "$jobs_n" <<'PY'
import json, sys, time, urllib.request
base, n = sys.argv[1], int(sys.argv[2])
def call(method, path, body=None):
    req = urllib.request.Request(base + path, method=method, data=body and json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req) as r:
        return json.load(r)
start = time.monotonic()
ids = [call("POST", "/v1/jobs", {"kind": "evaluate"})["id"] for _ in range(n)]
replicas = {}
for i in ids:
    while True:
        j = call("GET", f"/v1/jobs/{i}")
        if j["status"] in ("succeeded", "failed", "canceled"):
            break
        time.sleep(0.02)
    if j["status"] != "succeeded":
        sys.exit(f"job {i} ended {j['status']}: {j['message']}")
    replicas[j["replica"]] = replicas.get(j["replica"], 0) + 1
print(f"{time.monotonic() - start:.2f} {json.dumps(replicas, sort_keys=True)}")
PY
}

echo "evaluation jobs: $jobs_n per run, submitted to the first replica, PostgreSQL store ($(nproc) cores)"
echo "| replicas | wall [s] | jobs/s | jobs per replica |"
echo "|---:|---:|---:|---|"
for n in 1 2; do
  start "$pg_url" replica-1
  first=$url
  [ "$n" = 2 ] && start "$pg_url" replica-2
  read -r wall per <<<"$(submit_and_time "$first")"
  rate=$(python3 -c "print(f'{$jobs_n / $wall:.2f}')")
  echo "| $n | $wall | $rate | $per |"
  stop_servers
done

echo
echo "value queries: wrk, 32 connections, $seconds s, POST /v1/safety/value"
echo "| store | requests/s | p99 [ms] |"
echo "|---|---:|---:|"
cat >"$work/value.lua" <<'LUA'
wrk.method = "POST"
wrk.body = '{"state": {"dx": 12.0, "dv": -3.0, "dy": 1.5, "speed": 10.0}}'
wrk.headers["Content-Type"] = "application/json"
done = function(summary, latency, requests)
  io.write(string.format("RESULT %.0f %.3f\n", summary.requests / (summary.duration / 1e6), latency:percentile(99) / 1000))
end
LUA
sqlite_url=$("$bin" "$@" config show | python3 -c 'import sys, tomllib; print(tomllib.load(sys.stdin.buffer)["store"]["url"])')
for store in sqlite postgres; do
  if [ "$store" = sqlite ]; then start "$sqlite_url" replica-1; else start "$pg_url" replica-1; fi
  read -r rps p99 <<<"$(wrk -t2 -c32 -d"${seconds}s" -s "$work/value.lua" "$url/v1/safety/value" | awk '/^RESULT/ {print $2, $3}')"
  echo "| $store | $rps | $p99 |"
  stop_servers
done
