#!/usr/bin/env bash
# How many of a dataset's own grasps change outcome when their joints are clamped into
# the hand's limits first (the dexgraspnet protocol judges the pose as given, with
# unlimited joints, joint_limits = "none"): `gt` on the split, then the same grasps
# clamped (dgtr.hand.joints.clamp_joints) and scored as file: predictions (all of them:
# n_grasps=None, as gt has no cap), compared grasp by grasp. The bundled mini benchmark
# is clamped since issue 23 (scripts/clamp_bundled_grasps.py), so on it this finds
# nothing to clamp. Usage:
#
#   bash scripts/rejudge_clamped.sh [DATASET] [OUT]     (defaults: mini:test, a temporary folder)
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
DATASET=${1:-mini:test}
OUT=${2:-$(mktemp -d)}
bench run --dataset "$DATASET" --methods gt --workers 2 --timing-objects 0 --out "$OUT/stored" >/dev/null
python - "$OUT" <<'PY'
import sys
from pathlib import Path
import numpy as np
import torch
from dgtr.hand.joints import clamp_joints
out = Path(sys.argv[1]); (out / "clamped").mkdir(exist_ok=True)
n = changed = 0
for f in sorted((out / "stored" / "predictions" / "gt").glob("*.npz")):
    z = dict(np.load(f))
    q = torch.as_tensor(z["joints"])
    z["joints"] = clamp_joints(q).numpy()
    changed += int((torch.as_tensor(z["joints"]) != q).any(1).sum()); n += len(q)
    np.savez(out / "clamped" / f.name, **z)
print(f"grasps with a joint outside the limits: {changed} of {n}")
PY
bench run --dataset "$DATASET" --methods "file:$OUT/clamped" --method-arg file-clamped.n_grasps=None --workers 2 --timing-objects 0 --out "$OUT/clamped_run" >/dev/null
python - "$OUT" <<'PY'
import sys
import pandas as pd
a = pd.read_csv(f"{sys.argv[1]}/stored/grasps.csv"); b = pd.read_csv(f"{sys.argv[1]}/clamped_run/grasps.csv")
m = a.merge(b, on=["object", "scale", "grasp_index"], suffixes=("_stored", "_clamped"))
for c in ("success_all", "success_any"):
    s, k = m[c + "_stored"], m[c + "_clamped"]
    print(f"{c}: stored {100 * s.mean():.2f} %, clamped {100 * k.mean():.2f} %; held only stored {int(((s == 1) & (k == 0)).sum())}, "
          f"only clamped {int(((s == 0) & (k == 1)).sum())}")
print("Pen differs:", int(((m.pen_cm_stored - m.pen_cm_clamped).abs() > 1e-9).sum()),
      "Q1 differs:", int(((m.q1_stored - m.q1_clamped).abs() > 1e-9).sum()), "of", len(m))
PY
