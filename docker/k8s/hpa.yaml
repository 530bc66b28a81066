apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: biped-server
  labels:
    app.kubernetes.io/name: biped-server
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: biped-server
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 60
    # a removed replica ends its runs and closes its sessions (1001): scale down slowly
    scaleDown:
      stabilizationWindowSeconds: 600
      policies:
        - type: Pods
          value: 1
          periodSeconds: 300
