#!/usr/bin/env bash
# The README's two commands on a fresh Debian 12 machine: a container from a Debian 12
# minbase (debootstrap with ca-certificates and this machine's certificate authorities, as
# scripts/docker-smoke.sh makes it), given a clone of this repository's HEAD and nothing else
# installed. Not part of CI (two cold builds take half an hour).
#
#   sudo bash scripts/docker-fresh-clone.sh [--serve-only]
#
# In the container, as its root user, it runs what the README says:
#   bash scripts/setup.sh --install-prerequisites   # build-essential, python3, python3-venv
#   bash scripts/run.sh                             # until /readyz answers 200 on loopback
#   bash scripts/test.sh                            # unless --serve-only
# and from outside asks the served API a value query and a recommendation.
#
# The one prerequisite brought in from outside is Rust: rustup cannot download here, so this
# machine's toolchain is mounted read-only at /opt/rust. The tests' sample of SPMD rows,
# ../shared/data, is mounted beside the clone as in CI.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

serve_only=false
for arg in "$@"; do
  case "$arg" in
    --serve-only) serve_only=true ;;
    -h | --help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    *) echo "docker-fresh-clone: unknown argument $arg (see --help)" >&2; exit 2 ;;
  esac
done

docker_script=docker-fresh-clone
source scripts/lib/docker.sh
say() { docker_say "$@"; }
die() { docker_die "$@"; }

name=cyclesafe-fresh-clone
docker_containers=("$name")
docker_start
docker_runtime_base

home=$(mktemp -d /var/tmp/cyclesafe-fresh.XXXXXX)
docker_paths+=("$home")
git clone --quiet . "$home/cyclesafe"
say "a clone of $(git rev-parse --short HEAD) in $home/cyclesafe"
shared=$(cd .. && pwd)/shared
mounts=(-v "$home:/work" -v "$rust_sysroot:/opt/rust:ro")
[[ -d $shared ]] && mounts+=(-v "$shared:/work/shared:ro")

port=$(docker_free_port)
base="http://127.0.0.1:$port"
start=$EPOCHREALTIME
"$docker" run -d --name "$name" --network host --shm-size 1g "${mounts[@]}" \
  -e PATH=/opt/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
  -e CYCLESAFE_BIND="127.0.0.1:$port" -w /work/cyclesafe "$runtime_base" \
  bash -c 'bash scripts/setup.sh --install-prerequisites && exec bash scripts/run.sh' >/dev/null

say "waiting for bash scripts/run.sh to serve on $base (set-up, a cold build, the artifacts)"
last=
deadline=$((SECONDS + 5400))
while [[ $(curl -s -o /dev/null -w '%{http_code}' "$base/readyz") != 200 ]]; do
  ((SECONDS < deadline)) || die "bash scripts/run.sh did not serve within 90 minutes"
  if [[ $("$docker" inspect -f '{{.State.Running}}' "$name") != true ]]; then
    "$docker" logs --tail 40 "$name" >&2
    die "bash scripts/run.sh stopped before it served"
  fi
  line=$("$docker" logs --tail 1 "$name" 2>&1 | tr '\r' '\n' | tail -n1 | cut -c1-120)
  [[ $line != "$last" ]] && { say "  $line"; last=$line; }
  sleep 5
done
ready_s=$(docker_since "$start")
say "run.sh served after $ready_s s"

value=$(curl -fsS -H 'content-type: application/json' -d '{"state": {"dx": 10, "dv": -3, "dy": 1.5, "speed": 10}}' "$base/v1/safety/value")
python3 -c 'import json, math, sys; r = json.loads(sys.argv[1]); assert math.isfinite(r["value"]), r' "$value"
say "value query: $value"
# The rest of the set follows as jobs; the server switches to it without a restart.
while [[ $(curl -s "$base/readyz") != "ready; "* ]]; do
  ((SECONDS < deadline)) || die "bash scripts/run.sh did not complete the artifact set within 90 minutes"
  [[ $("$docker" inspect -f '{{.State.Running}}' "$name") == true ]] || die "bash scripts/run.sh stopped before the set was complete"
  sleep 5
done
complete_s=$(docker_since "$start")
say "the complete artifact set served after $complete_s s"
rec=$(curl -fsS -H 'content-type: application/json' \
  -d '{"policy": "ours", "filter": true, "observation": {"dx": 8, "dv": -6, "dy": 0.4, "speed": 11, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60}}' \
  "$base/v1/actions/recommend")
python3 -c 'import json, sys; r = json.loads(sys.argv[1]); assert "accel" in r["action"], r' "$rec"
say "recommendation: ${rec%%,\"q_values\"*}, ...}"

if ! $serve_only; then
  say "running bash scripts/test.sh in the same container"
  test_start=$EPOCHREALTIME
  "$docker" exec -w /work/cyclesafe "$name" bash scripts/test.sh >"$docker_run/test.log" 2>&1 ||
    { tail -60 "$docker_run/test.log" >&2; die "bash scripts/test.sh failed in the fresh container"; }
  test_s=$(docker_since "$test_start")
  grep -E '^test result:' "$docker_run/test.log" | awk '{ p += $4; f += $6 } END { printf "docker-fresh-clone: cargo test: %d passed, %d failed\n", p, f }'
fi

echo "docker-fresh-clone: Debian 12 minbase, rustc $rust_version, $(nproc) CPUs"
echo "docker-fresh-clone: bash scripts/run.sh from a fresh clone to /readyz 200 (the first value): $ready_s s"
echo "docker-fresh-clone: bash scripts/run.sh from a fresh clone to the complete artifact set: $complete_s s"
if $serve_only; then
  echo "docker-fresh-clone: bash scripts/test.sh: not run (--serve-only)"
else
  echo "docker-fresh-clone: bash scripts/test.sh afterwards, in the same container: passed in $test_s s"
fi
