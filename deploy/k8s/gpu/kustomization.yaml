# deploy/k8s with the learner on one NVIDIA GPU: `kubectl apply -k deploy/k8s/gpu`.
# The image must then hold a CUDA build of fa-ddqn with libtorch's CUDA libraries (build the
# binary on a CUDA machine and pass it to deploy/build-images.sh --binary), and the learner
# must be told to use it: set `device = "auto"` under [train] in deploy/config/cluster.toml
# (CUDA where the pod has a GPU, the CPU in the actors).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ..
patches:
  - target:
      kind: Deployment
      name: learner
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/resources/limits
        value:
          nvidia.com/gpu: 1
