#!/usr/bin/env bash
# Tiny `bench train` runs of every trainable method on the generated fixture (the tests'
# tiny configs, 7 DGTR steps, 4 steps each baseline), printing a hash of each run's final
# weights: a before/after check that a change to the trainer leaves training unchanged.
# Run it on both trees (e.g. `git worktree add /tmp/base REV`, then this script with
# PYTHONPATH=/tmp/base) on the same machine and compare. Usage:
#
#   bash scripts/tiny_training_hashes.sh [OUT]      (default: a temporary folder)
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
OUT=${1:-$(mktemp -d)}
python -c "from dgtr.data.fixture import make_fixture; make_fixture('$OUT/fx', grasps_per_object=6)" >/dev/null
FX=$OUT/fx
DGTR="--set model.n_points=128 --set model.sa_centroids=[32,16,8] --set model.sa_k=[8,4,4] --set model.d_model=32
 --set model.ffn=32 --set model.n_heads=2 --set model.n_layers=2 --set model.n_queries=4 --set model.head_hidden=32
 --set train.n_points=128 --set train.dmt_steps=3 --set train.smw_steps=2 --set train.smpt_steps=2"
COMMON="--set train.dataset=\"dexgraspnet:$FX\" --set train.val_objects=1 --set train.batch_size=2
 --set train.checkpoint_every=2 --set train.eval_every=2"
# shellcheck disable=SC2086
bench train dgtr $DGTR $COMMON --out "$OUT/dgtr" >/dev/null 2>&1
for m in contactnet ddg grasptta unidexgrasp scenediffuser; do
  extra="--set model.encoder=\"tiny\" --set model.width=32 --set train.grasps_per_object=2 --set train.hand_points=64
 --set train.steps=4"
  case $m in
    unidexgrasp) extra="$extra --set model.hidden=32 --set model.grid_size=256 --set model.flow_transforms=2 --set loss.negatives=64";;
    scenediffuser) extra="$extra --set model.layers=1 --set model.heads=2 --set model.timesteps=20";;
    contactnet) extra="$extra --set model.hidden=32 --set model.hand_width=16";;
    *) extra="$extra --set model.hidden=32";;
  esac
  # shellcheck disable=SC2086
  bench train "$m" $extra $COMMON --out "$OUT/$m" >/dev/null 2>&1
done
python - "$OUT" <<'PY'
import hashlib, sys
import torch
for m in ("dgtr", "contactnet", "ddg", "grasptta", "unidexgrasp", "scenediffuser"):
    sd = torch.load(f"{sys.argv[1]}/{m}/model/weights.pt", weights_only=True)
    h = hashlib.sha256()
    for k in sorted(sd):
        h.update(k.encode())
        h.update(sd[k].float().numpy().tobytes())
    print(m, h.hexdigest()[:16])
PY
