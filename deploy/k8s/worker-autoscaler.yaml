# Workers scale with the queue: one per two waiting jobs, from 1 to 16. The metric is the
# servers' `cyclesafe_jobs{status="enqueued"}` gauge (read from the store at every
# scrape), exposed to the autoscaler as the external metric `cyclesafe_jobs_enqueued` by
# prometheus-adapter (docs/deploy.md has its rule).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cyclesafe-worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: cyclesafe-worker
  minReplicas: 1
  maxReplicas: 16
  metrics:
    - type: External
      external:
        metric:
          name: cyclesafe_jobs_enqueued
        target:
          type: AverageValue
          averageValue: "2"
  behavior:
    scaleDown:
      # A scale-down hands running jobs back; wait for the queue to stay short.
      stabilizationWindowSeconds: 300
