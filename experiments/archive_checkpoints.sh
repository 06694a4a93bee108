#!/usr/bin/env bash
# Round 15 (NOTES): while trainings run, copies every complete checkpoint of the run
# directories under OUT_DIR, without its replay, into RUN/archive/ (the training itself keeps
# only its newest three). Stops when OUT_DIR/archive.stop exists.
set -uo pipefail
out=${1:?usage: archive_checkpoints.sh OUT_DIR}
while [ ! -e "$out/archive.stop" ]; do
  for ck in "$out"/*/checkpoints/iter-*; do
    [ -f "$ck/state.json" ] || continue
    run=${ck%/checkpoints/*}
    dest="$run/archive/$(basename "$ck")"
    [ -f "$dest/state.json" ] && continue
    mkdir -p "$dest.tmp"
    tar -C "$ck" --exclude=./replay -cf - . | tar -C "$dest.tmp" -xf - || continue
    mv "$dest.tmp" "$dest"
  done
  sleep 20
done
