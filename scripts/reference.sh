#!/usr/bin/env bash
# [harness] the reference run: every method on the full mini:test split (the shipped
# checkpoints, seed 0), its summary.md, and the leaderboard made from it. Usage:
#
#   bash scripts/reference.sh [OUT]      (default results/reference; WORKERS=N, default 2)
#
# writes OUT/mini_test/ (the run: summary.csv, summary.md, objects.csv, grasps.csv,
# manifest.json; 95% bootstrap-over-objects intervals, 1,000 replicates) and OUT/leaderboard.csv,
# OUT/leaderboard.md (which differences lie inside the paired intervals). Most of its time is the
# methods' test-time optimisation (DGTR's AB-TTA, GraspTTA's and UniDexGrasp's ContactNet
# TTA), which runs in this process whatever WORKERS is.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
OUT=${1:-results/reference}
bench run --dataset mini:test --workers "${WORKERS:-2}" --out "$OUT/mini_test" \
  --methods gt,dgtr,dgtr_star=dgtr,ddg,grasptta,unidexgrasp,scenediffuser --method-arg dgtr_star.top_k=4 --bootstrap 1000
bench leaderboard "$OUT/mini_test" --export "$OUT/leaderboard.csv" --md "$OUT/leaderboard.md" --bootstrap 1000
