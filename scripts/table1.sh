#!/usr/bin/env bash
# Reproduces the README's learning figures on a CPU: trains the learning systems of Table I
# with configs/cpu.toml (4000 iterations each), then evaluates them beside Random with the
# Table I protocol. Usage: scripts/table1.sh [OUT_DIR] (default runs/table1).
# FA_DDQN_TABLE1_SYSTEMS picks the systems (default "fa-ddqn to-dqn"; the README's ablation
# rows add fa-dqn and fa-ddqn-zero); FA_DDQN_TABLE1_CONFIG the config file.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=/dev/null
source .deps/env.sh
bin=${FA_DDQN_BIN:-target/release/fa-ddqn}
out=${1:-runs/table1}
config=${FA_DDQN_TABLE1_CONFIG:-configs/cpu.toml}
read -r -a systems <<< "${FA_DDQN_TABLE1_SYSTEMS:-fa-ddqn to-dqn}"
args=(--system random)
for system in "${systems[@]}"; do
  "$bin" train --config "$config" --system "$system" --run-dir "$out/$system"
done
for system in "${systems[@]}"; do
  last=$(find "$out/$system/checkpoints" -maxdepth 1 -name 'iter-*' | sort | tail -1)
  args+=(--system "$system" --checkpoint "$last")
done
"$bin" eval --config "$config" "${args[@]}" --out "$out/eval"
