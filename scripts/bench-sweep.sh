#!/usr/bin/env bash
# Training that scales out, measured: a sweep of SEEDS seeds of each policy as jobs over a
# throwaway PostgreSQL store and a throwaway S3 object store (SeaweedFS), both on loopback,
# run by one `cyclesafe worker` and then by two worker processes (one slot, so one core,
# each). Prints both wall times and their ratio (the ideal is 2). Then, unless STUDY=0, Table I
# over both timed sweeps' runs (2 x SEEDS seeds of each policy), and the sensitivity study as
# one sweep: today's startled box and lateral speeds of 1.5 and 2.0 m/s,
# x both policies x SEEDS seeds, evaluated as Table I per configuration with ours - fisac19.
#
#   bash scripts/bench-sweep.sh [cyclesafe options, e.g. --profile quick]
#   SEEDS=2 STUDY=0 bash scripts/bench-sweep.sh --profile quick
#   STUDY=only bash scripts/bench-sweep.sh      # the sensitivity study alone, by two workers
#
# The value functions and the comfort model are made first, by one worker, and shared by
# both timings (the timed sweeps train policies only). The two timings use different seeds
# (31.. and 31+SEEDS..), so that neither finds runs of the other up to date.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
source scripts/lib/postgres.sh
source scripts/lib/object-store.sh
seeds=${SEEDS:-10}
study=${STUDY:-1}
export RUST_LOG=${RUST_LOG:-info,sqlx=warn}
bin=${CYCLESAFE_BIN:-target/release/cyclesafe}
if [ -z "${CYCLESAFE_BIN:-}" ]; then cargo build --release --locked; fi
bash scripts/setup.sh >/dev/null

work=$(mktemp -d)
workers=()
stop_workers() {
  for pid in "${workers[@]}"; do kill -TERM "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; done
  workers=()
}
cleanup() { stop_workers; s3_throwaway_stop; pg_throwaway_stop; rm -rf "$work"; }
trap cleanup EXIT
pg_throwaway_start
s3_throwaway_start
psql -q "$PG_THROWAWAY_URL" -c "CREATE DATABASE bench" >/dev/null
common=("$@" --store-url "${PG_THROWAWAY_URL%/postgres}/bench" --artifacts-url "s3://$S3_THROWAWAY_BUCKET/bench")
"$bin" "${common[@]}" --set "artifacts.dir=\"$work/prepare\"" data ensure >/dev/null

start_workers() {
  local n=$1 k
  for k in $(seq 1 "$n"); do
    CYCLESAFE_REPLICA="worker-$k" "$bin" "${common[@]}" --set "artifacts.dir=\"$work/cache-$n-$k\"" \
      worker --slots 1 >/dev/null 2>"$work/worker-$n-$k.log" &
    workers+=($!)
  done
}
submit() {
  "$bin" "${common[@]}" --set "artifacts.dir=\"$work/prepare\"" jobs submit "$1"
}
follow() {
  "$bin" "${common[@]}" --set "artifacts.dir=\"$work/prepare\"" jobs wait "$1" 2>"$work/follow.log" ||
    { tail -n 3 "$work/follow.log" >&2; exit 1; }
}
seed_list() { seq -s, "$1" "$(($1 + seeds - 1))"; }

