# Sourced by the scripts that start `cyclesafe serve` on 127.0.0.1:0.
# wait_for_server NAME PID OUT LOG: waits until the server logs its address to OUT, then sets
# `url`; if the process dies first, prints LOG and exits.
wait_for_server() {
  local name=$1 pid=$2 out=$3 log=$4
  for _ in $(seq 1 300); do
    grep -q "listening on" "$out" 2>/dev/null && break
    kill -0 "$pid" 2>/dev/null || { cat "$log"; echo "$name: the server did not start" >&2; exit 1; }
    sleep 0.2
  done
  url=$(grep -o 'http://127.0.0.1:[0-9]*' "$out" | head -n1)
  [ -n "$url" ] || { echo "$name: no address from the server" >&2; exit 1; }
}
