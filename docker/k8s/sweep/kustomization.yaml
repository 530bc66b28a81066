# A sweep split into shards, one per index of an Indexed Job: kubectl apply -k docker/k8s/sweep
# Each shard writes part-INDEX.csv to the shared volume; once the Job is complete, the gather Job
# (kubectl apply -k docker/k8s/sweep/gather) joins them (docs/deploy.md, "A sweep as an Indexed Job").
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - pvc.yaml
  - job.yaml
# the sweep file (docs/sweeps.md); replace sweep.json, or point this at another file
configMapGenerator:
  - name: biped-sweep
    files:
      - sweep.json
images:
  - name: biped-server
    newName: biped-server
    newTag: latest
