# A throwaway PostgreSQL cluster for tests and benchmarks: Debian's postgresql package,
# a cluster in a temporary folder, listening on 127.0.0.1 only, stopped (and deleted) by
# pg_throwaway_stop. Source this file, then:
#   pg_throwaway_start        # exports PG_THROWAWAY_URL (postgres://cyclesafe@127.0.0.1:PORT/postgres)
#   pg_throwaway_stop
# As root, the cluster runs as the `postgres` user (initdb refuses root).

pg_bin_dir() {
  local d
  d="$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1)"
  if [ -z "$d" ] || [ ! -x "$d/initdb" ]; then
    if command -v initdb >/dev/null && command -v pg_ctl >/dev/null; then
      dirname "$(command -v initdb)"
      return 0
    fi
    return 1
  fi
  echo "$d"
}

# Installs Debian's postgresql when it is missing (as root), or says how to.
pg_ensure_installed() {
  if pg_bin_dir >/dev/null; then return 0; fi
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "postgres: installing PostgreSQL from Debian's packages (apt-get install -y postgresql)" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q postgresql >&2 ||
      { apt-get update -q >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q postgresql >&2; }
    pg_bin_dir >/dev/null && return 0
  fi
  echo "postgres: PostgreSQL is missing; install it with: sudo apt-get install -y postgresql" >&2
  return 1
}

pg_as_owner() {
  if [ "$(id -u)" = 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}

pg_throwaway_start() {
  pg_ensure_installed || return 1
  local bin port
  bin="$(pg_bin_dir)"
  PG_THROWAWAY_DIR="$(mktemp -d /tmp/cyclesafe-pg.XXXXXX)"
  chmod 755 "$PG_THROWAWAY_DIR"
  mkdir "$PG_THROWAWAY_DIR/data" "$PG_THROWAWAY_DIR/socket"
  if [ "$(id -u)" = 0 ]; then chown -R postgres:postgres "$PG_THROWAWAY_DIR"; fi
  # A free loopback port, chosen by the kernel.
  port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
  pg_as_owner "$bin/initdb" -D "$PG_THROWAWAY_DIR/data" -U cyclesafe --auth=trust -E UTF8 --no-instructions >/dev/null
  pg_as_owner "$bin/pg_ctl" -D "$PG_THROWAWAY_DIR/data" -l "$PG_THROWAWAY_DIR/log" -w -t 60 \
    -o "-c listen_addresses=127.0.0.1 -p $port -k $PG_THROWAWAY_DIR/socket -c fsync=off -c max_connections=200" \
    start >/dev/null
  export PG_THROWAWAY_DIR
  export PG_THROWAWAY_BIN="$bin"
  export PG_THROWAWAY_URL="postgres://cyclesafe@127.0.0.1:$port/postgres"
  echo "postgres: throwaway cluster at $PG_THROWAWAY_URL ($PG_THROWAWAY_DIR)" >&2
}

pg_throwaway_stop() {
  if [ -n "${PG_THROWAWAY_DIR:-}" ] && [ -d "$PG_THROWAWAY_DIR/data" ]; then
    pg_as_owner "$PG_THROWAWAY_BIN/pg_ctl" -D "$PG_THROWAWAY_DIR/data" -m immediate -w stop >/dev/null 2>&1 || true
    rm -rf "$PG_THROWAWAY_DIR"
  fi
  unset PG_THROWAWAY_DIR PG_THROWAWAY_URL
}
