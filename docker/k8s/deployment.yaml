apiVersion: apps/v1
kind: Deployment
metadata:
  name: biped-server
  labels:
    app.kubernetes.io/name: biped-server
spec:
  # the HorizontalPodAutoscaler (hpa.yaml) owns the replica count once it runs
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: biped-server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: biped-server
    spec:
      automountServiceAccountToken: false
      # on SIGTERM the server stops accepting, closes every WebSocket with 1001 (going away)
      # and exits 0 within BIPED_SHUTDOWN_TIMEOUT; the grace period covers the preStop pause
      # plus that timeout
      terminationGracePeriodSeconds: 40
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: biped-server
          image: biped-server
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          env:
            - name: BIPED_BIND
              value: "0.0.0.0"
            - name: BIPED_PORT
              value: "8080"
            # one simulation worker per CPU of the limit below: the default (one per core)
            # counts the node's cores, not the container's share
            - name: BIPED_WORKERS
              value: "2"
            - name: BIPED_SHUTDOWN_TIMEOUT
              value: "25"
            - name: BIPED_LOG_LEVEL
              value: info
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 1
            failureThreshold: 30
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # keep serving while the endpoint is taken out of the Service, then SIGTERM
            preStop:
              exec:
                command: ["sleep", "5"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        # the root filesystem is read-only; nothing the server does writes files, /tmp is for
        # whatever a library may want
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
