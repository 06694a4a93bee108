#!/usr/bin/env bash
# Runs the main job: installs what the build needs (scripts/setup.sh, quick when done),
# builds `fa-ddqn` in release mode and runs it. With no arguments it trains FA-DDQN on the
# embedded single-machine default (configs/cpu.toml: replay, learner and one actor in one
# process) into runs/fa-ddqn-cpu/; otherwise the arguments go to `fa-ddqn`, e.g.
#   ./scripts/run.sh eval --config configs/cpu.toml --system random --system fa-ddqn \
#       --checkpoint runs/fa-ddqn-cpu/checkpoints/iter-00004000
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
if [ $# -eq 0 ]; then
  set -- train --config configs/cpu.toml
fi
cargo run --release --locked --bin fa-ddqn -- "$@"
