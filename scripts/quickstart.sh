#!/usr/bin/env bash
# Set up (idempotent) and run the main job. Until the bundled mini benchmark lands
# ([data] issue), the main job inspects a DexGraspNet-layout dataset: the real sample in
# ../shared when present, else a small fixture generated on the spot.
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
