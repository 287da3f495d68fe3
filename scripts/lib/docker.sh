# Sourced by scripts/docker-smoke.sh and scripts/docker-fresh-clone.sh (as root, from the
# repository's root): a Docker daemon of their own with no bridge network, and local base
# images made from Debian's packages, for a machine that cannot pull public images and keeps
# all traffic on loopback.
#
# Provides: docker_start (dockerd with --bridge=none --iptables=false on a socket in a
# temporary folder, stopped again on exit), docker_runtime_base and docker_build_base
# [--rebuild] (set runtime_base and build_base), docker_since START, docker_free_port,
# rust_sysroot and rust_version, and $docker, the client to use. Set docker_containers and
# docker_volumes to what the exit should remove, docker_paths to folders it should delete.
# CYCLESAFE_DOCKER_DIR (default /var/tmp/cyclesafe-docker) keeps the daemon's data and the
# package cache between runs, so a second run reuses the base images and the build cache.
# CYCLESAFE_RUST_SYSROOT names the Rust toolchain to put in the build image (default: the
# one `rustc` runs here, or under sudo the invoking user's).

docker_say() { echo "${docker_script:-docker}: $*" >&2; }
docker_die() { docker_say "$*"; exit 1; }

[[ $(id -u) == 0 ]] || docker_die "needs root (it starts dockerd and runs debootstrap); run it with sudo"

docker_work=${CYCLESAFE_DOCKER_DIR:-/var/tmp/cyclesafe-docker}
mkdir -p "$docker_work"
# One run at a time: the daemon's data folder (and policy-rc.d below) are shared.
exec {docker_lock}>"$docker_work/lock"
flock -n "$docker_lock" ||
  docker_die "another run holds $docker_work/lock (a second daemon cannot share its data; fuser -v $docker_work/lock names it)"

docker_run=$(mktemp -d /tmp/cyclesafe-docker.XXXXXX)
export DOCKER_HOST="unix://$docker_run/docker.sock"
docker_pid=
docker_containers=()
docker_volumes=()
docker_paths=()
docker_policy= # a policy-rc.d this run wrote, removed on exit

# Unmounts everything below a folder, deepest first.
docker_unmount_below() { # DIR
  awk -v r="$1/" 'index($2, r) == 1 { print $2 }' /proc/mounts | sort -r | xargs -r umount -l 2>/dev/null || true
}

docker_remove_leftovers() {
  local c v
  # Bounded: a wedged daemon must not hold up its own stop.
  for c in "${docker_containers[@]}"; do timeout 20 "$docker" rm -f -v "$c" >/dev/null 2>&1 || true; done
  for v in "${docker_volumes[@]}"; do timeout 20 "$docker" volume rm -f "$v" >/dev/null 2>&1 || true; done
}

docker_cleanup() { # [EXIT-STATUS]
  local rc=${1:-$?}
  set +e                    # clean up all there is, whatever fails
  trap '' INT TERM HUP      # and do not stop half-way for a second Ctrl-C
  trap - EXIT
  rm -f ${docker_policy:+"$docker_policy"}
  if [[ -n $docker_pid ]]; then
    docker_remove_leftovers
    kill "$docker_pid" 2>/dev/null || true
    for _ in $(seq 1 150); do kill -0 "$docker_pid" 2>/dev/null || break; sleep 0.1; done
    if kill -0 "$docker_pid" 2>/dev/null; then
      docker_say "dockerd did not stop in 15 s; killing it"
      kill -KILL "$docker_pid" 2>/dev/null || true
    fi
    wait "$docker_pid" 2>/dev/null || true
  fi
  # dockerd leaves its default network namespace mounted under its exec root.
  local p
  for p in "$docker_run" "${docker_paths[@]}"; do docker_unmount_below "$p"; done
  rm -rf --one-file-system "$docker_run" "${docker_paths[@]}" 2>/dev/null
  exit "$rc"
}
trap docker_cleanup EXIT
trap 'docker_cleanup 130' INT
trap 'docker_cleanup 143' TERM
trap 'docker_cleanup 129' HUP

source scripts/lib/toolchain.sh

