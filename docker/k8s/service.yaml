# A WebSocket session stays on the replica it reached, and its runs live there: run downloads
# (/runs/{id}/...) must reach the same replica, hence ClientIP affinity. Behind an Ingress the
# client address is the Ingress controller's: use cookie affinity there (ingress.yaml).
apiVersion: v1
kind: Service
metadata:
  name: biped-server
  labels:
    app.kubernetes.io/name: biped-server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: biped-server
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
  sessionAffinity: ClientIP
  sessionAffinityConfig:
    clientIP:
      timeoutSeconds: 10800
