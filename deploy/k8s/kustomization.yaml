# bobmimic on Kubernetes: kubectl apply -k deploy/k8s
# First, in the namespace: the credentials (from deploy/make-secrets.sh) and the assets volume:
#   kubectl create namespace bobmimic
#   kubectl -n bobmimic create secret generic bobmimic-zenoh --from-file=deploy/.secrets/
# and fill the bobmimic-assets volume (assets.yaml) with the contents of ../shared/assets.
# Scale the actors: kubectl -n bobmimic scale deployment/actor --replicas=N
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: bobmimic
labels:
  - pairs: { app.kubernetes.io/part-of: bobmimic }
resources:
  - namespace.yaml
  - assets.yaml
  - router.yaml
  - learner.yaml
  - curriculum.yaml
  - evaluator.yaml
  - actor.yaml
  - prometheus.yaml
