"""``bench bootstrap``: error bars for a finished run, from its tables (:func:`bench.bootstrap.bootstrap_run`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from bench.arguments import positive_int, seed_int

NAME = "bootstrap"
HELP = ("add bootstrap-over-objects intervals (95 percent) to a finished run's summary.csv and summary.md, "
        "from its objects.csv and grasps.csv (no simulation)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, metavar="RUN_DIR", help="a finished bench run folder (rewritten in place)")
    p.add_argument("--n", type=positive_int, default=1000, help="bootstrap replicates (default 1000)")
    p.add_argument("--seed", type=seed_int, default=None,
                   help="the resampling seed (default: the run's --seed, as bench run --bootstrap uses)")


def run(args: argparse.Namespace) -> int:
    from bench.bootstrap import BOOTSTRAP_METRICS, bootstrap_run

    rows = bootstrap_run(args.run, n=args.n, seed=args.seed)
    for r in rows:
        print(f"{r['method']:<24} " + "  ".join(f"{m} {r[m]:.2f} [{r[f'{m}_lo']:.2f}, {r[f'{m}_hi']:.2f}]"
                                                for m in BOOTSTRAP_METRICS))
    print(f"wrote {args.run}/summary.csv, summary.md (intervals) and manifest.json (bootstrap)")
    return 0
