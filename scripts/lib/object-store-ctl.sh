#!/usr/bin/env bash
# `pause` or `resume` the throwaway object store of scripts/with-object-store.sh (its
# variables are in the environment).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
source scripts/lib/object-store.sh
case "${1:-}" in
  pause) s3_throwaway_pause ;;
  resume) s3_throwaway_resume ;;
  *) echo "usage: object-store-ctl.sh pause|resume" >&2; exit 2 ;;
esac
