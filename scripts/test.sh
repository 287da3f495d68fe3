#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, formatting, lints, tests.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# The test suite's Python tools (the OpenAPI validator, schemathesis, the client generator).
req=scripts/requirements-test.txt
stamp=.cache/venv/.requirements-test.sha256
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "test: installing the Python test tools into .cache/venv" >&2
  .cache/venv/bin/pip install --quiet --disable-pip-version-check -r "$req"
  echo "$want" > "$stamp"
fi
cargo fmt --check
cargo clippy --all-targets --locked -- -D warnings
# The PostgreSQL tests (tests/postgres.rs) run against a throwaway cluster on loopback.
bash scripts/with-postgres.sh cargo test --locked
bash scripts/contract-test.sh
