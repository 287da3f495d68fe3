# Sourced by the scripts that run cargo, from the repository's root.
#
# rust-toolchain.toml pins the release the project is tested with, and rustup downloads a
# pinned toolchain that is missing. On a machine without it whose rustup default is that same
# release (a fresh `stable` install, or a machine that reaches only the package registries),
# this uses the default instead of downloading it again. Anything else is left to rustup,
# and RUSTUP_TOOLCHAIN set by the caller always wins.
if [ -z "${RUSTUP_TOOLCHAIN:-}" ] && command -v rustup >/dev/null && [ -f rust-toolchain.toml ]; then
  pinned="$(sed -n 's/^channel *= *"\([^"]*\)".*/\1/p' rust-toolchain.toml)"
  if [ -n "$pinned" ] && ! rustup toolchain list | grep -q "^$pinned-"; then
    default_toolchain="$(rustup default 2>/dev/null | awk '{print $1}' || true)" # none configured: ""
    if [ -n "$default_toolchain" ] &&
      [ "$(RUSTUP_TOOLCHAIN="$default_toolchain" rustc --version 2>/dev/null | awk '{print $2}')" = "$pinned" ]; then
      export RUSTUP_TOOLCHAIN="$default_toolchain"
    fi
  fi
  unset pinned default_toolchain
fi