# The Rust toolchain to copy: sudo resets PATH and HOME, so look in the invoking user's too.
rust_sysroot=${CYCLESAFE_RUST_SYSROOT:-}
if [[ -z $rust_sysroot ]] && command -v rustc >/dev/null; then
  rust_sysroot=$(rustc --print sysroot 2>/dev/null || true)
fi
if [[ -z $rust_sysroot && -n ${SUDO_USER:-} ]]; then
  user_home=$(getent passwd "$SUDO_USER" | cut -d: -f6 || true)
  if [[ -x $user_home/.cargo/bin/rustc ]]; then
    # From /, away from rust-toolchain.toml: the user's default toolchain, nothing to download.
    rust_sysroot=$(cd / && runuser -u "$SUDO_USER" -- env HOME="$user_home" \
      "$user_home/.cargo/bin/rustc" --print sysroot 2>/dev/null || true)
  fi
fi
[[ -n $rust_sysroot && -x $rust_sysroot/bin/rustc && -x $rust_sysroot/bin/cargo ]] ||
  docker_die "no Rust toolchain found (rustc on PATH, or ~${SUDO_USER:-USER}/.cargo/bin under sudo); name one with sudo CYCLESAFE_RUST_SYSROOT=\$(rustc --print sysroot) bash $0"
rust_version=$("$rust_sysroot/bin/rustc" --version | awk '{print $2}')
rust_min=$(sed -n 's/^rust-version *= *"\([^"]*\)".*/\1/p' Cargo.toml)
[[ $(printf '%s\n%s\n' "$rust_min" "$rust_version" | sort -V | head -n1) == "$rust_min" ]] ||
  docker_die "the Rust toolchain at $rust_sysroot is $rust_version, older than $rust_min (Cargo.toml's rust-version)"
rust_pinned=$(sed -n 's/^channel *= *"\([^"]*\)".*/\1/p' rust-toolchain.toml)
[[ $rust_version == "$rust_pinned" ]] ||
  docker_say "note: the image gets Rust $rust_version from $rust_sysroot; the project is tested with $rust_pinned (rust-toolchain.toml)"

