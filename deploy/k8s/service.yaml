# One address for the serving replicas.
apiVersion: v1
kind: Service
metadata:
  name: cyclesafe
spec:
  selector: { app.kubernetes.io/name: cyclesafe-server }
  ports:
    - { name: http, port: 80, targetPort: http }
