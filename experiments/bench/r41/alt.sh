#!/usr/bin/env bash
# alternate binaries named in $@ over ROUNDS rounds: replay bench of the separate-process rows
cd /work/main && source .deps/env.sh
rounds=$1; shift
for r in $(seq $rounds); do
  for b in "$@"; do
    echo "::: round $r runs/bin/fa-ddqn-$b  $(date +%T)"
    runs/bin/fa-ddqn-$b replay bench --transitions 4000 --priority-updates 100000 2>/dev/null | grep -E "sample|learner|insert"
  done
done
echo "::: done $(date +%T)"
