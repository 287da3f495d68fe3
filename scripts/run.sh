#!/usr/bin/env bash
# The main job with the default configuration, from a fresh clone: set-up, build, then
# generate and import the default synthetic events when the store is empty, compute the
# artifacts (value functions, comfort model, DQN policies; kept when up to date), print
# Table I on the test events, draw the figures, and serve the API on service.bind
# (default 127.0.0.1:8080) until Ctrl-C.
# Arguments go to every cyclesafe call, e.g. `scripts/run.sh --profile quick`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
bash scripts/setup.sh
cargo build --release --locked
bin=target/release/cyclesafe
"$bin" "$@" data ensure
"$bin" "$@" data stats
"$bin" "$@" precompute
"$bin" "$@" plot value-slice
"$bin" "$@" plot comfort-errors
"$bin" "$@" evaluate
"$bin" "$@" plot event
exec "$bin" "$@" serve
