#!/usr/bin/env bash
# Reproduces the README's learning figures on a CPU: trains FA-DDQN and TO-DQN with
# configs/cpu.toml (4000 iterations each), then evaluates Random, TO-DQN and FA-DDQN with
# the Table I protocol. Usage: scripts/table1.sh [OUT_DIR] (default runs/table1).
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=/dev/null
source .deps/env.sh
bin=${FA_DDQN_BIN:-target/release/fa-ddqn}
out=${1:-runs/table1}
config=${FA_DDQN_TABLE1_CONFIG:-configs/cpu.toml}
for system in fa-ddqn to-dqn; do
  "$bin" train --config "$config" --system "$system" --run-dir "$out/$system"
done
last() { find "$out/$1/checkpoints" -maxdepth 1 -name 'iter-*' | sort | tail -1; }
"$bin" eval --config "$config" \
  --system random --system to-dqn --system fa-ddqn \
  --checkpoint "$(last to-dqn)" --checkpoint "$(last fa-ddqn)" \
  --out "$out/eval"
