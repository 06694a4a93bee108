# The FA-DDQN training cluster: one replay server, one learner, N actors.
#
#   deploy/build-images.sh                      # builds the image fa-ddqn:latest, no registry
#   docker compose -f deploy/compose.yaml up    # (or `docker-compose`, or `cd deploy` first)
#   docker compose -f deploy/compose.yaml up --scale actor=4
#
# Compose Specification (no `version:`), read by both `docker compose` and docker-compose
# 1.29. Every container runs the same image with the same mounted config (FA_DDQN_CONFIG,
# default ./config/cluster.toml); ports are published on ${FA_DDQN_BIND:-127.0.0.1}, set a
# FA_DDQN_*_PORT variable to an empty string for a free host port (`docker compose port`
# tells which). iceoryx2 shared-memory transport: add -f deploy/compose.shm.yaml.

x-role: &role
  image: ${FA_DDQN_IMAGE:-fa-ddqn:latest}
  environment:
    FA_DDQN_CONFIG: /etc/fa-ddqn/config.toml
    RUST_LOG: ${RUST_LOG:-info}
  volumes:
    - ${FA_DDQN_CLUSTER_CONFIG:-./config/cluster.toml}:/etc/fa-ddqn/config.toml:ro
    - runs:/runs
  stop_grace_period: 60s

services:
  replay:
    <<: *role
    command:
      - replay
      - serve
      - --listen=0.0.0.0:50051
      - --checkpoint-dir=/checkpoints
      - --resume-if-present
      - --metrics-listen=0.0.0.0:9100
    volumes:
      - ${FA_DDQN_CLUSTER_CONFIG:-./config/cluster.toml}:/etc/fa-ddqn/config.toml:ro
      - replay-checkpoints:/checkpoints
    ports:
      - ${FA_DDQN_BIND:-127.0.0.1}:${FA_DDQN_REPLAY_PORT-50051}:50051
      - ${FA_DDQN_BIND:-127.0.0.1}:${FA_DDQN_REPLAY_METRICS_PORT-9100}:9100
    healthcheck:
      test: ["CMD", "/usr/local/bin/fa-ddqn", "health", "127.0.0.1:50051"]
      interval: 2s
      timeout: 5s
      retries: 5
      start_period: 60s
    restart: unless-stopped

  learner:
    <<: *role
    command:
      - learner
      - --resume-if-present
      - --metrics-listen=0.0.0.0:9101
    ports:
      - ${FA_DDQN_BIND:-127.0.0.1}:${FA_DDQN_LEARNER_PORT-50052}:50052
      - ${FA_DDQN_BIND:-127.0.0.1}:${FA_DDQN_LEARNER_METRICS_PORT-9101}:9101
    depends_on:
      replay:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/usr/local/bin/fa-ddqn", "health", "127.0.0.1:50052"]
      interval: 2s
      timeout: 5s
      retries: 5
      # It trains the run's Siamese net first when the `runs` volume has none.
      start_period: 900s
    restart: on-failure

  actor:
    <<: *role
    command:
      - actor
      - --id=auto
      - --metrics-listen=0.0.0.0:9102
    ports:
      # Scaled: each replica gets a free host port (`docker compose port --index=N actor 9102`).
      - ${FA_DDQN_BIND:-127.0.0.1}::9102
    depends_on:
      replay:
        condition: service_healthy
      learner:
        condition: service_healthy
    restart: on-failure

volumes:
  runs:
  replay-checkpoints:
