#!/usr/bin/env bash
# The API contract, checked against a real server (run by scripts/test.sh):
#  1. openapi/openapi.json is valid OpenAPI 3.1 (openapi-spec-validator);
#  2. schemathesis, with every check, a fixed seed and bounded examples per operation, finds
#     no failure against `cyclesafe serve` on 127.0.0.1 (quick-profile artifacts made here);
#  3. the Python client generated from the document (openapi-python-client) answers a value,
#     a batch, a classification, a recommendation and an evaluation job with its Table I.
# The Python tools are pinned in scripts/requirements-test.txt (installed by scripts/test.sh).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/lib/toolchain.sh
source scripts/lib/serve.sh
root=$PWD
py=.cache/venv/bin
examples=${CONTRACT_EXAMPLES:-40}
bin=${CYCLESAFE_BIN:-target/debug/cyclesafe}
[ -x "$bin" ] || cargo build --locked
work=$(mktemp -d)
server=
cleanup() {
  if [ -n "$server" ]; then kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

echo "contract: validating openapi/openapi.json"
"$py/openapi-spec-validator" openapi/openapi.json

set_args=(--profile quick --set "artifacts.dir=\"$work/artifacts\"" --set "store.path=\"$work/data/store.sqlite\"")
echo "contract: quick-profile data and artifacts in $work"
(cd "$work" && "$root/$bin" "${set_args[@]}" data ensure >/dev/null && "$root/$bin" "${set_args[@]}" precompute >/dev/null)
# The fuzzed server queues the jobs schemathesis submits without running them (it could
# submit a sweep of a thousand seeds); the client test gets a server of its own on a copy
# of the store taken now, whose only job is the one it submits.
cp -r "$work/data" "$work/data-client"
start_server() {
  (cd "$work" && exec "$root/$bin" "${set_args[@]}" "$@" serve --bind 127.0.0.1:0 >"$work/serve.out" 2>"$work/serve.log") &
  server=$!
  wait_for_server contract "$server" "$work/serve.out" "$work/serve.log"
  echo "contract: server at $url"
}
start_server --set "service.job_kinds=[]"

echo "contract: schemathesis, all checks, $examples examples per operation, seed 1"
(cd "$work" && "$root/$py/schemathesis" --config-file "$root/tests/contract/schemathesis.toml" run "$url/openapi.json" --max-examples "$examples" --seed 1 \
  --generation-database none --workers 1 --request-timeout 30 --no-color)

kill "$server"; wait "$server" 2>/dev/null || true
rm -f "$work/serve.out"
start_server --set "store.path=\"$work/data-client/store.sqlite\""
echo "contract: the generated Python client"
"$py/openapi-python-client" generate --path openapi/openapi.json --output-path "$work/client/cyclesafe_client" \
  --meta none >"$work/generate.log" 2>&1 || { cat "$work/generate.log"; exit 1; }
"$py/python" tests/contract/client_test.py "$work/client" "$url"
