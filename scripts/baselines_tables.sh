#!/usr/bin/env bash
# The [baselines] tables on mini:test, every method with its shipped checkpoint (all
# trained on mini:train-full with the same 10 validation objects; scripts/train_baselines.sh):
#
#   bash scripts/baselines_tables.sh [OUT] [table1|multipass|all]      (defaults: results all)
#
# table1: the paper's Table 1 (gt, DGTR + AB-TTA, DGTR*, DDG, GraspTTA, UniDexGrasp,
# SceneDiffuser plain and physics-guided) -> OUT/baselines_table1/.
# multipass: UniDexGrasp 1x16, 4x4, 16x1 and DGTR 1x16, all raw (no test-time
# adaptation): the diversity table -> OUT/baselines_multipass/, and each one's predict()
# time at batch 1 on one CPU thread (median of 20, 1,024-point cloud: the networks' input)
# -> OUT/baselines_multipass/latency.txt.
set -euo pipefail
OUT=${1:-results}
WHAT=${2:-all}
cd "$(dirname "$0")/.."
. .venv/bin/activate
WORKERS=${WORKERS:-2}
if [ "$WHAT" = table1 ] || [ "$WHAT" = all ]; then
  bench run --dataset mini:test --workers "$WORKERS" --out "$OUT/baselines_table1" \
    --methods gt,dgtr,dgtr_star=dgtr,ddg,grasptta,unidexgrasp,scenediffuser,scenediffuser_guided=scenediffuser \
    --method-arg dgtr_star.top_k=4 --method-arg scenediffuser_guided.guidance=1.0
fi
MP=(--methods dgtr_1x16=dgtr,unidexgrasp_1x16=unidexgrasp,unidexgrasp_4x4=unidexgrasp,unidexgrasp_16x1=unidexgrasp
    --method-arg dgtr_1x16.tta=False --method-arg unidexgrasp_1x16.tta=False
    --method-arg unidexgrasp_4x4.tta=False --method-arg unidexgrasp_4x4.passes=4
    --method-arg unidexgrasp_16x1.tta=False --method-arg unidexgrasp_16x1.passes=16)
if [ "$WHAT" = multipass ] || [ "$WHAT" = all ]; then
  bench run --dataset mini:test --workers "$WORKERS" --out "$OUT/baselines_multipass" "${MP[@]}"
  bench perf latency --dataset mini:test --repeats 20 --points 1024 "${MP[@]}" | tee "$OUT/baselines_multipass/latency.txt"
fi
