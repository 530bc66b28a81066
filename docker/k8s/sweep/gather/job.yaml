# Joins the shards once biped-sweep is complete, into /results/results.csv and its log:
#   kubectl wait --for=condition=complete job/biped-sweep --timeout=1h
#   kubectl apply -k docker/k8s/sweep/gather
#   kubectl wait --for=condition=complete job/biped-sweep-gather
#   kubectl logs job/biped-sweep-gather > results.csv
# The table is the one an unsharded `biped-sim sweep` writes: the first header, then every
# shard's rows sorted by index. SHARDS must match the sweep Job's.
apiVersion: batch/v1
kind: Job
metadata:
  name: biped-sweep-gather
  labels:
    app.kubernetes.io/name: biped-sweep
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: biped-sweep
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: gather
          image: biped-server
          imagePullPolicy: IfNotPresent
          env:
            - name: SHARDS
              value: "8"
          command: ["/bin/sh", "-c"]
          args:
            - |
              set -eu
              cd /results
              last=$((SHARDS - 1))
              for i in $(seq 0 "$last"); do
                [ -s "part-$i.csv" ] || { echo "gather: part-$i.csv is missing" >&2; exit 1; }
              done
              {
                head -n 1 part-0.csv
                for i in $(seq 0 "$last"); do tail -n +2 "part-$i.csv"; done | sort -t, -k1,1n
              } > results.csv.tmp
              mv results.csv.tmp results.csv
              cat results.csv
          resources:
            requests:
              cpu: 100m
              memory: 64Mi
            limits:
              cpu: 500m
              memory: 256Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: biped-sweep-results
