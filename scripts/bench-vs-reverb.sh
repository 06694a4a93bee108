#!/usr/bin/env bash
# `fa-ddqn replay bench` and DeepMind Reverb on the same paths (scripts/reverb_bench.py: same
# payload, table size, batch and keys per call), one after the other on this machine, so that
# each figure can be quoted beside the peer's. Reverb 0.14 (dm-reverb with tensorflow-cpu
# 2.15, about 1.3 GB) is installed into .deps/reverb on first use, from PyPI.
#
#   scripts/bench-vs-reverb.sh [ROUNDS] [--transitions N] [--priority-updates N] [--side N]
#                              [--in-process-only]
#
# Options go to both benches. Reverb's log lines go to $TMPDIR/reverb-bench.log. Run it on an
# otherwise idle machine.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
rounds=1
if [ $# -gt 0 ] && [[ $1 =~ ^[0-9]+$ ]]; then rounds=$1; shift; fi
./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
if ! .deps/reverb/bin/python -c 'import reverb' 2>/dev/null; then
  echo "::: installing dm-reverb 0.14.0 and tensorflow-cpu 2.15.0 into .deps/reverb"
  python3 -m venv .deps/reverb
  .deps/reverb/bin/pip install --quiet dm-reverb==0.14.0 tensorflow-cpu==2.15.0
fi
cargo build --release --locked --bin fa-ddqn
log="${TMPDIR:-/tmp}/reverb-bench.log"
: >"$log"
for round in $(seq "$rounds"); do
  echo "::: round $round of $rounds: fa-ddqn replay bench $*"
  target/release/fa-ddqn replay bench "$@"
  echo "::: round $round of $rounds: Reverb (scripts/reverb_bench.py $*)"
  .deps/reverb/bin/python scripts/reverb_bench.py "$@" 2>>"$log"
done
