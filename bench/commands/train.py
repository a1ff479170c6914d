"""``bench train``: train DGTR (dgtr/model/train.py) or a baseline (baselines/training.py)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "train"
HELP = "train a learned method (dgtr: the three DSMT stages; a baseline: baselines/training.py; resumable)"

#: bench train's baselines -> their Recipe ("module:Class")
BASELINE_RECIPES = {"contactnet": "baselines.contactnet:ContactNetRecipe", "ddg": "baselines.ddg:DDGRecipe",
                    "grasptta": "baselines.grasptta:GraspTTARecipe",
                    "unidexgrasp": "baselines.unidexgrasp:UniDexGraspRecipe",
                    "scenediffuser": "baselines.scenediffuser:SceneDiffuserRecipe"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("method", choices=["dgtr", *BASELINE_RECIPES],
                   help="what to train: dgtr (the three DSMT stages, dgtr/model/train.py), or a baseline (one "
                        "trainer for all, baselines/training.py): contactnet (shared by grasptta and unidexgrasp), "
                        "ddg, grasptta, unidexgrasp, scenediffuser")
    p.add_argument("--config", type=Path, default=None,
                   help="a TOML file with [model], [train], [loss] sections (default: the built-in defaults, "
                        "the paper's configuration); dumped to OUT/config.toml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value (repeatable), e.g. --set train.batch_size=8")
    p.add_argument("--out", type=Path, required=True,
                   help="run folder: config.toml, losses.csv, checkpoints/, model/ (the final weights). Rerunning "
                        "the same command resumes from the last checkpoint")


def run(args: argparse.Namespace) -> int:
    if args.method != "dgtr":
        return _run_train_baseline(args)
    from dgtr.model.config import TrainConfig
    from dgtr.model.train import Trainer

    cfg = TrainConfig.from_toml(args.config) if args.config else TrainConfig.default()
    cfg = cfg.override(args.overrides)
    args._resume_hint = f"checkpoints are kept in {args.out}; rerun the same command to resume"
    trainer = Trainer(cfg, args.out, progress=sys.stderr.isatty(),
                      log=lambda line: print(line, file=sys.stderr, flush=True))
    model = trainer.run()
    if trainer.rank == 0:
        print(f"wrote {model} (config {args.out / 'config.toml'}, losses {args.out / 'losses.csv'})")
    if trainer.world > 1:
        import torch.distributed

        torch.distributed.destroy_process_group()
    return 0


def baseline_recipe(name: str):
    import importlib

    module, _, cls = BASELINE_RECIPES[name].partition(":")
    return getattr(importlib.import_module(module), cls)()


def _run_train_baseline(args: argparse.Namespace) -> int:
    from baselines.training import BaselineTrainer, MethodConfig

    recipe = baseline_recipe(args.method)
    cfg = MethodConfig.from_toml(recipe, args.config) if args.config else recipe.default_config()
    cfg = cfg.override(recipe, args.overrides)
    args._resume_hint = f"checkpoints are kept in {args.out}; rerun the same command to resume"
    trainer = BaselineTrainer(recipe, cfg, args.out, progress=sys.stderr.isatty(),
                              log=lambda line: print(line, file=sys.stderr, flush=True))
    model = trainer.run()
    print(f"wrote {model} (config {args.out / 'config.toml'}, losses {args.out / 'losses.csv'}; "
          f"{trainer.seconds:.0f} s of training)")
    return 0
