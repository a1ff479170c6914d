"""Clamp the bundled benchmark's stored grasps into the hand's joint limits, in place.

    python scripts/clamp_bundled_grasps.py            # rewrite dgtr/data/mini and dgtr/data/mini_full
    python scripts/clamp_bundled_grasps.py --dry-run  # only count what would change

Issue 23: 4,106 of the 17,313 grasps of ``mini:train-full`` and ``mini:test`` had a joint
outside the MJCF limits (THJ1 up to 0.33 rad), which the hand cannot take; synthesis
now emits its hands clamped (:func:`dgtr.synthesis.optimizer.synthesize`), and this
brings the grasps built before that into line. Each of the 22 joint values of each
``qpos`` goes through :func:`dgtr.hand.joints.clamp_joints` in float64 (an in-range
value is left bit for bit, an outside one becomes the limit exactly); nothing else
changes: every object and grasp, their order, the wrist values, ``scale``, ``energy``,
``held``, ``penetration_m`` and ``round`` (those three are the synthesis-time verdict on
the unclamped pose), the pickle's format. Each ``manifest.json`` gains a
``joints_clamped`` entry (the command and the count). Idempotent: a second run changes
no byte. Re-judging the clamped grasps: results/README.md.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

from dgtr.data.mini import FULL_ROOT, MINI_ROOT
from dgtr.data.safe_pickle import load_npy
from dgtr.hand.joints import JOINT_NAMES, clamp_joints

COMMAND = "python scripts/clamp_bundled_grasps.py"


def clamp_records(records: list[dict]) -> int:
    """Clamp every record's 22 joint values in place; returns how many records changed."""
    q = torch.tensor([[r["qpos"][n] for n in JOINT_NAMES] for r in records], dtype=torch.float64)  # (N, 22)
    clamped = clamp_joints(q)
    changed = (clamped != q).any(dim=1)  # (N,)
    for r, row, moved in zip(records, clamped.tolist(), changed.tolist()):
        if moved:
            r["qpos"].update(zip(JOINT_NAMES, row))  # dict order (and so the pickle's) kept
    return int(changed.sum())


def _save_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def clamp_root(root: Path, *, dry_run: bool) -> tuple[int, int, int]:
    """Clamp ``root/dataset/*.npy``; returns ``(files, grasps, grasps changed)``."""
    files = sorted((root / "dataset").glob("*.npy"))
    n = changed = 0
    for path in files:
        arr = load_npy(path)
        records = list(arr)
        k = clamp_records(records)
        n, changed = n + len(records), changed + k
        if k and not dry_run:
            out = np.empty(len(records), dtype=object)
            out[:] = records
            buf = io.BytesIO()
            np.save(buf, out, allow_pickle=True)
            _save_atomic(path, buf.getvalue())
    manifest = root / "manifest.json"
    if not dry_run and manifest.is_file():
        doc = json.loads(manifest.read_text())
        if "joints_clamped" not in doc:  # a rerun (0 changed) keeps the first run's count
            doc["joints_clamped"] = dict(
                command=COMMAND, grasps_clamped=changed, grasps=n,
                note="every qpos joint clamped into the MJCF limits after the build (issue 23); energy, held, "
                     "penetration_m are the synthesis-time values of the unclamped pose")
            _save_atomic(manifest, json.dumps(doc, indent=1).encode())
    return len(files), n, changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dry-run", action="store_true", help="count, write nothing")
    args = ap.parse_args(argv)
    for root in (MINI_ROOT, FULL_ROOT):
        files, n, changed = clamp_root(root, dry_run=args.dry_run)
        verb = "would clamp" if args.dry_run else "clamped"
        print(f"{root.name}: {verb} {changed} of {n} grasps ({files} files)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
