"""What the bench scripts read from `wrk --latency` output (bench-load.sh, bench-reload.sh)."""

import re


def _ms(v):
    n, u = re.match(r"([\d.]+)(us|ms|s)", v).groups()
    return float(n) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[u]


def summary(path):
    """Requests per second, median and 99th-percentile latency [ms], and the socket errors
    (`none` when wrk reports none) of the wrk output in `path`."""
    out = open(path).read()
    rps = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))
    p50 = _ms(re.search(r"^\s+50%\s+(\S+)", out, re.M).group(1))
    p99 = _ms(re.search(r"^\s+99%\s+(\S+)", out, re.M).group(1))
    sock = re.search(r"Socket errors: (.*)", out)
    return rps, p50, p99, sock.group(1).replace(",", "") if sock else "none"
