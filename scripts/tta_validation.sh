#!/usr/bin/env bash
# AB-TTA's settings on the 10 validation objects of mini:train (scripts/tta_validation.py):
# refine and time, judge (dexgraspnet protocol), print the table. Usage:
#   bash scripts/tta_validation.sh OUT        (results/tta_val for the committed table)
set -euo pipefail
OUT=${1:?an output folder}
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
BENCH=${BENCH:-bench}
export OMP_NUM_THREADS=1
$PY scripts/tta_validation.py refine "$OUT"
$BENCH run --dataset mini:train --objects @dgtr/model/weights/dgtr_mini/split.json:val --workers 1 \
  --protocol dexgraspnet --out "$OUT/judged" --methods "$($PY scripts/tta_validation.py methods "$OUT")"
$PY scripts/tta_validation.py table "$OUT" | tee "$OUT/table.md"
