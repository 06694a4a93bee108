# The cluster config as the ConfigMap `fa-ddqn-config` (key config.toml), for deploy/k8s/.
# Its own kustomization so that compose.yaml and k8s/ read the one file, cluster.toml.
# No name hash: after changing cluster.toml, `kubectl rollout restart` the workloads.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
generatorOptions:
  disableNameSuffixHash: true
configMapGenerator:
  - name: fa-ddqn-config
    files:
      - config.toml=cluster.toml
