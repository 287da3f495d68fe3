#!/usr/bin/env bash
# The main job with the default configuration, from a fresh clone: set-up, build, then
# generate and import the default synthetic events when the store is empty, solve the
# nominal value function, and serve the API on service.bind (default 127.0.0.1:8080) at
# once. The rest of the artifacts (comfort model, comfort-aware value function, DQN
# policies; what is up to date is kept) follows as jobs that server runs (`precompute
# --jobs`): until then what needs them answers 503 with Retry-After and /readyz lists what
# is missing, and the server switches to the complete set when it is published, without a
# restart. Then Table I on the test events and the figures; the server goes on until Ctrl-C.
# Arguments go to every cyclesafe call, e.g. `scripts/run.sh --profile quick`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if ((BASH_VERSINFO[0] * 100 + BASH_VERSINFO[1] < 501)); then
  echo "run.sh: needs bash 5.1 or newer (wait -n -p); this is $BASH_VERSION" >&2
  exit 2
fi
source scripts/lib/toolchain.sh
bash scripts/setup.sh
cargo build --release --locked
bin=target/release/cyclesafe
started=$SECONDS
"$bin" "$@" data ensure
"$bin" "$@" precompute --nominal-only
"$bin" "$@" data stats

# Whatever ends the script (an error, Ctrl-C, the end) stops what it started.
server= queue=
cleanup() {
  if [ -n "$queue" ]; then kill -TERM "$queue" 2>/dev/null || true; fi
  if [ -n "$server" ]; then
    kill -TERM "$server" 2>/dev/null || true
    wait "$server" 2>/dev/null || true
  fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# The server runs the jobs on both cores while it has little else to answer. Its first line
# on standard output says it listens; before that nothing is queued (a taken port ends here).
fifo="$(mktemp -d)"
mkfifo "$fifo/serve.out"
"$bin" "$@" --set service.job_slots=2 serve >"$fifo/serve.out" &
server=$!
exec 3<"$fifo/serve.out"
rm -rf "$fifo"
if ! IFS= read -r listening <&3; then
  wait "$server" || true
  server=
  echo "run.sh: the server did not start" >&2
  exit 1
fi
echo "$listening"
cat <&3 &
echo "run.sh: serving $((SECONDS - started)) s after the build; the rest of the artifacts follows as jobs" >&2

"$bin" "$@" precompute --jobs &
queue=$!
# Whichever ends first: the jobs (then on to Table I), or the server.
finished=
status=0
wait -n -p finished "$server" "$queue" || status=$?
if [ "$finished" = "$server" ]; then
  server=
  echo "run.sh: the server stopped (status $status) before the artifacts were made" >&2
  exit 1
fi
queue=
if [ "$status" != 0 ]; then
  echo "run.sh: making the artifacts failed (status $status)" >&2
  exit 1
fi
echo "run.sh: the complete artifact set $((SECONDS - started)) s after the build" >&2
"$bin" "$@" plot value-slice
"$bin" "$@" plot comfort-errors
"$bin" "$@" evaluate
echo "run.sh: Table I $((SECONDS - started)) s after the build" >&2
"$bin" "$@" plot event
wait "$server"
