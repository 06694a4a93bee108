#!/usr/bin/env bash
# `fa-ddqn bench` (select and learn times of the Q-network trunks) and the eager PyTorch
# reference of the same network and step (scripts/pytorch_reference.py), one after the other
# with the same threads, rotations and batch, so that each figure can be quoted beside the
# peer's: the reference as PyTorch runs by default, then with fa-ddqn's allocator settings
# (glibc tunables, from the line `fa-ddqn bench` prints them on). PyTorch is the torch 2.11.0
# wheel that scripts/setup.sh caches, installed with its dependencies (about 4.7 GB, from
# PyPI) into .deps/pytorch on first use.
#
#   scripts/bench-vs-pytorch.sh [CONFIG] [ROUNDS]      # default configs/cpu.toml, 1 round
#
# Run it on an otherwise idle machine.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
config=${1:-configs/cpu.toml}
rounds=${2:-1}
./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
if ! .deps/pytorch/bin/python -c 'import torch' 2>/dev/null; then
  echo "::: installing the cached torch 2.11.0 wheel and its dependencies into .deps/pytorch"
  python3 -m venv .deps/pytorch
  .deps/pytorch/bin/pip install --quiet "${FA_DDQN_CACHE:-$HOME/.cache/fa-ddqn}"/wheels/torch-2.11.0/torch-2.11.0-*.whl
fi
cargo build --release --locked --bin fa-ddqn
for round in $(seq "$rounds"); do
  echo "::: round $round of $rounds: fa-ddqn bench --config $config"
  ours=$(target/release/fa-ddqn bench --config "$config")
  echo "$ours"
  # The same threads, rotations and batch as the line `fa-ddqn bench` starts with.
  header=$(head -1 <<<"$ours")
  threads=$(sed -E 's/.* ([0-9]+) threads.*/\1/' <<<"$header")
  rotations=$(sed -E 's/.* ([0-9]+) rotations.*/\1/' <<<"$header")
  batch=$(sed -E 's/.*batch ([0-9]+).*/\1/' <<<"$header")
  reference=(.deps/pytorch/bin/python scripts/pytorch_reference.py --threads "$threads"
    --rotations "$rotations" --batch "$batch")
  echo "::: round $round of $rounds: PyTorch reference"
  "${reference[@]}"
  # fa-ddqn sets its allocator's thresholds itself (src/allocator.rs) and prints them as
  # glibc tunables; the reference runs again with the same, to compare like with like.
  tunables=$(sed -nE 's/^allocator: GLIBC_TUNABLES=//p' <<<"$ours")
  if [ -n "$tunables" ]; then
    echo "::: round $round of $rounds: PyTorch reference, GLIBC_TUNABLES=$tunables"
    GLIBC_TUNABLES=$tunables "${reference[@]}"
  fi
done
