#!/usr/bin/env bash
# One-time, idempotent set-up of everything the project needs besides the Rust toolchain.
#
# - A project-local Python environment in .cache/venv (numpy, onnxruntime) from PyPI.
# - The ONNX Runtime shared library from the official `onnxruntime` wheel, linked at
#   .cache/onnxruntime/libonnxruntime.so, which the binary finds by itself (or through
#   ORT_DYLIB_PATH).
#
# Nothing is downloaded from anywhere but PyPI; a second run does nothing.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cache="$root/.cache"
venv="$cache/venv"
stamp="$venv/.requirements.sha256"
req="$root/scripts/requirements.txt"

want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: creating the Python environment in $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$req"
  echo "$want" > "$stamp"
fi

lib="$(ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n1 || true)"
if [ -z "$lib" ]; then
  echo "setup: the onnxruntime wheel holds no libonnxruntime.so.*; see scripts/requirements.txt" >&2
  exit 1
fi
mkdir -p "$cache/onnxruntime"
ln -sf "$lib" "$cache/onnxruntime/libonnxruntime.so"
echo "setup: ONNX Runtime at $cache/onnxruntime/libonnxruntime.so -> $(basename "$lib")" >&2
