"""The loss at DSMT's switch to static matching: what the recorded targets change.

Loads a `bench train dgtr` run's checkpoint at the end of DMT, records the matching as
DSMT does (:meth:`dgtr.model.dsmt.DSMT.record_matching`: train-mode statistics, dropout
off), then, for the first SMW steps' batches, computes the loss of the very forward pass
training runs (train mode, the step's dropout seed) once with dynamic matching and once
with the recorded matching. Equal columns: the switch changes nothing but the targets'
assignment; the losses.csv row after the switch can then differ from the one before only
by the new batches and that assignment. Run from the repository root:

    python scripts/stage_switch.py RUN [STEPS]      (RUN: the run folder; STEPS default 6)
"""
from __future__ import annotations

import sys
from pathlib import Path

import torch

from dgtr.learning.registry import get_recipe
from dgtr.learning.trainer import Trainer
from dgtr.model.config import TrainConfig


def main(run: str, n: int = 6) -> None:
    torch.set_num_threads(2)
    run = Path(run)
    cfg = TrainConfig.from_toml(run / "config.toml")
    recipe = get_recipe("dgtr")
    tr = Trainer(recipe, cfg, run, progress=False, log=lambda _: None)
    dmt = cfg.train.dmt_steps
    tr.load(run / "checkpoints" / f"step-{dmt:07d}")
    recipe.record_matching(tr)
    print(f"{'step':>6}{'dynamic':>10}{'recorded':>10}  (SMW loss of the step's batch, the same forward pass)")
    for s in range(dmt, dmt + n):
        items = tr.batch_of(s)
        torch.manual_seed(cfg.train.seed * 9_000_011 + s)  # the step's dropout, as Trainer.train_step
        tr.model.train()
        with torch.no_grad():
            outputs, targets = recipe.forward(tr, items, step=s)
            crit = tr.criteria["smw"]
            dynamic = float(crit(outputs, targets)["loss"])
            given = [tuple(t.to(tr.device) for t in tr.matching[i]) for i in items]
            recorded = float(crit(outputs, targets, indices=given)["loss"])
        print(f"{s:>6}{dynamic:>10.3f}{recorded:>10.3f}")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:3]))
