# Actors push over iceoryx2 shared memory instead of gRPC (same host only):
#   docker compose -f deploy/compose.yaml -f deploy/compose.shm.yaml up
# iceoryx2 keeps its segments in /dev/shm and its discovery files under /tmp/iceoryx2, so the
# actors join the replay's IPC namespace (one sized /dev/shm) and share a volume at
# /tmp/iceoryx2 with it.

services:
  replay:
    environment:
      FA_DDQN_REPLAY_SHM: "true"
    ipc: shareable
    shm_size: 1gb
    volumes:
      - iceoryx2:/tmp/iceoryx2

  actor:
    environment:
      FA_DDQN_TRANSPORT: shm
    ipc: service:replay
    volumes:
      - iceoryx2:/tmp/iceoryx2

volumes:
  iceoryx2:
