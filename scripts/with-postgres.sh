#!/usr/bin/env bash
# Runs a command with a throwaway PostgreSQL cluster on loopback, its URL in
# CYCLESAFE_TEST_POSTGRES_URL; CYCLESAFE_TEST_POSTGRES_CTL is a command that takes
# `restart` (a fast restart of the server on the same port and data). The cluster is stopped
# and deleted afterwards.
#   bash scripts/with-postgres.sh cargo test --test postgres
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
source scripts/lib/postgres.sh
pg_throwaway_start
trap pg_throwaway_stop EXIT
export CYCLESAFE_TEST_POSTGRES_URL="$PG_THROWAWAY_URL"
export CYCLESAFE_TEST_POSTGRES_CTL="bash $PWD/scripts/lib/postgres-ctl.sh"
"$@"