echo "bench-sweep: $(nproc) cores; $seeds seeds x 2 policies per timed sweep; profile: ${*:-default}"
study_only() {
  start_workers 2
  t0=$(date +%s.%N)
  follow "$(submit '{"kind": "solve-value", "function": "comfort"}')"
  printf 'value functions and comfort model (two workers): %.0f s\n' "$(echo "$(date +%s.%N) - $t0" | bc)"
}
if [ "$study" = only ]; then study_only; else
start_workers 1
t0=$(date +%s.%N)
follow "$(submit '{"kind": "solve-value", "function": "comfort"}')"
t1=$(date +%s.%N)
printf 'value functions and comfort model (one worker): %.0f s\n' "$(echo "$t1 - $t0" | bc)"
sweep_1=$(submit "{\"kind\": \"sweep\", \"policies\": [\"fisac19\", \"ours\"], \"seeds\": [$(seed_list 31)]}")
follow "$sweep_1"
t2=$(date +%s.%N)
one=$(echo "$t2 - $t1" | bc)
stop_workers
printf 'sweep of %d runs, 1 worker x 1 slot:  %.0f s\n' "$((2 * seeds))" "$one"
start_workers 2
t3=$(date +%s.%N)
follow "$(submit "{\"kind\": \"sweep\", \"policies\": [\"fisac19\", \"ours\"], \"seeds\": [$(seed_list $((31 + seeds)))]}")"
t4=$(date +%s.%N)
two=$(echo "$t4 - $t3" | bc)
printf 'sweep of %d runs, 2 workers x 1 slot: %.0f s\n' "$((2 * seeds))" "$two"
printf 'speed-up with two workers: %.2f (ideal 2); one worker trains %.0f runs per hour\n' \
  "$(echo "$one / $two" | bc -l)" "$(echo "3600 * 2 * $seeds / $one" | bc -l)"
[ "$study" = 1 ] || exit 0

# Table I over both timed sweeps' runs: 2 x SEEDS seeds of each policy, all up to date.
all_seeds=$(seq -s, 31 "$((30 + 2 * seeds))")
table_id=$(submit "{\"kind\": \"sweep\", \"policies\": [\"fisac19\", \"ours\"], \"seeds\": [$all_seeds]}")
follow "$table_id"
table_eval=$(submit "{\"kind\": \"evaluate\", \"sweep\": \"$table_id\"}")
follow "$table_eval"
echo "Table I over $((2 * seeds)) seeds of each policy (seeds 31 to $((30 + 2 * seeds))):"
psql -qAt "${PG_THROWAWAY_URL%/postgres}/bench" -c "SELECT result FROM jobs WHERE id = '$table_eval'" |
  .cache/venv/bin/python -c 'import json, sys; [print(c["markdown"]) for c in json.load(sys.stdin)["configurations"].values()]'
fi

# The sensitivity study: today's box is the first sweep's (its runs are up to date).
box='dynamics.cyclist_startled.lateral_velocity'
t5=$(date +%s.%N)
study_id=$(submit "{\"kind\": \"sweep\", \"policies\": [\"fisac19\", \"ours\"], \"seeds\": [$(seed_list 31)],
  \"configurations\": {\"today\": {}, \"lateral-1.5\": {\"$box\": [-1.5, 1.5]}, \"lateral-2.0\": {\"$box\": [-2.0, 2.0]}}}")
follow "$study_id"
evaluation=$(submit "{\"kind\": \"evaluate\", \"sweep\": \"$study_id\"}")
follow "$evaluation"
t6=$(date +%s.%N)
printf 'sensitivity study (3 boxes x 2 policies x %d seeds, 2 workers, evaluated): %.0f s\n' "$seeds" "$(echo "$t6 - $t5" | bc)"
psql -qAt "${PG_THROWAWAY_URL%/postgres}/bench" -c "SELECT result FROM jobs WHERE id = '$evaluation'" > "$work/study.json"
.cache/venv/bin/python - "$work/study.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
def f(e):
    return "n/a" if e is None else "%+.1f [%+.1f, %+.1f]" % (e["estimate"], e["lo"], e["hi"])
for name, c in r["configurations"].items():
    print(f"Table I of configuration {name}:")
    print(c["markdown"])
print("ours - fisac19 per startled box, under the first yardstick of Table I; estimate [95 % interval]:")
print("| configuration | unsafe states [points] | close passes [points] | safety factor [m] |")
print("|---|---:|---:|---:|")
for name, c in r["configurations"].items():
    d = c["ours_minus_fisac19"] or {}
    print("| %s | %s | %s | %s |" % (name, f(d.get("unsafe_percent")), f(d.get("close_pass_percent")), f(d.get("safety_factor"))))
PY
