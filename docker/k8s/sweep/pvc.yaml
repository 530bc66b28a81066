# Shared by every shard and by the gather Job: needs a storage class with ReadWriteMany (NFS,
# CephFS, a cloud file store). Without one, see docs/deploy.md for gathering from the logs.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: biped-sweep-results
  labels:
    app.kubernetes.io/name: biped-sweep
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 1Gi
