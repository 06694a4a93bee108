#!/usr/bin/env bash
# Reproduces the README's Table I on a CPU: trains the learning systems with configs/cpu.toml
# (4000 iterations each, one libtorch thread per run, FA_DDQN_TABLE1_JOBS runs at a time),
# each with every seed of its list, then evaluates all of them beside Random in one `eval`
# run (one row per seed and a mean ± SD row per system).
#
# Usage: scripts/table1.sh [OUT_DIR]   (default runs/table1)
#   FA_DDQN_TABLE1_SYSTEMS  systems trained with FA_DDQN_TABLE1_SEEDS
#                           (default "fa-ddqn to-dqn fa-dqn", as the README's table)
#   FA_DDQN_TABLE1_SEEDS    their training seeds (default "0 1 2")
#   FA_DDQN_TABLE1_ABLATIONS systems trained with FA_DDQN_TABLE1_ABLATION_SEEDS
#                           (default "fa-ddqn-zero fa-ddqn-no-curriculum")
#   FA_DDQN_TABLE1_ABLATION_SEEDS  their training seeds (default: FA_DDQN_TABLE1_SEEDS,
#                           as the README's table since round 28)
#   FA_DDQN_TABLE1_JOBS     trainings at a time (default 2: one per core)
#   FA_DDQN_TABLE1_CONFIG   the config file (default configs/cpu.toml)
#   FA_DDQN_TABLE1_EVAL_CONFIG  the config the evaluations use (default: the training one;
#                           whatever [sim.generators] trained on, Table I's sets are drawn
#                           with `eval.generators`, the standard generators by default)
#   FA_DDQN_TABLE1_SCENES   scene files evaluated after Table I by Random and the systems
#                           of FA_DDQN_TABLE1_SYSTEMS (default: scenes/ood-*.toml; "" skips)
#   FA_DDQN_TABLE1_SCENE_EPISODES  episodes per scene file (default 50)
# Disk: a training holds up to three replay checkpoints (about 6 GB) while it runs and one
# (about 2 GB) once it has finished, so the fifteen runs need about 46 GB.
# Each run is evaluated with its policy (`RUN/policy/`, the checkpoint that `[train.selection]`
# chose when its training ended). A training whose run directory already holds its policy is
# not run again, and an interrupted one continues (--resume), so the script can be stopped and
# started again.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=/dev/null
source .deps/env.sh
bin=${FA_DDQN_BIN:-target/release/fa-ddqn}
out=${1:-runs/table1}
config=${FA_DDQN_TABLE1_CONFIG:-configs/cpu.toml}
eval_config=${FA_DDQN_TABLE1_EVAL_CONFIG:-$config}
jobs=${FA_DDQN_TABLE1_JOBS:-2}
read -r -a systems <<< "${FA_DDQN_TABLE1_SYSTEMS:-fa-ddqn to-dqn fa-dqn}"
read -r -a seeds <<< "${FA_DDQN_TABLE1_SEEDS:-0 1 2}"
read -r -a ablations <<< "${FA_DDQN_TABLE1_ABLATIONS-fa-ddqn-zero fa-ddqn-no-curriculum}"
read -r -a ablation_seeds <<< "${FA_DDQN_TABLE1_ABLATION_SEEDS:-${seeds[*]}}"
mkdir -p "$out"

runs=()
for system in "${systems[@]}"; do
  for seed in "${seeds[@]}"; do runs+=("$system:$seed"); done
done
for system in "${ablations[@]}"; do
  for seed in "${ablation_seeds[@]}"; do runs+=("$system:$seed"); done
done

# The run's policy: the checkpoint that `[train.selection]` chose when training ended.
policy() { printf '%s/policy' "$1"; }

train_one() {
  local system=${1%%:*} seed=${1##*:} threads=${2:-1}
  local dir="$out/$system-s$seed"
  if [ -f "$(policy "$dir")/selected.json" ]; then
    echo "[table1] $system seed $seed: done already"
    return
  fi
  local resume=()
  if compgen -G "$dir/checkpoints/iter-*/state.json" >/dev/null; then resume=(--resume); fi
  echo "[table1] training $system seed $seed into $dir"
  local began=$SECONDS
  "$bin" train --config "$config" --system "$system" --seed "$seed" \
    --threads "$threads" --run-dir "$dir" "${resume[@]}" >"$dir.log" 2>&1
  echo "[table1] $system seed $seed: $((SECONDS - began)) s"
  # A finished run keeps its networks; of its replay checkpoints (1–2 GB each, one per
  # kept checkpoint) only the newest, to go on training from (`--resume --iterations N`):
  # nine runs with all of them filled a 63 GB disk (round 20).
  local ckpt
  for ckpt in $(compgen -G "$dir/checkpoints/iter-*/replay" | sort | head -n -1); do
    rm -rf "$ckpt"
  done
}

# One libtorch thread per run (a run is reproducible for a given thread count, and the
# table's runs all used one).
for run in "${runs[@]}"; do
  while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do wait -n; done
  train_one "$run" 1 &
done
wait

args=(--system random)
for run in "${runs[@]}"; do
  system=${run%%:*} seed=${run##*:}
  args+=(--system "$system" --checkpoint "$(policy "$out/$system-s$seed")")
done
"$bin" eval --config "$eval_config" "${args[@]}" --out "$out/eval"

# Generalisation: the same policies on scene files unlike the generators (other fixture
# shapes and layouts, sizes, masses, frictions), one trial per file.
read -r -a scene_files <<< "${FA_DDQN_TABLE1_SCENES-$(ls scenes/ood-*.toml 2>/dev/null | tr '\n' ' ')}"
if [ "${#scene_files[@]}" -gt 0 ]; then
  args=(--system random)
  for system in "${systems[@]}"; do
    for seed in "${seeds[@]}"; do
      args+=(--system "$system" --checkpoint "$(policy "$out/$system-s$seed")")
    done
  done
  for f in "${scene_files[@]}"; do args+=(--scene "$f"); done
  "$bin" eval --config "$eval_config" "${args[@]}" --trials 1 \
    --episodes "${FA_DDQN_TABLE1_SCENE_EPISODES:-50}" --out "$out/eval-scenes"
fi
