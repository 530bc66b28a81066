# Applied after the sweep Job is complete: kubectl apply -k docker/k8s/sweep/gather
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - job.yaml
images:
  - name: biped-server
    newName: biped-server
    newTag: latest
