#!/usr/bin/env bash
# A bounded soak: runs a 1-actor local cluster (`fa-ddqn train --actors 1`) for SECONDS,
# samples the resident memory (VmRSS) of the replay, learner and actor processes every
# 10 s into RUN_DIR/soak-rss.csv, stops the run (SIGINT, as Ctrl-C) and prints each role's
# range, the means of the two halves and the least-squares slope (MiB per minute), and the
# replay's MiB per item held. Linux only (/proc).
#
#   ./scripts/soak.sh [CONFIG] [SECONDS] [RUN_DIR]     # default configs/cpu.toml 600 runs/soak
#
# FA_DDQN_BIN names the binary (default target/release/fa-ddqn, built if missing).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
config=${1:-configs/cpu.toml}
seconds=${2:-600}
run_dir=${3:-runs/soak}
bin=${FA_DDQN_BIN:-target/release/fa-ddqn}
if [ ! -x "$bin" ]; then
  ./scripts/setup.sh
  # shellcheck source=/dev/null
  source .deps/env.sh
  cargo build --release --locked --bin fa-ddqn
fi
if [ -e "$run_dir" ]; then
  echo "soak: $run_dir exists; name a new run directory" >&2
  exit 2
fi
mkdir -p "$run_dir"
log="$run_dir/soak-train.log"
"$bin" train --config "$config" --actors 1 --run-dir "$run_dir" >"$log" 2>&1 &
train=$!
trap 'kill -INT "$train" 2>/dev/null || true' EXIT

# The local cluster logs each role's pid as it starts it.
pid_of() { sed -n "s/.*started role=\"$1\" pid=\([0-9]*\).*/\1/p" "$log" | tail -n 1; }
for _ in $(seq 120); do
  [ -n "$(pid_of actor-0)" ] && break
  kill -0 "$train" 2>/dev/null || { echo "soak: the run ended early, see $log" >&2; exit 1; }
  sleep 1
done
replay=$(pid_of replay) learner=$(pid_of learner) actor=$(pid_of actor-0)
[ -n "$replay" ] && [ -n "$learner" ] && [ -n "$actor" ] || { echo "soak: no role pids in $log" >&2; exit 1; }

rss() { awk '/^VmRSS/ { print $2 }' "/proc/$1/status" 2>/dev/null || echo 0; }
out="$run_dir/soak-rss.csv"
echo "t_s,replay_kb,learner_kb,actor_kb,replay_items" >"$out"
start=$(date +%s)
while [ $(( $(date +%s) - start )) -lt "$seconds" ] && kill -0 "$train" 2>/dev/null; do
  items=$(tail -n 1 "$run_dir/metrics.csv" 2>/dev/null | cut -d, -f8 || true)
  case "$items" in ''|*[!0-9]*) items=0 ;; esac
  echo "$(( $(date +%s) - start )),$(rss "$replay"),$(rss "$learner"),$(rss "$actor"),$items" >>"$out"
  sleep 10
done
kill -INT "$train" 2>/dev/null || true
wait "$train" || true
trap - EXIT

python3 - "$out" <<'PY'
import csv, sys
rows = [r for r in csv.DictReader(open(sys.argv[1]))
        if all(r[k] not in ("", "0") for k in ("replay_kb", "learner_kb", "actor_kb"))]
if len(rows) < 4:
    sys.exit(f"soak: only {len(rows)} samples in {sys.argv[1]}")
t = [float(r["t_s"]) for r in rows]
def fit(x, y):
    mx, my = sum(x) / len(x), sum(y) / len(y)
    sxx = sum((a - mx) ** 2 for a in x)
    b = sum((a - mx) * (c - my) for a, c in zip(x, y)) / sxx if sxx else 0.0
    return b, my - b * mx
print(f"{len(rows)} samples over {t[-1] - t[0]:.0f} s ({sys.argv[1]})")
for role in ("replay", "learner", "actor"):
    v = [float(r[f"{role}_kb"]) / 1024 for r in rows]
    h = len(v) // 2
    slope, _ = fit(t, v)
    print(f"{role:8s} {min(v):7.0f}-{max(v):7.0f} MiB, halves {sum(v[:h]) / h:7.0f} / "
          f"{sum(v[h:]) / (len(v) - h):7.0f} MiB, slope {slope * 60:+.2f} MiB/min")
items = [float(r["replay_items"]) for r in rows]
if max(items) > min(items):
    per_item, base = fit(items, [float(r["replay_kb"]) / 1024 for r in rows])
    print(f"replay   {per_item:.3f} MiB per item held on a {base:.0f} MiB base "
          f"({min(items):.0f}-{max(items):.0f} items)")
PY
