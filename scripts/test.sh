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
# The browser test (tests/browser.rs) drives Debian's chromium through chromedriver.
if ! command -v chromedriver >/dev/null || ! command -v chromium >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "test: installing chromium and chromium-driver (apt-get install -y chromium chromium-driver)" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null ||
      { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null; }
  else
    echo "test: chromium is missing: sudo apt-get install -y chromium chromium-driver" >&2
    exit 1
  fi
fi
cargo fmt --check
cargo clippy --all-targets --locked -- -D warnings
# The PostgreSQL tests (tests/postgres.rs) run against a throwaway cluster on loopback.
bash scripts/with-postgres.sh cargo test --locked
bash scripts/contract-test.sh
