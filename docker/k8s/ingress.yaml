# Optional, not in the kustomization (the class and annotations depend on the cluster's
# Ingress controller). For ingress-nginx: cookie affinity keeps a browser's WebSocket and its
# downloads on one replica, and long timeouts keep idle WebSockets open.
#   kubectl apply -f docker/k8s/ingress.yaml
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: biped-server
  labels:
    app.kubernetes.io/name: biped-server
  annotations:
    nginx.ingress.kubernetes.io/affinity: cookie
    nginx.ingress.kubernetes.io/session-cookie-name: biped-replica
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"
spec:
  ingressClassName: nginx
  rules:
    - host: biped.example.org
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: biped-server
                port:
                  name: http
