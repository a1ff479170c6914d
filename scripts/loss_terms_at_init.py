"""Each DGTR loss term at the start of training, beside its weight.

A fresh network of issue 23's first-retrain recipe (results/dgtr_retrain_23/config.toml:
what dgtr/model/configs/mini_full_cpu.toml said until its second retrain), the
first 32-item batch of mini:train, train mode, the SMPT criterion; the final decoder
layer's unweighted terms. Run from the repository root:

    python scripts/loss_terms_at_init.py
"""
from __future__ import annotations

import torch

from dgtr.learning.registry import get_recipe
from dgtr.learning.trainer import Trainer
from dgtr.model.config import TrainConfig

CONFIG = "results/dgtr_retrain_23/config.toml"


def main() -> None:
    cfg = TrainConfig.from_toml(CONFIG).override(["train.dataset=mini:train"])
    recipe = get_recipe("dgtr")
    tr = Trainer(recipe, cfg, "/tmp/loss_terms_at_init", progress=False, log=lambda _: None)
    tr.model.train()
    torch.manual_seed(0)
    with torch.no_grad():
        outputs, targets = recipe.forward(tr, tr.batch_of(0), step=0)
        terms = tr.criteria["smpt"](outputs, targets)
    weights = cfg.loss.for_stage("smpt")
    print(f"{'term':<20}{'value':>10}{'weight':>8}{'weighted':>10}")
    for name, w in weights.items():
        weighted = float(terms[f"loss_{name}"])  # the criterion returns weighted terms
        print(f"{name:<20}{weighted / w:>10.4f}{w:>8g}{weighted:>10.4f}")


if __name__ == "__main__":
    main()
