# The workers: claim training, solve, sweep and evaluation jobs from the store and share
# what they make through the bucket. One CPU-bound job per slot, one slot per core. On
# SIGTERM (a scale-down, a rollout) a worker hands its running jobs back to the queue at
# their next safe point (a training step, a solver step) and exits; one that is killed
# instead loses its claim when the lease expires and another worker takes the job over.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cyclesafe-worker
spec:
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: cyclesafe-worker }
  template:
    metadata:
      labels: { app.kubernetes.io/name: cyclesafe-worker }
    spec:
      terminationGracePeriodSeconds: 60
      containers:
        - name: worker
          image: cyclesafe
          command: ["cyclesafe"]
          args: ["worker", "--kinds", "solve-value,train-comfort,train-policy,sweep,evaluate"]
          env:
            - name: CYCLESAFE_WORKER_SLOTS
              value: "1"
            - name: CYCLESAFE_REPLICA
              valueFrom: { fieldRef: { fieldPath: metadata.name } }
          envFrom:
            - configMapRef: { name: cyclesafe }
            - secretRef: { name: cyclesafe }
          resources:
            requests: { cpu: "1", memory: 3Gi }
            limits: { cpu: "1", memory: 6Gi }
          volumeMounts:
            - { name: artifacts, mountPath: /var/lib/cyclesafe/artifacts }
      volumes:
        - name: artifacts
          emptyDir: {}
