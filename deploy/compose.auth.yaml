# Bearer tokens on the replay and weight services (README, "Bearer tokens"): every role reads
# the read-write token from the Compose secret `fa-ddqn-token`, a file generated once:
#   mkdir -p deploy/secrets && head -c 32 /dev/urandom | base64 | tr -d '=+/' > deploy/secrets/token
#   docker compose -f deploy/compose.yaml -f deploy/compose.auth.yaml up
# (another file: FA_DDQN_TOKEN_SECRET=PATH). From the host:
#   FA_DDQN_TOKEN=$(cat deploy/secrets/token) fa-ddqn replay inspect 127.0.0.1:50051
# Health checks stay open; the shared-memory override combines with this one.

services:
  replay:
    environment:
      FA_DDQN_TOKEN_FILE: /run/secrets/fa-ddqn-token
    secrets:
      - fa-ddqn-token

  learner:
    environment:
      FA_DDQN_TOKEN_FILE: /run/secrets/fa-ddqn-token
    secrets:
      - fa-ddqn-token

  actor:
    environment:
      FA_DDQN_TOKEN_FILE: /run/secrets/fa-ddqn-token
    secrets:
      - fa-ddqn-token

secrets:
  fa-ddqn-token:
    file: ${FA_DDQN_TOKEN_SECRET:-./secrets/token}
