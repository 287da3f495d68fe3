#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, formatting, lints, tests.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
bash scripts/setup.sh
# The test command also needs rustfmt and clippy (a release build does not).
for component in rustfmt clippy; do
  if ! cargo "${component/rustfmt/fmt}" --version >/dev/null 2>&1; then
    echo "test: the Rust component $component is missing: rustup component add $component" >&2
    exit 1
  fi
done
# The test suite's Python tools (the OpenAPI validator, schemathesis, the client generator,
# scipy, SeaweedFS; for the Python package maturin, pytest, Gymnasium and onnx).
req=scripts/requirements-test.txt
stamp=.cache/venv/.requirements-test.sha256
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "test: installing the Python test tools into .cache/venv" >&2
  .cache/venv/bin/pip install --quiet --disable-pip-version-check -r "$req"
  echo "$want" > "$stamp"
fi
# The browser test (tests/browser.rs) drives Debian's chromium through chromedriver, and
# stops what is left of the browser with pkill (procps, missing from minimal images).
packages=()
command -v chromium >/dev/null || packages+=(chromium)
command -v chromedriver >/dev/null || packages+=(chromium-driver)
command -v pkill >/dev/null || packages+=(procps)
if [ ${#packages[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "test: installing ${packages[*]} (apt-get install -y ${packages[*]})" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${packages[@]}" >/dev/null 2>&1 ||
      { echo "test: apt-get install failed; updating the package lists (apt-get update) and trying once more" >&2 &&
        apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${packages[@]}" >/dev/null; }
  else
    echo "test: missing Debian packages: sudo apt-get install -y ${packages[*]}" >&2
    exit 1
  fi
fi
cargo fmt --all --check
cargo clippy --all-targets --locked -- -D warnings
# The PostgreSQL tests (tests/postgres.rs) run against a throwaway cluster on loopback, the
# worker tests (tests/workers.rs) against it and a throwaway S3 object store (SeaweedFS).
bash scripts/with-postgres.sh bash scripts/with-object-store.sh cargo test --locked
# The Python package (python/): lints, the wheel (dev profile: it shares the tests' build),
# installed into .cache/venv, and its tests against the binary the tests built.
# (PyO3 built for the environment's interpreter, as maturin builds it, so that the two share it.)
PYO3_PYTHON="$PWD/.cache/venv/bin/python" cargo clippy -p cyclesafe-python --locked -- -D warnings
bash scripts/python-wheel.sh --dev
CYCLESAFE_BIN="$PWD/target/debug/cyclesafe" .cache/venv/bin/python -m pytest -q -p no:cacheprovider python/tests
bash scripts/contract-test.sh
# The Kubernetes manifests, checked offline against the binary the tests built.
bash scripts/check-manifests.sh target/debug/cyclesafe
