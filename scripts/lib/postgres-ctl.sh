#!/usr/bin/env bash
# `restart` the throwaway cluster of scripts/with-postgres.sh (its variables are in the
# environment): connections drop, the server comes back on the same port and data.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
source scripts/lib/postgres.sh
case "${1:-}" in
  restart) pg_as_owner "$PG_THROWAWAY_BIN/pg_ctl" -D "$PG_THROWAWAY_DIR/data" -m fast -w -t 60 restart >/dev/null ;;
  *) echo "usage: postgres-ctl.sh restart" >&2; exit 2 ;;
esac
