# Sourced by the load benchmarks that drive `cyclesafe serve` with wrk (Debian's package).
# ensure_wrk NAME: installs wrk with apt-get when it is missing and this runs as root.
ensure_wrk() {
  command -v wrk >/dev/null && return
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "$1: installing wrk (apt-get install -y wrk)" >&2
    apt-get install -y wrk >/dev/null
  else
    echo "$1: wrk is missing: sudo apt-get install -y wrk" >&2
    exit 1
  fi
}

# lua_for ROUTE BODY: a wrk script that POSTs BODY (JSON) to ROUTE.
lua_for() {
  python3 - "$1" "$2" <<'PY'
import json, sys
path, body = sys.argv[1], sys.argv[2]
print('wrk.method = "POST"')
print('wrk.path = %s' % json.dumps(path))
print('wrk.headers["Content-Type"] = "application/json"')
print('wrk.body = %s' % json.dumps(body))
PY
}

# statuses ROUTE: counts by status of one route from the server's /metrics (at $url):
# "<2xx> <429> <other>".
statuses() {
  curl -s "$url/metrics" | python3 -c '
import re, sys
route = sys.argv[1]
ok = busy = other = 0
for line in sys.stdin:
    m = re.match(r"cyclesafe_http_requests_total\{(.*)\} (\S+)", line)
    if not m: continue
    labels = dict(re.findall(r"(\w+)=\"([^\"]*)\"", m.group(1)))
    if labels.get("route") != route: continue
    n, s = int(float(m.group(2))), labels["status"]
    if s.startswith("2"): ok += n
    elif s == "429": busy += n
    else: other += n
print(ok, busy, other)' "$1"
}
