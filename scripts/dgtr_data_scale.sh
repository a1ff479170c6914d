#!/usr/bin/env bash
# The [data-scale] training-set-size curve: DGTR retrained with the shipped configuration
# (dgtr/model/configs/mini_cpu.toml, unchanged but for the dataset) on the bigger split
# mini:train-full, on all of its training objects and on 150 of them (the same 10
# validation objects both times), then each scored on mini:test next to the shipped
# model (mini:train: 50 training objects). Usage:
#
#   bash scripts/dgtr_data_scale.sh [train|select|test|all] RUNS OUT      (defaults: all runs results)
#
# train: both trainings side by side, one thread each (about 1.6 h each on this 2-core CPU
# when alone; the full one took 2.3 h beside the baselines' trainings; resumable: rerun to
# continue); test: for each run that finished, the raw network, + AB-TTA (the default dgtr
# row) and DGTR* (top 4) on mini:test, into OUT/dgtr_scale_<n>/ (CHECKPOINT=PATH scores
# that checkpoint instead of RUNS/<run>/model, e.g. the shipped float16 copy); select: the
# shipped mini:train model and the full run side by side on the full run's validation
# objects that neither trained on, into OUT/dgtr_scale_select/ (what chooses which ships).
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

if [ "$WHAT" = select ] || [ "$WHAT" = all ]; then
  # which checkpoint ships: both scored (+ AB-TTA, the default dgtr row) on the full run's
  # validation objects that neither run trained on (those of mini:train-full outside
  # mini:train), never on the test split
  python - "$RUNS/dgtr_full/split.json" "$OUT/dgtr_scale_select_objects.txt" <<'PY'
import json, sys
from dgtr.data.specs import open_dataset
seen = set(open_dataset("mini:train").codes)
val = [c for c in json.load(open(sys.argv[1]))["val"] if c not in seen]
open(sys.argv[2], "w").write("\n".join(val) + "\n")
PY
  M=${CHECKPOINT:-$RUNS/dgtr_full/model}
  bench run --dataset mini:train-full --objects "@$OUT/dgtr_scale_select_objects.txt" --workers "${WORKERS:-2}" \
    --out "$OUT/dgtr_scale_select" --methods mini50=dgtr,full294=dgtr \
    --method-arg mini50.checkpoint=dgtr/model/weights/dgtr_mini --method-arg full294.checkpoint="$M"
fi

if [ "$WHAT" = test ] || [ "$WHAT" = all ]; then
  for run in dgtr_full150 dgtr_full; do
    [ -f "$RUNS/$run/model/weights.pt" ] || { echo "no $RUNS/$run/model: skipped"; continue; }
    M=${CHECKPOINT:-$RUNS/$run/model}  # CHECKPOINT: e.g. the shipped float16 copy of the run
    bench run --dataset mini:test --workers "${WORKERS:-2}" --out "$OUT/dgtr_scale_${run#dgtr_}" \
      --methods raw=dgtr,dgtr,dgtr_star=dgtr --method-arg raw.checkpoint="$M" --method-arg raw.tta=False \
      --method-arg dgtr.checkpoint="$M" --method-arg dgtr_star.checkpoint="$M" --method-arg dgtr_star.top_k=4
  done
fi
