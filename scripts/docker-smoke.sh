#!/usr/bin/env bash
# Builds the Docker image and checks that it serves, on a machine that cannot pull public
# images and must keep all traffic on loopback. Not part of CI (a cold build takes minutes).
#
#   sudo bash scripts/docker-smoke.sh [--rebuild-base]
#
# 1. Starts a Docker daemon of its own (Debian's docker.io, installed when missing) with
#    `--bridge=none --iptables=false`: no bridge network exists; the build and the
#    containers use `--network host` (one check runs with no network at all).
# 2. Makes local base images when they are missing (or with --rebuild-base): a Debian 12
#    minbase from debootstrap with the mirror apt uses (runtime), and the same plus
#    build-essential, python3-venv and this machine's Rust toolchain (build). Both trust the
#    certificate authorities this machine adds in /usr/local/share/ca-certificates.
# 3. Builds the image with those as BUILD_IMAGE and RUNTIME_IMAGE.
# 4. Checks that a non-loopback bind without a token is refused (in a container without a
#    network, so that nothing could listen off loopback if it were not). Starts the image on
#    127.0.0.1 with a token and a named volume for the store, waits for /readyz, asks a value
#    query, a recommendation and an evaluation job, waits for Docker's health check, then
#    starts a second container on the same volume and finds the job there.
# 5. Prints the build time, the image size and the start-up time to ready, then removes the
#    containers and the volume and stops the daemon.
#
# CYCLESAFE_DOCKER_DIR (default /var/tmp/cyclesafe-docker) keeps the daemon's data between
# runs, so a second run reuses the base images and the build cache.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

rebuild=
for arg in "$@"; do
  case "$arg" in
    --rebuild-base) rebuild=--rebuild ;;
    -h | --help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    *) echo "docker-smoke: unknown argument $arg (see --help)" >&2; exit 2 ;;
  esac
done

docker_script=docker-smoke
source scripts/lib/docker.sh
say() { docker_say "$@"; }
die() { docker_die "$@"; }

image=cyclesafe:smoke
volume=cyclesafe-smoke-store
docker_containers=(cyclesafe-smoke-open cyclesafe-smoke cyclesafe-smoke-again)
docker_volumes=("$volume")
docker_start
docker_runtime_base $rebuild
docker_build_base $rebuild

say "building $image from $build_base and $runtime_base"
build_start=$EPOCHREALTIME
DOCKER_BUILDKIT=0 "$docker" build --network host --force-rm \
  --build-arg BUILD_IMAGE="$build_base" --build-arg RUNTIME_IMAGE="$runtime_base" \
  -t "$image" . >"$docker_run/build.log" 2>&1 ||
  { tail -40 "$docker_run/build.log" >&2; die "docker build failed"; }
build_s=$(docker_since "$build_start")
"$docker" image prune -f >/dev/null # the previous run's image, now untagged
size=$("$docker" image inspect -f '{{.Size}}' "$image")

# A non-loopback bind without a token stops before it binds anything; without a network, in
# case it ever did not.
open_rc=0
timeout 60 "$docker" run --rm --name cyclesafe-smoke-open --network none "$image" >"$docker_run/open.log" 2>&1 || open_rc=$?
((open_rc != 0)) || die "the image served 0.0.0.0 without a token"
((open_rc != 124)) || die "the image bound to 0.0.0.0 without a token did not stop within 60 s"
refusal=$(grep -o 'refusing to serve on [^ ]* (not loopback) without a token' "$docker_run/open.log" | head -1) ||
  { cat "$docker_run/open.log" >&2; die "the image stopped without saying that it needs a token"; }
say "0.0.0.0 without a token: $refusal"

port=$(docker_free_port)
token=$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')
base="http://127.0.0.1:$port"
start_container() { # NAME
  "$docker" run -d --name "$1" --network host --health-interval 2s \
    -e CYCLESAFE_BIND="127.0.0.1:$port" -e CYCLESAFE_TOKEN="$token" \
    -v "$volume:/var/lib/cyclesafe/data" "$image" >/dev/null
}
wait_ready() { # NAME
  for _ in $(seq 1 1200); do
    [[ $(curl -s -o /dev/null -w '%{http_code}' "$base/readyz") == 200 ]] && return
    [[ $("$docker" inspect -f '{{.State.Running}}' "$1") == true ]] || break
    sleep 0.05
  done
  "$docker" logs "$1" >&2
  die "$1 did not become ready"
}
get() { curl -fsS -H "authorization: Bearer $token" "$base$1"; }
post() { curl -fsS -H 'content-type: application/json' -H "authorization: Bearer $token" -d "$2" "$base$1"; }
field() { python3 -c 'import json, sys; print(json.load(sys.stdin)[sys.argv[1]])' "$1"; } # NAME < JSON

start=$EPOCHREALTIME
start_container cyclesafe-smoke
wait_ready cyclesafe-smoke
ready_s=$(docker_since "$start")
say "ready $ready_s s after docker run"

value=$(post /v1/safety/value '{"state": {"dx": 10, "dv": -3, "dy": 1.5, "speed": 10}}')
say "value query: $value"
python3 -c 'import json, math, sys; r = json.loads(sys.argv[1]); assert math.isfinite(r["value"]), r' "$value"
rec=$(post /v1/actions/recommend '{"policy": "ours", "filter": true, "observation": {"dx": 8, "dv": -6, "dy": 0.4, "speed": 11, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60}}')
say "recommendation: ${rec%%,\"q_values\"*}, ...}"
python3 -c 'import json, sys; r = json.loads(sys.argv[1]); assert "accel" in r["action"], r' "$rec"

job_id=$(post /v1/jobs '{"kind": "evaluate"}' | field id)
status=
for _ in $(seq 1 1200); do
  status=$(get "/v1/jobs/$job_id" | field status)
  [[ $status == succeeded || $status == failed || $status == canceled ]] && break
  sleep 0.5
done
[[ $status == succeeded ]] || die "evaluation job $job_id ended $status"
say "evaluation job $job_id: $status"

health=
for _ in $(seq 1 60); do
  health=$("$docker" inspect -f '{{.State.Health.Status}}' cyclesafe-smoke)
  [[ $health == healthy ]] && break
  sleep 0.5
done
[[ $health == healthy ]] || die "Docker's health check says $health"
say "Docker's health check: $health"
user=$("$docker" exec cyclesafe-smoke id -un)
[[ $user == cyclesafe ]] || die "the container runs as $user"

# The store is on the volume: a new container on it still has the job.
"$docker" stop -t 10 cyclesafe-smoke >/dev/null
start_container cyclesafe-smoke-again
wait_ready cyclesafe-smoke-again
again=$(get "/v1/jobs/$job_id" | field status)
[[ $again == succeeded ]] || die "a new container on the volume sees job $job_id as $again"
say "a new container on the same volume finds job $job_id $again"
"$docker" stop -t 10 cyclesafe-smoke-again >/dev/null

echo "docker-smoke: rustc $rust_version, docker $("$docker" version -f '{{.Server.Version}}'), $(nproc) CPUs"
echo "docker-smoke: image $image: $(awk -v b="$size" 'BEGIN { printf "%.0f", b / 1e6 }') MB; built in $build_s s"
echo "docker-smoke: start-up to ready: $ready_s s from docker run to /readyz 200"
echo "docker-smoke: value query, recommendation, evaluation job, health check, store on a volume, runs as $user: all passed"
