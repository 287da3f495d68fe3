# cyclesafe on Kubernetes (docs/deploy.md, "Kubernetes"): serving replicas behind a
# Service, workers that train and solve, one PostgreSQL store and one S3 bucket shared by
# all. Render with `kubectl kustomize deploy/k8s`; `bash scripts/check-manifests.sh` checks
# the manifests offline against what the binary reads.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: cyclesafe
    includeSelectors: false
resources:
  - config.yaml
  - server.yaml
  - service.yaml
  - worker.yaml
  - worker-autoscaler.yaml
images:
  # The image of the repository's Dockerfile (scripts/docker-smoke.sh builds it locally).
  - name: cyclesafe
    newName: cyclesafe
    newTag: "0.1.0"
