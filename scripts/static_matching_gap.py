"""The static matching's loss gap on the shipped DGTR weights.

The SMW loss of the training steps 720-725 of the shipped run (mini:train, its batches of
32 and 18 items) with dynamic matching, and with the matching recorded before SMW in eval
mode (what DSMT does) or under BatchNorm's batch statistics with dropout off; once with
the steps' dropout (as training runs) and once without. Run from the repository root:

    python scripts/static_matching_gap.py
"""
from __future__ import annotations

import torch
from torch.nn.modules.batchnorm import _BatchNorm

from dgtr.learning.checkpoint import load_checkpoint
from dgtr.learning.registry import get_recipe
from dgtr.learning.trainer import Trainer
from dgtr.model.config import TrainConfig


def batch_statistics_mode(model: torch.nn.Module) -> list[dict]:
    """Eval mode but BatchNorm on batch statistics; returns BatchNorm's buffers to restore."""
    model.eval()
    norms = [m for m in model.modules() if isinstance(m, _BatchNorm)]
    for m in norms:
        m.train()
    return [{k: v.clone() for k, v in m.state_dict().items()} for m in norms]


def main() -> None:
    torch.set_num_threads(2)
    cfg = TrainConfig.from_toml("dgtr/model/configs/mini_cpu.toml")
    recipe = get_recipe("dgtr")
    tr = Trainer(recipe, cfg, "/tmp/static_matching_gap", progress=False, log=lambda _: None)
    _, state = load_checkpoint("dgtr/model/weights/dgtr_mini", method="dgtr")
    tr.model.load_state_dict({k: v.float() for k, v in state.items()})
    recipe.record_matching(tr)  # eval mode
    recorded = {"eval": dict(tr.matching)}
    kept = batch_statistics_mode(tr.model)
    norms = [m for m in tr.model.modules() if isinstance(m, _BatchNorm)]
    crit, bs = tr.criteria["dmt"], cfg.train.batch_size
    recorded["batch"] = {}
    with torch.no_grad():
        for k in range(0, len(tr.train_items), bs):
            items = tr.train_items[k:k + bs]
            outputs, targets = recipe.forward(tr, items, step=None)
            final = {key: v for key, v in outputs.items() if key != "aux_outputs"}
            recorded["batch"].update({i: (p.cpu(), q.cpu()) for i, (p, q) in zip(items, crit.matcher(final, targets))})
    for m, st in zip(norms, kept):
        m.load_state_dict(st)
    for dropout in (True, False):
        loss = {"dynamic": [], "eval": [], "batch": []}
        for s in range(720, 726):
            items = tr.batch_of(s)
            for name in loss:
                torch.manual_seed(cfg.train.seed * 9_000_011 + s)
                if dropout:
                    tr.model.train()
                else:
                    kept = batch_statistics_mode(tr.model)
                with torch.no_grad():
                    outputs, targets = recipe.forward(tr, items, step=s)
                    idx = None if name == "dynamic" else [recorded[name][i] for i in items]
                    loss[name].append(float(tr.criteria["smw"](outputs, targets, indices=idx)["loss"]))
                if not dropout:
                    for m, st in zip(norms, kept):
                        m.load_state_dict(st)
        print(f"steps with dropout {dropout}: mean SMW loss " +
              ", ".join(f"{k} {sum(v) / len(v):.2f}" for k, v in loss.items()))


if __name__ == "__main__":
    main()
