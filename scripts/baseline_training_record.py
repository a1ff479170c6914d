"""Write baselines/weights/README.md: how each shipped baseline checkpoint was trained.

    python scripts/baseline_training_record.py RUNS [--out baselines/weights/README.md]

Reads RUNS/<name>/ (a `bench train <name>` folder: model/config.json's meta, losses.csv)
and the shipped baselines/weights/<name>/ for every baseline found, and writes one table
row each: steps, wall time, the first and last logged training and validation loss, the
parameter count and the shipped weights' size.
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import torch



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--out", type=Path, default=Path("baselines/weights/README.md"))
    args = ap.parse_args()
    from dgtr.learning.registry import trainable_methods

    rows = []
    for name in (n for n in trainable_methods() if n != "dgtr"):  # every baseline recipe bench train knows
        run, shipped = args.runs / name, args.out.parent / name
        if not (run / "model" / "config.json").is_file() or not (shipped / "weights.pt").is_file():
            continue
        meta = json.loads((run / "model" / "config.json").read_text())["meta"]
        log = list(csv.DictReader((run / "losses.csv").open()))
        state = torch.load(shipped / "weights.pt", weights_only=True)
        n = sum(v.numel() for v in state.values() if v.is_floating_point())
        f = lambda r, k: f"{float(r[k]):.4g}" if r.get(k) else ""  # noqa: E731
        rows.append(f"| {name} | {meta['trained_steps']} | {meta['wall_seconds'] / 60:.1f} | {f(log[0], 'loss')} -> "
                    f"{f(log[-1], 'loss')} | {f(log[0], 'val_loss')} -> {f(log[-1], 'val_loss')} | {n / 1e6:.2f} M | "
                    f"{(shipped / 'weights.pt').stat().st_size / 2**20:.1f} MB |")
    text = f"""# Shipped baseline checkpoints

Each folder was written by `bash scripts/train_baselines.sh` (for each method: `bench train
NAME --out runs/NAME`, then `bench ship NAME runs/NAME --out baselines/weights/NAME`), on
the 2-core CPU of the build machine, one thread per training, beside a DGTR training on
the other core. Data: `mini:train-full` (the dataset of `[train]` in each `config.toml`),
the same 10 validation objects as DGTR (`split.json`); the encoder is DGTR's PointNet++ at
the shipped DGTR checkpoint's CPU size. Weights are stored as float16 and load into the
float32 models (`config.json`'s meta: the largest rounding error, the run's wall time).
Every loss term, train and validation, every 100 steps: `losses.csv`.

Step counts and loss weights are the recipes' defaults, set before training and not tuned
(no sweep was run, on validation or otherwise); the validation loss is logged so that a
longer or different run can be judged on it.

| method | steps | wall (min) | train loss (first -> last log) | validation loss | parameters | weights |
|---|---|---|---|---|---|---|
""" + "\n".join(rows) + "\n\n(made by `python scripts/baseline_training_record.py RUNS`)\n"
    args.out.write_text(text)
    print(f"wrote {args.out} ({len(rows)} methods)")


if __name__ == "__main__":
    main()
