# deploy/k8s with bearer tokens and TLS on the replay and weight services:
# `kubectl apply -k deploy/k8s/secure`, after generating the secrets once (git-ignored):
#   mkdir -p deploy/k8s/secure/secrets
#   head -c 32 /dev/urandom | base64 | tr -d '=+/' > deploy/k8s/secure/secrets/token
#   fa-ddqn tls generate --out deploy/k8s/secure/secrets/tls
# kustomize turns them into the Secrets fa-ddqn-token and fa-ddqn-tls (kustomize reads
# files only from under the kustomization, hence this folder). Every role mounts both; the
# certificate names `replay` and `learner`, the Services' names, so the roles' URLs verify
# it. Kubernetes' gRPC probes cannot speak TLS, so the probes here run `fa-ddqn health`
# (the container's FA_DDQN_TLS_DIR applies). Client certificates too (mutual TLS):
# `require_client_cert = true` under [tls] in deploy/config/cluster.toml.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ..
secretGenerator:
  - name: fa-ddqn-token
    files:
      - token=secrets/token
  - name: fa-ddqn-tls
    files:
      - ca.pem=secrets/tls/ca.pem
      - cert.pem=secrets/tls/cert.pem
      - key.pem=secrets/tls/key.pem
patches:
  - path: replay.yaml
  - path: learner.yaml
  - path: actor.yaml
