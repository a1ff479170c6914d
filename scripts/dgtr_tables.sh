#!/usr/bin/env bash
# The DGTR tables of results/: AB-TTA's settings chosen on the training run's validation
# objects, then the test table (the paper's Table 2/5 shape: DMT, +SMW, +SMPT, +AB-TTA,
# DGTR*) next to the ground truth. Usage:
#
#   bash scripts/dgtr_tables.sh RUN OUT [val|select|test-stages|test-final|test|all]   (WORKERS=2)
#
# RUN: a `bench train dgtr` folder (runs/dgtr_mini: see dgtr/model/weights/dgtr_mini/TRAINING.md);
# OUT: where the run folders go (results/ for the committed tables). `select` scores the
# three stage ends on the validation objects (which one `bench ship --step` ships); the
# test table scores the three stage ends raw (DMT's and SMW's last checkpoint, RUN's final
# weights) and the shipped weights (dgtr/model/weights/dgtr_mini, as stored: raw, + AB-TTA,
# DGTR*). The validation sweep
# scores $VAL_CHECKPOINT (default RUN/model, the run's final weights; the committed
# results/dgtr_mini_val* used VAL_CHECKPOINT=RUN/checkpoints/step-0000720, the DMT
# checkpoint, scored while SMW and SMPT trained). The tta* rows give every step count
# explicitly, so they do not depend on TTAConfig's default.
set -euo pipefail
RUN=${1:?a bench train dgtr folder}
OUT=${2:?an output folder}
WHAT=${3:-all}
cd "$(dirname "$0")/.."
. .venv/bin/activate
CFG="$RUN/config.toml"
step() { python - "$CFG" "$1" <<'EOF'
import sys
from dgtr.model.config import TrainConfig
t = TrainConfig.from_toml(sys.argv[1]).train
print(f"{ {'dmt': t.dmt_steps, 'smw': t.dmt_steps + t.smw_steps}[sys.argv[2]]:07d}")
EOF
}
DMT="$RUN/checkpoints/step-$(step dmt)"
SMW="$RUN/checkpoints/step-$(step smw)"
FINAL=dgtr/model/weights/dgtr_mini

if [ "$WHAT" = val ] || [ "$WHAT" = all ]; then
  # AB-TTA's iterations and tau, on the 10 validation objects of mini:train (never the test split)
  M="${VAL_CHECKPOINT:-$RUN/model}"
  bench run --dataset mini:train --objects "@$RUN/split.json:val" --workers 2 --out "$OUT/dgtr_mini_val" \
    --methods raw=dgtr,tta50=dgtr,tta100=dgtr,tta200=dgtr,tta100_tau2cm=dgtr,tta100_vanilla=dgtr \
    --method-arg raw.checkpoint="$M" --method-arg raw.tta=False \
    --method-arg tta50.checkpoint="$M" --method-arg tta50.tta_steps=50 \
    --method-arg tta100.checkpoint="$M" --method-arg tta100.tta_steps=100 \
    --method-arg tta200.checkpoint="$M" --method-arg tta200.tta_steps=200 \
    --method-arg tta100_tau2cm.checkpoint="$M" --method-arg tta100_tau2cm.tta_steps=100 --method-arg tta100_tau2cm.tta_tau=0.02 \
    --method-arg tta100_vanilla.checkpoint="$M" --method-arg tta100_vanilla.tta_steps=100 --method-arg tta100_vanilla.tta_distance=vanilla
  # the two best changes together
  bench run --dataset mini:train --objects "@$RUN/split.json:val" --workers 2 --out "$OUT/dgtr_mini_val_extra" \
    --methods tta200_tau2cm=dgtr --method-arg tta200_tau2cm.checkpoint="$M" \
    --method-arg tta200_tau2cm.tta_steps=200 --method-arg tta200_tau2cm.tta_tau=0.02
fi

if [ "$WHAT" = select ]; then
  # which of RUN's stage ends ships (bench ship --step): each stage's last weights, raw and
  # + AB-TTA, on the validation objects (never the test split). The rule, fixed before the
  # run: the highest + AB-TTA success_any, then eta_np.
  V="@$RUN/split.json:val"
  bench run --dataset "$(python -c "from dgtr.model.config import TrainConfig; print(TrainConfig.from_toml('$CFG').train.dataset)")" \
    --objects "$V" --workers "${WORKERS:-2}" --out "$OUT/dgtr_mini_select" --bootstrap 1000 \
    --methods dmt=dgtr,dmt_smw=dgtr,dmt_smw_smpt=dgtr,dmt_raw=dgtr,dmt_smw_raw=dgtr,dmt_smw_smpt_raw=dgtr \
    --method-arg dmt.checkpoint="$DMT" --method-arg dmt_smw.checkpoint="$SMW" --method-arg dmt_smw_smpt.checkpoint="$RUN/model" \
    --method-arg dmt_raw.checkpoint="$DMT" --method-arg dmt_smw_raw.checkpoint="$SMW" --method-arg dmt_smw_smpt_raw.checkpoint="$RUN/model" \
    --method-arg dmt_raw.tta=False --method-arg dmt_smw_raw.tta=False --method-arg dmt_smw_smpt_raw.tta=False
fi

if [ "$WHAT" = test-stages ] || [ "$WHAT" = test ] || [ "$WHAT" = all ]; then
  # the reference row and the three stage ends of RUN (raw network)
  bench run --dataset mini:test --workers "${WORKERS:-2}" --out "$OUT/dgtr_mini_test_stages" --bootstrap 1000 \
    --methods gt,dmt=dgtr,dmt_smw=dgtr,dmt_smw_smpt=dgtr \
    --method-arg dmt.checkpoint="$DMT" --method-arg dmt.tta=False \
    --method-arg dmt_smw.checkpoint="$SMW" --method-arg dmt_smw.tta=False \
    --method-arg dmt_smw_smpt.checkpoint="$RUN/model" --method-arg dmt_smw_smpt.tta=False
fi

if [ "$WHAT" = test-final ] || [ "$WHAT" = test ] || [ "$WHAT" = all ]; then
  # the shipped weights: raw, + AB-TTA (the default dgtr row), DGTR* (top 4 of 16 after AB-TTA)
  bench run --dataset mini:test --workers "${WORKERS:-2}" --out "$OUT/dgtr_mini_test" --bootstrap 1000 \
    --methods raw=dgtr,dgtr,dgtr_star=dgtr \
    --method-arg raw.checkpoint="$FINAL" --method-arg raw.tta=False \
    --method-arg dgtr.checkpoint="$FINAL" \
    --method-arg dgtr_star.checkpoint="$FINAL" --method-arg dgtr_star.top_k=4
fi
