"""``bench fixture``: a tiny DexGraspNet-layout demo dataset."""
from __future__ import annotations

import argparse
from pathlib import Path

from bench.arguments import positive_int, seed_int

NAME = "fixture"
HELP = "write a tiny DexGraspNet-layout demo dataset (3 primitives; not a benchmark)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, help="folder to write (DexGraspNet layout)")
    p.add_argument("--grasps-per-object", type=positive_int, default=16)
    p.add_argument("--seed", type=seed_int, default=0)


def run(args: argparse.Namespace) -> int:
    from dgtr.data.fixture import make_fixture

    make_fixture(args.out, grasps_per_object=args.grasps_per_object, seed=args.seed)
    print(f"wrote fixture dataset to {args.out}")
    return 0
