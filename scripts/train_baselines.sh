#!/usr/bin/env bash
# Train every baseline of Table 1 with this project's one trainer (dgtr/learning/trainer.py) on
# DGTR's data (mini:train-full, the same 10 validation objects), one after another on one
# CPU thread each, then ship each into baselines/weights/<name>/ (float16 weights, config,
# loss log, split). Usage:
#
#   bash scripts/train_baselines.sh [RUNS] [METHODS...]     (defaults: runs, all five)
#
# Step counts are the recipes' defaults (each recipe's train_defaults), sized so that the
# five fit in about 1.5 h on a 2-core CPU beside a DGTR training; resumable: rerun to continue.
set -euo pipefail
RUNS=${1:-runs}
shift || true
cd "$(dirname "$0")/.."
. .venv/bin/activate
# default: every baseline recipe the registry knows (bench train's names, less dgtr)
METHODS=${*:-$(python -c "from dgtr.learning.registry import trainable_methods as t; print(*(n for n in t() if n != 'dgtr'))")}
for m in $METHODS; do
  bench train "$m" --out "$RUNS/$m"
  bench ship "$m" "$RUNS/$m" --out "baselines/weights/$m"
done
