#!/usr/bin/env bash
# The [baselines] tables on mini:test. Every baseline runs with its shipped checkpoint
# (baselines/weights/<name>: trained on mini:train-full, the same 10 validation objects
# as DGTR; scripts/train_baselines.sh); DGTR's rows are its own run (scripts/dgtr_data_scale.sh
# test, or the checkpoint named by DGTR). Usage:
#
#   bash scripts/baselines_tables.sh [OUT] [baselines|latency|all]      (defaults: results all)
#
# baselines -> OUT/baselines_mini_test/: DDG, GraspTTA, UniDexGrasp (1 pass, + ContactNet
#   TTA: the Table 1 row), SceneDiffuser plain and physics-guided, and the multi-pass rows:
#   UniDexGrasp 1x16, 4x4, 16x1 without test-time adaptation (DGTR's raw row is its 1x16).
# latency -> OUT/baselines_latency.txt: predict() at batch 1, one CPU thread,
#   median of 20, a 1,024-point cloud (the networks' input: no farthest-point reduction
#   is timed), DGTR raw and UniDexGrasp 1x16, 4x4, 16x1, side by side in one process.
set -euo pipefail
OUT=${1:-results}
WHAT=${2:-all}
DGTR=${DGTR:-dgtr/model/weights/dgtr_mini}
cd "$(dirname "$0")/.."
. .venv/bin/activate
WORKERS=${WORKERS:-2}
UNI=(--method-arg unidexgrasp_1x16.tta=False
     --method-arg unidexgrasp_4x4.tta=False --method-arg unidexgrasp_4x4.passes=4
     --method-arg unidexgrasp_16x1.tta=False --method-arg unidexgrasp_16x1.passes=16)
if [ "$WHAT" = baselines ] || [ "$WHAT" = all ]; then
  bench run --dataset mini:test --workers "$WORKERS" --out "$OUT/baselines_mini_test" \
    --methods ddg,grasptta,unidexgrasp,scenediffuser,scenediffuser_guided=scenediffuser,unidexgrasp_1x16=unidexgrasp,unidexgrasp_4x4=unidexgrasp,unidexgrasp_16x1=unidexgrasp \
    --method-arg scenediffuser_guided.guidance=1.0 "${UNI[@]}"
fi
if [ "$WHAT" = latency ] || [ "$WHAT" = all ]; then
  bench perf latency --dataset mini:test --repeats 20 --points 1024 \
    --methods dgtr_1x16=dgtr,unidexgrasp_1x16=unidexgrasp,unidexgrasp_4x4=unidexgrasp,unidexgrasp_16x1=unidexgrasp \
    --method-arg dgtr_1x16.tta=False --method-arg dgtr_1x16.checkpoint="$DGTR" "${UNI[@]}" \
    | tee "$OUT/baselines_latency.txt"
fi