docker_missing=()
command -v dockerd >/dev/null || docker_missing+=(docker.io)
command -v debootstrap >/dev/null || docker_missing+=(debootstrap)
command -v curl >/dev/null || docker_missing+=(curl)
command -v python3 >/dev/null || docker_missing+=(python3)
if ((${#docker_missing[@]})); then
  docker_say "installing ${docker_missing[*]} from Debian's packages (services not started)"
  # Installing docker.io would start the system's own daemon, with its bridge network:
  # policy-rc.d tells the package scripts (invoke-rc.d, deb-systemd-invoke) not to.
  if [[ ! -e /usr/sbin/policy-rc.d ]]; then
    docker_policy=/usr/sbin/policy-rc.d # removed on exit, however the run ends
    printf '#!/bin/sh\nexit 101\n' >"$docker_policy"
    chmod 755 "$docker_policy"
  fi
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${docker_missing[@]}" >&2 ||
    { apt-get update -q >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${docker_missing[@]}" >&2; } ||
    docker_die "could not install ${docker_missing[*]}"
  rm -f ${docker_policy:+"$docker_policy"}
  docker_policy=
  # Nor at the next boot, where systemd would otherwise start it.
  if [[ " ${docker_missing[*]} " == *" docker.io "* ]] && command -v systemctl >/dev/null; then
    systemctl disable docker.service docker.socket containerd.service >/dev/null 2>&1 || true
  fi
fi

docker=/usr/bin/docker # Debian's client, the daemon's own version
[[ -x $docker ]] || docker=docker

docker_suite=bookworm
docker_find_mirror() {
  apt-get indextargets --format '$(CODENAME) $(ORIGIN) $(REPO_URI)' 'Identifier: Packages' |
    awk -v s="$docker_suite" '$1 == s && $2 == "Debian" && !found { print $3; found = 1 }'
}
docker_mirror=$(docker_find_mirror)
if [[ -z $docker_mirror ]]; then
  apt-get update -q >&2 || true
  docker_mirror=$(docker_find_mirror)
fi
[[ -n $docker_mirror ]] ||
  docker_die "apt knows no Debian $docker_suite mirror to debootstrap from (none in /etc/apt/sources.list*, or its lists failed to download)"


docker_start() {
  docker_say "starting dockerd (no bridge, no iptables; data in $docker_work/docker)"
  echo '{}' >"$docker_run/daemon.json" # not /etc/docker/daemon.json, whatever it says
  # In its own session, so that a Ctrl-C reaches this script, which stops it after cleaning up.
  setsid dockerd --config-file "$docker_run/daemon.json" \
    --bridge=none --iptables=false --ip6tables=false \
    --host "$DOCKER_HOST" --data-root "$docker_work/docker" --exec-root "$docker_run/exec" \
    --pidfile "$docker_run/docker.pid" \
    --containerd-namespace cyclesafe --containerd-plugins-namespace cyclesafe-plugins \
    >"$docker_run/dockerd.log" 2>&1 {docker_lock}>&- &
  docker_pid=$! # (without the lock's descriptor: an orphaned daemon would hold it)
  for _ in $(seq 1 100); do
    if "$docker" info >/dev/null 2>&1; then
      docker_remove_leftovers # of a run that was killed
      return
    fi
    sleep 0.2
  done
  tail -20 "$docker_run/dockerd.log" >&2
  docker_die "dockerd did not start (its log is above)"
}

docker_since() { awk -v a="$1" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.2f", b - a }'; } # START

# A Debian root filesystem from debootstrap (minbase plus PACKAGES) in DIR.
docker_rootfs() { # DIR PACKAGES
  local dir=$1 include=$2
  docker_unmount_below "$dir" # of a debootstrap that was killed
  rm -rf --one-file-system "$dir"
  docker_paths+=("$dir")
  docker_say "debootstrap $docker_suite minbase with $include from $docker_mirror"
  mkdir -p "$docker_work/debs"
  debootstrap --variant=minbase --include="$include" --cache-dir="$docker_work/debs" \
    "$docker_suite" "$dir" "$docker_mirror" >"$docker_run/debootstrap.log" 2>&1 ||
    { tail -20 "$docker_run/debootstrap.log" >&2; docker_die "debootstrap failed"; }
  # The image trusts what this machine trusts: its local certificate authorities (a TLS
  # proxy in front of the package registries, say) join the image's own store.
  if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    cp /usr/local/share/ca-certificates/*.crt "$dir/usr/local/share/ca-certificates/"
    chroot "$dir" update-ca-certificates >/dev/null 2>&1 || docker_die "update-ca-certificates failed in $dir"
  fi
  rm -rf "$dir"/var/lib/apt/lists/* "$dir"/var/cache/apt/*.bin
}

docker_has_image() { "$docker" image inspect "$1" >/dev/null 2>&1; }

# runtime_base: Debian 12 minbase with ca-certificates. Made when missing (or --rebuild).
docker_runtime_base() { # [--rebuild]
  runtime_base=cyclesafe-base/debian:$docker_suite-minbase
  if [[ ${1:-} == --rebuild ]] || ! docker_has_image "$runtime_base"; then
    docker_rootfs "$docker_work/rootfs-runtime" ca-certificates
    tar -C "$docker_work/rootfs-runtime" -c . | "$docker" import - "$runtime_base" >/dev/null
    rm -rf --one-file-system "$docker_work/rootfs-runtime"
  fi
}

# build_base: the same with build-essential, python3-venv and the Rust toolchain in
# /usr/local/rust (no rustup: rust-toolchain.toml does not apply inside).
docker_build_base() { # [--rebuild]
  build_base=cyclesafe-base/rust:$rust_version-$docker_suite
  if [[ ${1:-} == --rebuild ]] || ! docker_has_image "$build_base"; then
    local root=$docker_work/rootfs-build
    docker_rootfs "$root" ca-certificates,build-essential,python3-venv
    docker_say "copying the Rust toolchain from $rust_sysroot (rustc $rust_version)"
    mkdir -p "$root/usr/local/rust"
    cp -a "$rust_sysroot"/. "$root/usr/local/rust/"
    rm -rf "$root/usr/local/rust/share/doc"
    tar -C "$root" -c . | "$docker" import \
      --change 'ENV PATH=/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
      --change 'ENV CARGO_HOME=/usr/local/cargo' - "$build_base" >/dev/null
    rm -rf --one-file-system "$root"
  fi
}

# A free TCP port on 127.0.0.1.
docker_free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
