#!/usr/bin/env bash
# One-time, idempotent set-up of everything the project needs besides the Rust toolchain.
#
# - First, every prerequisite is checked (Rust 1.92 or newer, a C compiler, python3 with
#   venv; scripts/test.sh also checks rustfmt and clippy); each missing one is named with the command that installs
#   it. `bash scripts/setup.sh --install-prerequisites`, as root on Debian, installs the
#   Debian packages itself (Rust comes from rustup, https://rustup.rs, not from Debian: its
#   rustc is too old).
# - A project-local Python environment in .cache/venv (numpy, onnxruntime) from PyPI.
# - The ONNX Runtime shared library from the official `onnxruntime` wheel, linked at
#   .cache/onnxruntime/libonnxruntime.so, which the binary finds by itself (or through
#   ORT_DYLIB_PATH).
#
# Nothing is downloaded from anywhere but PyPI; a second run does nothing.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/lib/toolchain.sh

install=false
for arg in "$@"; do
  case "$arg" in
    --install-prerequisites) install=true ;;
    *) echo "setup: unknown argument $arg (only --install-prerequisites)" >&2; exit 2 ;;
  esac
done

# Debian packages: what is missing, by package.
debian=()
command -v cc >/dev/null || debian+=(build-essential)
if ! command -v python3 >/dev/null; then
  debian+=(python3 python3-venv)
elif ! python3 -c 'import ensurepip, venv' 2>/dev/null; then
  debian+=(python3-venv)
fi
if [ ${#debian[@]} -gt 0 ]; then
  if $install && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing ${debian[*]} (apt-get install -y ${debian[*]})" >&2
    # A fresh machine (or image) may have no package lists yet.
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${debian[@]}" >/dev/null 2>&1 ||
      { echo "setup: apt-get install failed; updating the package lists (apt-get update) and trying once more" >&2 &&
        apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${debian[@]}" >/dev/null; }
  else
    echo "setup: missing Debian packages: sudo apt-get install -y ${debian[*]}" >&2
    echo "       (or, as root: bash scripts/setup.sh --install-prerequisites)" >&2
    exit 1
  fi
fi
# Rust: the locked ort release needs rustc 1.92 or newer (Cargo.toml's rust-version).
min_rust=1.92
if ! command -v cargo >/dev/null || ! command -v rustc >/dev/null; then
  echo "setup: no Rust toolchain: install rustup (https://rustup.rs), then: rustup toolchain install 1.95.0 --component rustfmt clippy (the release rust-toolchain.toml pins)" >&2
  exit 1
fi
have_rust="$(rustc --version | awk '{print $2}')"
if [ "$(printf '%s\n%s\n' "$min_rust" "$have_rust" | sort -V | head -n1)" != "$min_rust" ]; then
  echo "setup: rustc $have_rust is older than $min_rust (Debian's rustc is): install rustup (https://rustup.rs), then: rustup toolchain install 1.95.0 --component rustfmt clippy" >&2
  exit 1
fi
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
