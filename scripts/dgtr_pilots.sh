#!/usr/bin/env bash
# The learning-rate pilots of the shipped DGTR (dgtr/model/weights/dgtr_mini/TRAINING.md):
# two runs of issue 23's first-retrain recipe (results/dgtr_retrain_23/config.toml, what
# dgtr/model/configs/mini_full_cpu.toml said until the second retrain) that differ only in train.lr, each
# the first steps of the final run's schedule (the better one on validation goes on to
# the end). Then `bench diagnose` of each at a checkpoint, on the 10 validation objects
# held out of mini:train-full (never mini:test). Usage:
#
#   bash scripts/dgtr_pilots.sh train             # both pilots, side by side, 1 thread each (background)
#   bash scripts/dgtr_pilots.sh diagnose STEP     # the figures of both at checkpoint STEP
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
LRS=${LRS:-"2e-4 2e-3"}
case "${1:-}" in
  train)
    mkdir -p runs
    for lr in $LRS; do
      OMP_NUM_THREADS=1 nohup bench train dgtr --config results/dgtr_retrain_23/config.toml --set train.lr=$lr \
        --out runs/pilot_lr$lr > runs/pilot_lr$lr.log 2>&1 &
    done ;;
  diagnose)
    step=$(printf "%07d" "$2")
    for lr in $LRS; do
      val=$(python -c "import json; print(','.join(json.load(open('runs/pilot_lr$lr/split.json'))['val']))")
      OMP_NUM_THREADS=1 bench diagnose dgtr --method-arg dgtr.checkpoint=runs/pilot_lr$lr/checkpoints/step-$step \
        --dataset mini:train-full --objects "$val" --workers 1 --out runs/pilot_lr$lr/diagnose-$step.json
    done ;;
  *) echo "usage: $0 train | diagnose STEP" >&2; exit 2 ;;
esac
