#!/usr/bin/env bash
# The [data-scale] training-set-size curve: DGTR retrained with the shipped configuration
# (dgtr/model/configs/mini_cpu.toml, unchanged but for the dataset) on the bigger split
# mini:train-full, on all of its training objects and on 150 of them (the same 10
# validation objects both times), then each scored on mini:test next to the shipped
# model (mini:train: 50 training objects). Usage:
#
#   bash scripts/dgtr_data_scale.sh [train|test|all] RUNS OUT      (defaults: all runs results)
#
# train: both trainings side by side, one thread each (about 1.6 h on this 2-core CPU;
# resumable: rerun to continue); test: for each run, the raw network and + AB-TTA (the
# default dgtr row) on mini:test, into OUT/dgtr_scale_<n>/.
set -euo pipefail
WHAT=${1:-all}
RUNS=${2:-runs}
OUT=${3:-results}
cd "$(dirname "$0")/.."
. .venv/bin/activate
CFG=dgtr/model/configs/mini_cpu.toml

if [ "$WHAT" = train ] || [ "$WHAT" = all ]; then
  bench train dgtr --config "$CFG" --set 'train.dataset="mini:train-full"' --out "$RUNS/dgtr_full" &
  full=$!
  bench train dgtr --config "$CFG" --set 'train.dataset="mini:train-full"' --set train.max_objects=150 \
    --out "$RUNS/dgtr_full150" &
  half=$!
  wait "$full"
  wait "$half"
fi

if [ "$WHAT" = test ] || [ "$WHAT" = all ]; then
  for run in dgtr_full150 dgtr_full; do
    M="$RUNS/$run/model"
    bench run --dataset mini:test --workers 2 --out "$OUT/dgtr_scale_${run#dgtr_}" \
      --methods raw=dgtr,dgtr --method-arg raw.checkpoint="$M" --method-arg raw.tta=False \
      --method-arg dgtr.checkpoint="$M"
  done
fi
