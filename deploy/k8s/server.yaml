# The serving replicas: answer value, comfort, recommendation and job requests. Of the jobs
# they run only evaluations of the set they serve and imports of their import roots
# (service.job_kinds); the workers train, solve and sweep. Ready once the complete set is
# fetched, verified and warmed (/readyz, service.ready_when = "complete": a replica that
# starts before the set is complete serves no traffic until it has switched to it); alive
# while the process answers (/healthz).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cyclesafe-server
spec:
  replicas: 2
  selector:
    matchLabels: { app.kubernetes.io/name: cyclesafe-server }
  template:
    metadata:
      labels: { app.kubernetes.io/name: cyclesafe-server }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: server
          image: cyclesafe
          command: ["cyclesafe"]
          args: ["serve", "--set", 'service.job_kinds=["evaluate", "import-spmd"]', "--set", 'service.ready_when="complete"']
          ports:
            - { name: http, containerPort: 8080 }
          env:
            - name: CYCLESAFE_BIND
              value: "0.0.0.0:8080"
            - name: CYCLESAFE_REPLICA
              valueFrom: { fieldRef: { fieldPath: metadata.name } }
          envFrom:
            - configMapRef: { name: cyclesafe }
            - secretRef: { name: cyclesafe }
          readinessProbe:
            httpGet: { path: /readyz, port: http }
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet: { path: /healthz, port: http }
            initialDelaySeconds: 10
            periodSeconds: 10
          startupProbe:
            # Fetching and verifying the artifacts takes a while on a new pod.
            httpGet: { path: /healthz, port: http }
            periodSeconds: 5
            failureThreshold: 60
          resources:
            requests: { cpu: "1", memory: 2Gi }
            limits: { memory: 4Gi }
          volumeMounts:
            - { name: artifacts, mountPath: /var/lib/cyclesafe/artifacts }
      volumes:
        - name: artifacts
          emptyDir: {}
