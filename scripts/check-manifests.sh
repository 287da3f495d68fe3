#!/usr/bin/env bash
# Checks deploy/k8s offline (no cluster): kustomize renders it, every manifest parses, and
# what the manifests name is what the binary has: the image, its subcommands and options,
# the configuration keys they set, the environment variables it reads, the port it binds and
# the probe paths it serves.
#   bash scripts/check-manifests.sh [path/to/cyclesafe]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bin="${1:-target/release/cyclesafe}"
if ! command -v kubectl >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "check-manifests: installing kubectl (apt-get install -y kubernetes-client)" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q kubernetes-client >/dev/null 2>&1 ||
      { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q kubernetes-client >/dev/null; }
  else
    echo "check-manifests: kubectl is missing: sudo apt-get install -y kubernetes-client" >&2
    exit 1
  fi
fi
rendered="$(mktemp)"
trap 'rm -f "$rendered"' EXIT
kubectl kustomize deploy/k8s > "$rendered"
# The environment variables the binary reads: its own (named in the source) and the
# object store's standard AWS_* ones.
grep -rhoE '"CYCLESAFE_[A-Z_]+"' src | tr -d '"' | sort -u > "$rendered.env"
printf '%s\n' AWS_ACCESS_KEY_ID AWS_SECRET_ACCESS_KEY AWS_SESSION_TOKEN AWS_REGION AWS_DEFAULT_REGION \
  AWS_ENDPOINT AWS_ENDPOINT_URL AWS_ALLOW_HTTP ORT_DYLIB_PATH RUST_LOG >> "$rendered.env"
.cache/venv/bin/python - "$rendered" "$rendered.env" "$bin" <<'PY'
import json, subprocess, sys, yaml
rendered, env_file, binary = sys.argv[1:4]
docs = [d for d in yaml.safe_load_all(open(rendered)) if d]
known_env = set(open(env_file).read().split())
paths = set(json.load(open("openapi/openapi.json"))["paths"])
problems, checked = [], 0
kinds = {d["kind"] for d in docs}
for want in ["Deployment", "Service", "ConfigMap", "HorizontalPodAutoscaler"]:
    if want not in kinds:
        problems.append(f"no {want} in deploy/k8s")
config_keys = set()
for d in docs:
    if d["kind"] == "ConfigMap":
        config_keys |= set(d.get("data", {}))
for key in config_keys:
    if key not in known_env:
        problems.append(f"ConfigMap key {key} is not a variable the binary reads")
deployments = {d["metadata"]["name"]: d for d in docs if d["kind"] == "Deployment"}
for name, d in deployments.items():
    spec = d["spec"]
    labels = spec["template"]["metadata"]["labels"]
    if any(labels.get(k) != v for k, v in spec["selector"]["matchLabels"].items()):
        problems.append(f"{name}: the selector does not match the pod's labels")
    for c in spec["template"]["spec"]["containers"]:
        where = f"{name}/{c['name']}"
        if c["image"].split(":")[0] != "cyclesafe":
            problems.append(f"{where}: image {c['image']} is not the cyclesafe image")
        if c.get("command") != ["cyclesafe"]:
            problems.append(f"{where}: command must be [cyclesafe] (the image has no entrypoint)")
        args = c.get("args", [])
        # The subcommand and its options exist: the binary parses them (--help stops there).
        run = subprocess.run([binary, *args, "--help"], capture_output=True, text=True)
        if run.returncode != 0:
            problems.append(f"{where}: `cyclesafe {' '.join(args)}` does not parse: {run.stderr.strip()}")
        # And the configuration keys it sets are valid: `config check` loads them.
        sets = [a for k, a in enumerate(args) if k > 0 and args[k - 1] == "--set"]
        run = subprocess.run([binary, *sum([["--set", v] for v in sets], []), "config", "check"],
                             capture_output=True, text=True)
        if run.returncode != 0:
            problems.append(f"{where}: its --set options are not a valid configuration: {run.stderr.strip()}")
        env = {e["name"]: e.get("value") for e in c.get("env", [])}
        for var in env:
            if var not in known_env:
                problems.append(f"{where}: {var} is not a variable the binary reads")
        ports = {p["name"]: p["containerPort"] for p in c.get("ports", [])}
        if args[:1] == ["serve"]:
            bind = env.get("CYCLESAFE_BIND", "")
            if not ports or str(ports.get("http")) != bind.rsplit(":", 1)[-1]:
                problems.append(f"{where}: the http port {ports.get('http')} is not the one of CYCLESAFE_BIND={bind}")
            for probe, want in [("readinessProbe", "/readyz"), ("livenessProbe", "/healthz")]:
                got = c.get(probe, {}).get("httpGet", {}).get("path")
                if got != want or got not in paths:
                    problems.append(f"{where}: {probe} must GET {want} (a served path), not {got}")
        checked += 1
for d in docs:
    if d["kind"] == "Service":
        sel = d["spec"]["selector"]
        targets = [t for t in deployments.values()
                   if all(t["spec"]["template"]["metadata"]["labels"].get(k) == v for k, v in sel.items())]
        if not targets:
            problems.append(f"Service {d['metadata']['name']} selects no Deployment")
        for t in targets:
            names = {p["name"] for c in t["spec"]["template"]["spec"]["containers"] for p in c.get("ports", [])}
            for p in d["spec"]["ports"]:
                if p["targetPort"] not in names:
                    problems.append(f"Service {d['metadata']['name']}: targetPort {p['targetPort']} is no container port")
    if d["kind"] == "HorizontalPodAutoscaler":
        target = d["spec"]["scaleTargetRef"]["name"]
        if target not in deployments:
            problems.append(f"HorizontalPodAutoscaler {d['metadata']['name']} scales {target}, which is not defined")
for p in problems:
    print(f"check-manifests: {p}", file=sys.stderr)
if problems:
    sys.exit(1)
print(f"check-manifests: deploy/k8s is consistent ({len(docs)} manifests, {checked} containers checked against {binary})")
PY
