# Prometheus alert rules for cyclesafe (rule_files: [alerts.yaml]). Every metric named here
# is on /metrics (tests/service.rs checks it).
groups:
  - name: cyclesafe
    rules:
      - alert: CyclesafeDown
        expr: absent(cyclesafe_build_info)
        for: 2m
        labels: { severity: page }
        annotations:
          summary: No cyclesafe replica is scraped
          description: cyclesafe_build_info is absent; the service is down or not scraped.
      - alert: CyclesafeErrors
        expr: |
          sum by (instance) (rate(cyclesafe_http_requests_total{status=~"5.."}[5m]))
            / sum by (instance) (rate(cyclesafe_http_requests_total[5m])) > 0.01
        for: 5m
        labels: { severity: page }
        annotations:
          summary: More than 1 % of requests fail with 5xx on {{ $labels.instance }}
      - alert: CyclesafeOverloaded
        expr: sum by (instance) (rate(cyclesafe_http_requests_total{status="429"}[5m])) > 1
        for: 5m
        labels: { severity: ticket }
        annotations:
          summary: "{{ $labels.instance }} refuses requests (429): add replicas or raise service.batching.queue"
      - alert: CyclesafeSlowQueries
        expr: |
          histogram_quantile(0.99, sum by (le, instance) (rate(cyclesafe_http_request_duration_seconds_bucket{route=~"/v1/(safety|comfort|actions)/.*"}[5m]))) > 0.05
        for: 10m
        labels: { severity: ticket }
        annotations:
          summary: p99 of model queries above 50 ms on {{ $labels.instance }}
      - alert: CyclesafeSlowInference
        expr: histogram_quantile(0.99, sum by (le, model) (rate(cyclesafe_inference_duration_seconds_bucket[5m]))) > 0.01
        for: 10m
        labels: { severity: ticket }
        annotations:
          summary: p99 model time of {{ $labels.model }} above 10 ms
      - alert: CyclesafeJobsFailing
        expr: sum by (kind) (increase(cyclesafe_jobs_finished_total{status="failed"}[1h])) > 0
        labels: { severity: ticket }
        annotations:
          summary: "{{ $labels.kind }} jobs failed in the last hour (GET /v1/jobs shows why)"
      - alert: CyclesafeJobsWaiting
        expr: max(cyclesafe_jobs{status="enqueued"}) > 0 and sum(rate(cyclesafe_jobs_claimed_total[15m])) == 0
        for: 15m
        labels: { severity: ticket }
        annotations:
          summary: Jobs wait and no replica claims any (no replica of their artifact set?)
      - alert: CyclesafeMemory
        expr: process_resident_memory_bytes{job="cyclesafe"} > 4e9
        for: 15m
        labels: { severity: ticket }
        annotations:
          summary: "{{ $labels.instance }} holds more than 4 GB resident"
