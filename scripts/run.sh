#!/usr/bin/env bash
# Runs the main job: installs what the build needs (scripts/setup.sh, quick when done),
# builds `fa-ddqn` in release mode and runs it. With no arguments it renders a curriculum
# phase-3 scene before and after one Shovel-and-Grasp action into runs/render/ (training
# replaces this default once it exists); otherwise the arguments go to `fa-ddqn`, e.g.
#   ./scripts/run.sh render --scene known --seed 3 --out runs/known-3
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
if [ $# -eq 0 ]; then
  set -- render --scene phase3 --seed 4 --out runs/render --action 107,130,25 --action 93,99,25
fi
cargo run --release --locked --bin fa-ddqn -- "$@"
