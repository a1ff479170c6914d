#!/usr/bin/env bash
# Set up (idempotent) and run the main job: score a dataset's own grasps ("gt") with the
# MuJoCo six-direction test, Q1, Pen and diversity. Until the bundled mini benchmark
# lands ([data] issue) the dataset is the real DexGraspNet sample in ../shared when
# present, else a small generated fixture (hands posed 3 cm off primitive shapes: it
# shows the pipeline, and that hovering hands do not hold).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
DATA=${1:-../shared/dexgraspnet_sample}
if [ ! -d "$DATA/dataset" ]; then
  DATA=runs/fixture
  python -m dgtr.data.fixture "$DATA"
fi
bench inspect "$DATA" --grasps
bench run --dataset "dexgraspnet:$DATA" --methods gt --grasps-per-object 8 --out runs/quickstart
