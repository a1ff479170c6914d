"""The loss at DSMT's switch to static matching: what the recorded targets change.

Loads a `bench train dgtr` run's checkpoint at the end of DMT, records the matching as
DSMT does (:meth:`dgtr.model.dsmt.DSMT.record_matching`: train-mode statistics, dropout
off), then, for the first SMW steps' batches, computes the loss of the very forward pass
training runs (train mode, the step's dropout seed) once with dynamic matching and once
with the recorded matching; then the same without dropout (train-mode BatchNorm, dropout
and attention dropout off: the statistics the matching was recorded under). The difference
between a row's two columns is what the recorded assignment costs on that forward pass;
the difference between the two dynamic columns is what the step's dropout costs. Run from
the repository root:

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
    buffers = {k: v.clone() for k, v in tr.model.named_buffers()}
    print("SMW loss of the step's batch (the same forward pass in each pair of columns)")
    print(f"{'step':>6}{'dropout: dynamic':>18}{'recorded':>10}{'no dropout: dynamic':>21}{'recorded':>10}")
    for s in range(dmt, dmt + n):
        items = tr.batch_of(s)
        row = []
        for dropout in (True, False):
            torch.manual_seed(cfg.train.seed * 9_000_011 + s)  # the step's dropout, as Trainer.train_step
            tr.model.train()
            if not dropout:
                for m in tr.model.modules():
                    if isinstance(m, (torch.nn.Dropout, torch.nn.MultiheadAttention)):
                        m.eval()
            with torch.no_grad():
                outputs, targets = recipe.forward(tr, items, step=s)
                crit = tr.criteria["smw"]
                row.append(float(crit(outputs, targets)["loss"]))
                given = [tuple(t.to(tr.device) for t in tr.matching[i]) for i in items]
                row.append(float(crit(outputs, targets, indices=given)["loss"]))
            for k, v in tr.model.named_buffers():  # every pass on the checkpoint's statistics
                v.data.copy_(buffers[k])
        print(f"{s:>6}{row[0]:>18.3f}{row[1]:>10.3f}{row[2]:>21.3f}{row[3]:>10.3f}")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:3]))
