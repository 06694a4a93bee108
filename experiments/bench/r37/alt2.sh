#!/bin/bash
# Round 37's alternation (README, The replay server): rounds FIRST..LAST of `fa-ddqn replay
# bench`, three release binaries one after the other in each round, on an idle machine:
#   runs/bin/fa-ddqn-base  commit c2f6f80 (before)
#   runs/bin/fa-ddqn-r37a  the learner's allocator in the bench client + the learner rows at
#                          1 and 2 batches ahead (round 37's commit without stored planes as views)
#   runs/bin/fa-ddqn-r37b  round 37's commit
# (each `cargo build --release --locked --bin fa-ddqn` at its source, copied there).
#   experiments/bench/r37/alt2.sh FIRST LAST; python3 experiments/bench_ratio.py experiments/bench/r37/alt2-*.txt
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../../.."
for r in $(seq "$1" "$2"); do
  for b in base r37a r37b; do
    "./runs/bin/fa-ddqn-$b" replay bench 2>/dev/null > "experiments/bench/r37/alt2-$b-$r.txt"
  done
done
