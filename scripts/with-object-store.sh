#!/usr/bin/env bash
# Runs a command with a throwaway S3-compatible object store (SeaweedFS) on loopback: the
# standard AWS_* variables point at it, and CYCLESAFE_TEST_S3_URL names its bucket;
# CYCLESAFE_TEST_S3_CTL is a command that takes `pause` (stop the server) or `resume`
# (start it again on the same data). Stopped and deleted afterwards.
#   bash scripts/with-object-store.sh cargo test --test workers
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/object-store.sh
s3_throwaway_start
trap s3_throwaway_stop EXIT
export CYCLESAFE_TEST_S3_URL="s3://$S3_THROWAWAY_BUCKET"
export CYCLESAFE_TEST_S3_CTL="bash $PWD/scripts/lib/object-store-ctl.sh"
"$@"
