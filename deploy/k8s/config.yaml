# What every cyclesafe process reads. The store URL and the credentials are secrets:
#   kubectl create secret generic cyclesafe \
#     --from-literal=CYCLESAFE_STORE_URL=postgres://USER:PASSWORD@HOST:5432/cyclesafe \
#     --from-literal=CYCLESAFE_TOKEN=$(openssl rand -hex 16) \
#     --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=...
apiVersion: v1
kind: ConfigMap
metadata:
  name: cyclesafe
data:
  # Artifacts shared by servers and workers (artifacts.url); each pod caches them locally.
  CYCLESAFE_ARTIFACTS_URL: s3://cyclesafe-artifacts/default
  AWS_REGION: eu-central-1
  # For an S3-compatible store other than AWS (MinIO, SeaweedFS, Ceph):
  # AWS_ENDPOINT: http://seaweedfs-s3.storage.svc:8333
  CYCLESAFE_LOG_FORMAT: json
