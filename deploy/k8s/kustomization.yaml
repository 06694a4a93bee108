# The training cluster on Kubernetes: `kubectl apply -k deploy/k8s` (or `kustomize build`).
# Same image, flags and config as deploy/compose.yaml. Scale actors with
# `kubectl -n fa-ddqn scale deployment/actor --replicas=N`; a GPU learner: deploy/k8s/gpu.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: fa-ddqn
labels:
  - pairs:
      app.kubernetes.io/part-of: fa-ddqn
resources:
  - namespace.yaml
  - ../config
  - runs.yaml
  - replay.yaml
  - learner.yaml
  - actor.yaml
# The image of deploy/build-images.sh. Push it to your registry and name it here
# (newName: registry.example.com/fa-ddqn), or load it into a local cluster (kind load,
# minikube image load): the pods pull only when the node lacks it (IfNotPresent).
images:
  - name: fa-ddqn
    newTag: latest
