#!/usr/bin/env bash
# Builds the Python package (python/: the extension module over the crate, with maturin) and
# installs the wheel into the project's environment, .cache/venv.
#
#   bash scripts/python-wheel.sh          # release build, target/wheels/cyclesafe-*.whl
#   bash scripts/python-wheel.sh --dev    # the dev profile (the test command's: it shares
#                                         # the build of the tests)
#
# maturin, Gymnasium and onnx come from PyPI (pinned in scripts/requirements-test.txt).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
profile=release
for arg in "$@"; do
  case "$arg" in
    --dev) profile=dev ;;
    *) echo "python-wheel: unknown argument $arg (only --dev)" >&2; exit 2 ;;
  esac
done
venv=.cache/venv
if [ ! -x "$venv/bin/python" ]; then
  bash scripts/setup.sh
fi
if [ ! -x "$venv/bin/maturin" ]; then
  echo "python-wheel: installing the Python build and test tools into $venv" >&2
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r scripts/requirements-test.txt
fi
out=target/wheels
rm -f "$out"/cyclesafe-*.whl
echo "python-wheel: building the wheel ($profile profile)" >&2
VIRTUAL_ENV="$PWD/$venv" "$venv/bin/maturin" build --manifest-path python/Cargo.toml --profile "$profile" \
  --interpreter "$venv/bin/python" --out "$out" --locked --quiet
wheel="$(ls "$out"/cyclesafe-*.whl)"
"$venv/bin/pip" install --quiet --disable-pip-version-check --force-reinstall --no-deps "$wheel"
echo "python-wheel: installed $wheel into $venv" >&2
