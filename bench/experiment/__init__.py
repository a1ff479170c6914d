"""Named experiments as data: ``bench experiment NAME``.

An experiment is a TOML file of ``bench/experiments/`` (:mod:`bench.experiment.spec`
reads and checks it): the trainings it needs (a method, a config, ``--set`` overrides),
the benchmark runs it makes (dataset, objects, rows: a method with its options and
its checkpoint, shipped or trained here), the columns of its table and what the paper
says about their order. :mod:`bench.experiment.runner` trains (through the one trainer,
cached by the config's hash), runs (``bench run``'s harness, resumable) and writes the
table (:mod:`bench.experiment.table`).
"""
from __future__ import annotations

__all__ = ["EXPERIMENTS_DIR", "PROJECT_ROOT"]

from pathlib import Path

#: the packaged experiment files, ``<name>.toml``
EXPERIMENTS_DIR = Path(__file__).resolve().parents[1] / "experiments"
#: relative paths of an experiment file (configs, checkpoints, ``@`` object lists) are read from here
PROJECT_ROOT = Path(__file__).resolve().parents[2]
