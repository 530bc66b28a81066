# biped-server on Kubernetes: kubectl apply -k docker/k8s  (docs/deploy.md)
# The sweep Job is a separate kustomization (sweep/), applied when a sweep is wanted.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service.yaml
  - hpa.yaml
# point this at the registry the cluster pulls from, e.g.
#   kustomize edit set image biped-server=registry.example.org/biped-server:0.1.0
images:
  - name: biped-server
    newName: biped-server
    newTag: latest
