#!/bin/bash
# Round 38's alternation (README, The replay server): rounds FIRST..LAST of `fa-ddqn replay
# bench --transitions 4000`, two release binaries one after the other in each round, on an
# idle machine:
#   runs/bin/fa-ddqn-base  commit c399bd8 (before)
#   runs/bin/fa-ddqn-r38   round 38's commit (the server's shared frames, the client's SharedStreaming)
# (each `cargo build --release --locked --bin fa-ddqn` at its source, copied there).
#   experiments/bench/r38/alt3.sh FIRST LAST
# The other files here, same VM, same session:
#   long-{base,r38a,r38b}-N.txt  --transitions 4000; r38a: the server's shared frames alone;
#                                r38b: r38a with client HTTP/2 windows of 32 / 64 MiB (refuted)
#   l2-{base,r38c,r38d}-N.txt    --transitions 4000; r38c: the server change for all three
#                                sampling methods; r38d: with the client's SharedStreaming
#   short-{base,r38a,r38b}-N.txt the default 1000 transitions
#   b2-{base,tun}-N.txt          c399bd8 without and with GLIBC_TUNABLES=glibc.malloc.mmap_threshold=
#                                67108864:glibc.malloc.trim_threshold=1073741824 (server included; refuted)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../../.."
for r in $(seq "$1" "$2"); do
  for b in base r38; do
    "./runs/bin/fa-ddqn-$b" replay bench --transitions 4000 2>/dev/null > "experiments/bench/r38/alt3-$b-$r.txt"
  done
done
