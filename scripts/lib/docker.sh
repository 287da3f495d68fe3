# Sourced by scripts/docker-smoke.sh and scripts/docker-fresh-clone.sh (as root): a Docker
# daemon of their own with no bridge network, and local base images made from Debian's
# packages, for a machine that cannot pull public images and keeps all traffic on loopback.
#
# Provides: docker_start (dockerd with --bridge=none --iptables=false, on a socket in a
# temporary folder, stopped again on exit), docker_base_images [--rebuild] (sets
# runtime_base and build_base), docker_since START, and $docker, the client to use.
# CYCLESAFE_DOCKER_DIR (default /var/tmp/cyclesafe-docker) keeps the daemon's data and the
# package cache between runs, so a second run reuses the base images and the build cache.

docker_say() { echo "${docker_script:-docker}: $*" >&2; }
docker_die() { docker_say "$*"; exit 1; }

[[ $(id -u) == 0 ]] || docker_die "needs root (it starts dockerd and runs debootstrap); run it with sudo"

docker_missing=()
command -v dockerd >/dev/null || docker_missing+=(docker.io)
command -v debootstrap >/dev/null || docker_missing+=(debootstrap)
command -v curl >/dev/null || docker_missing+=(curl)
if ((${#docker_missing[@]})); then
  docker_say "installing ${docker_missing[*]} from Debian's packages"
  DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${docker_missing[@]}" >&2 ||
    { apt-get update >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${docker_missing[@]}" >&2; }
fi

docker_suite=bookworm
docker_mirror=$(apt-get indextargets --format '$(RELEASE) $(ORIGIN) $(REPO_URI)' 'Identifier: Packages' |
  awk -v s="$docker_suite" '$1 == s && $2 == "Debian" { print $3; exit }')
[[ -n $docker_mirror ]] || docker_die "apt has no Debian $docker_suite source to debootstrap from (see /etc/apt/sources.list.d)"

docker_work=${CYCLESAFE_DOCKER_DIR:-/var/tmp/cyclesafe-docker}
docker_run=$(mktemp -d /tmp/cyclesafe-docker.XXXXXX)
export DOCKER_HOST="unix://$docker_run/docker.sock"
docker=/usr/bin/docker # Debian's client, the daemon's own version
[[ -x $docker ]] || docker=docker
docker_pid=
docker_containers=() # removed on exit
docker_volumes=()    # removed on exit
docker_paths=()      # removed on exit

docker_cleanup() {
  local rc=$?
  if [[ -n $docker_pid ]]; then
    local c v
    for c in "${docker_containers[@]}"; do "$docker" rm -f "$c" >/dev/null 2>&1 || true; done
    for v in "${docker_volumes[@]}"; do "$docker" volume rm -f "$v" >/dev/null 2>&1 || true; done
    kill "$docker_pid" 2>/dev/null || true
    for _ in $(seq 1 150); do kill -0 "$docker_pid" 2>/dev/null || break; sleep 0.1; done
  fi
  # dockerd leaves its default network namespace mounted under its exec root.
  awk -v r="$docker_run/" 'index($2, r) == 1 { print $2 }' /proc/mounts | xargs -r umount 2>/dev/null || true
  rm -rf "$docker_run" "${docker_paths[@]}"
  exit "$rc"
}
trap docker_cleanup EXIT INT TERM

docker_start() {
  mkdir -p "$docker_work"
  docker_say "starting dockerd (no bridge, no iptables; data in $docker_work/docker)"
  dockerd --bridge=none --iptables=false --ip6tables=false \
    --host "$DOCKER_HOST" --data-root "$docker_work/docker" --exec-root "$docker_run/exec" \
    --pidfile "$docker_run/docker.pid" >"$docker_run/dockerd.log" 2>&1 &
  docker_pid=$!
  for _ in $(seq 1 100); do "$docker" info >/dev/null 2>&1 && return; sleep 0.2; done
  tail -20 "$docker_run/dockerd.log" >&2
  docker_die "dockerd did not start"
}

docker_since() { awk -v a="$1" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.2f", b - a }'; } # START

# A Debian root filesystem from debootstrap (minbase plus PACKAGES) in DIR.
docker_rootfs() { # DIR PACKAGES
  local dir=$1 include=$2
  rm -rf "$dir"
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

# runtime_base: Debian 12 minbase. build_base: the same with build-essential, python3-venv
# and this machine's Rust toolchain in /usr/local/rust. Made when missing (or --rebuild).
docker_base_images() { # [--rebuild]
  local rebuild=${1:-} rust sysroot
  rust=$(rustc --version | awk '{print $2}')
  runtime_base=cyclesafe-base/debian:$docker_suite-minbase
  build_base=cyclesafe-base/rust:$rust-$docker_suite
  if [[ $rebuild == --rebuild ]] || ! "$docker" image inspect "$runtime_base" >/dev/null 2>&1; then
    docker_rootfs "$docker_work/rootfs-runtime" ca-certificates
    tar -C "$docker_work/rootfs-runtime" -c . | "$docker" import - "$runtime_base" >/dev/null
    rm -rf "$docker_work/rootfs-runtime"
  fi
  if [[ $rebuild == --rebuild ]] || ! "$docker" image inspect "$build_base" >/dev/null 2>&1; then
    docker_rootfs "$docker_work/rootfs-build" ca-certificates,build-essential,python3-venv
    sysroot=$(rustc --print sysroot)
    docker_say "copying the Rust toolchain from $sysroot (rustc $rust)"
    mkdir -p "$docker_work/rootfs-build/usr/local/rust"
    cp -a "$sysroot"/. "$docker_work/rootfs-build/usr/local/rust/"
    rm -rf "$docker_work/rootfs-build/usr/local/rust/share/doc"
    tar -C "$docker_work/rootfs-build" -c . | "$docker" import \
      --change 'ENV PATH=/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
      --change 'ENV CARGO_HOME=/usr/local/cargo' - "$build_base" >/dev/null
    rm -rf "$docker_work/rootfs-build"
  fi
}

# A free TCP port on 127.0.0.1.
docker_free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
