# TLS on the replay and weight services (README, "TLS"): every role reads a CA, a
# certificate and its key, generated once into deploy/secrets/tls:
#   fa-ddqn tls generate --out deploy/secrets/tls
#   docker compose -f deploy/compose.yaml -f deploy/compose.tls.yaml up
# (another directory: FA_DDQN_TLS_SECRETS=PATH). The certificate names localhost,
# 127.0.0.1, replay and learner, so the roles' URLs (http://replay:50051, taken as https
# with TLS on) and the health checks verify it. From the host:
#   fa-ddqn replay inspect 127.0.0.1:50051 --tls-dir deploy/secrets/tls
# Client certificates too (mutual TLS): `require_client_cert = true` under [tls] in the
# cluster config. Combines with compose.auth.yaml and compose.shm.yaml.

x-tls: &tls
  environment:
    FA_DDQN_TLS_DIR: /run/secrets
  secrets:
    - source: fa-ddqn-tls-ca
      target: ca.pem
    - source: fa-ddqn-tls-cert
      target: cert.pem
    - source: fa-ddqn-tls-key
      target: key.pem

services:
  replay: *tls
  learner: *tls
  actor: *tls

secrets:
  fa-ddqn-tls-ca:
    file: ${FA_DDQN_TLS_SECRETS:-./secrets/tls}/ca.pem
  fa-ddqn-tls-cert:
    file: ${FA_DDQN_TLS_SECRETS:-./secrets/tls}/cert.pem
  fa-ddqn-tls-key:
    file: ${FA_DDQN_TLS_SECRETS:-./secrets/tls}/key.pem
