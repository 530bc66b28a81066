# One pod per shard: shard i of N runs the points whose index is i modulo N
# (biped-sim sweep --shard i/N) and writes them to /results/part-i.csv.
apiVersion: batch/v1
kind: Job
metadata:
  name: biped-sweep
  labels:
    app.kubernetes.io/name: biped-sweep
spec:
  completionMode: Indexed
  # N: keep SHARDS below equal to this
  completions: 8
  parallelism: 4
  backoffLimit: 8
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
        - name: shard
          image: biped-server
          imagePullPolicy: IfNotPresent
          command: ["biped-sim"]
          args: ["sweep", "/sweep/sweep.json",
                 "--shard", "$(JOB_COMPLETION_INDEX)/$(SHARDS)",
                 "--jobs", "1", "--quiet",
                 "--out", "/results/part-$(JOB_COMPLETION_INDEX).csv"]
          env:
            - name: SHARDS
              value: "8"
            # also set by the Job controller; declared here so that $(...) above expands it
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
          resources:
            requests:
              cpu: "1"
              memory: 128Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: sweep
              mountPath: /sweep
              readOnly: true
            - name: results
              mountPath: /results
      volumes:
        - name: sweep
          configMap:
            name: biped-sweep
        - name: results
          persistentVolumeClaim:
            claimName: biped-sweep-results
