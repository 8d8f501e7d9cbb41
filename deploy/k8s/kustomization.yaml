# kubectl apply -f deploy/k8s/namespace.yaml
# kubectl -n flyby create secret generic flyby-tokens ...   (see secret.yaml)
# kubectl apply -k deploy/k8s
#
# secret.yaml is deliberately not listed below: applying its placeholder
# values would replace the real tokens.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: flyby
resources:
  - namespace.yaml
  - server-pvc.yaml
  - server-deployment.yaml
  - server-service.yaml
  - worker-deployment.yaml
# Point these at the image you pushed (docker build -f deploy/Dockerfile .).
images:
  - name: flyby
    newName: flyby
    newTag: latest
