"""``bench check``: a run against a reference run, metric by metric (:func:`bench.leaderboard.check`)."""
from __future__ import annotations

import argparse
from pathlib import Path

NAME = "check"
HELP = ("compare a run with a reference run, metric by metric, with per-metric tolerances; exit 1 on a "
        "regression")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, metavar="RUN_DIR", help="a finished bench run folder")
    p.add_argument("--reference", type=Path, required=True, metavar="DIR",
                   help="the reference run folder to compare with, e.g. results/reference/ci")
    p.add_argument("--tolerances", type=Path, default=None, metavar="FILE",
                   help="TOML with a [tolerances] table, metric = absolute tolerance; metrics without one are "
                        "not checked (default: results/reference/tolerances.toml)")


def run(args: argparse.Namespace) -> int:
    from bench.leaderboard import check, read_tolerances
    from dgtr.errors import EXIT_DATA

    result = check(args.run, args.reference, read_tolerances(args.tolerances))
    for note in result.notes:
        print(f"note: {note}")
    if result.ok:
        print(f"no regression: {args.run} vs {args.reference} ({result.checked} metric values within tolerance)")
        return 0
    print(f"REGRESSION: {args.run} vs {args.reference}, {len(result.failures)} failure(s):")
    for line in result.failures:
        print(f"  {line}")
    return EXIT_DATA
