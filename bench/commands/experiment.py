"""``bench experiment``: run a named experiment (bench/experiments/<name>.toml) into its table."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.arguments import output_path, positive_int

NAME = "experiment"
HELP = ("run a named experiment (trainings cached by config hash, bench runs, resumable) into "
        "results/experiments/NAME/table.{csv,md}; `bench experiment list` lists them")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", metavar="NAME|list",
                   help="a packaged experiment (sota, multipass, dsmt, lambda-pen, queries, abtta, data-scale: "
                        "`bench experiment list` shows each with its description), an experiment .toml file, "
                        "or list")
    p.add_argument("--dataset", default=None,
                   help="replaces the experiment's dataset (default mini:test) in every run that does not name "
                        "its own; validation runs keep theirs")
    p.add_argument("--quick", action="store_true",
                   help="the quick form: a few training steps of a tiny model, one object per run, two grasps "
                        "per row, short test-time optimisation (seconds; bench/experiment/quick.toml and the "
                        "experiment's [quick]); the numbers mean nothing")
    p.add_argument("--out", type=output_path, default=None,
                   help="the table's folder: table.csv, table.md, runs/<run>/ (default results/experiments/NAME, "
                        "or results/experiments/NAME-quick with --quick). With the default, a run with a "
                        "full-form folder (sota: results/reference/mini_test) writes there")
    p.add_argument("--cache", type=output_path, default=Path("runs/cache"),
                   help="where trainings go, one folder per config hash, <method>-<hash>/ (default runs/cache); "
                        "a finished one is reused, an unfinished one resumed")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="simulation processes of each bench run (default: all cores)")
    p.add_argument("--force", action="store_true",
                   help="start over a run folder that holds another run (bench run --force): a run's identity "
                        "includes the commit, so a finished run is reused only by the same code")


def run(args: argparse.Namespace) -> int:
    from bench.experiment.spec import experiment_names, load_experiment

    if args.name == "list":
        for name in experiment_names():
            exp = load_experiment(name)
            print(f"{name:12s} {exp.description}" + (f" (paper: {exp.paper})" if exp.paper else ""))
        return 0
    from bench.experiment.runner import run_experiment

    exp = load_experiment(args.name).resolved(quick=args.quick, dataset=args.dataset)
    default_out = args.out is None
    out = args.out or Path("results/experiments") / (exp.name + ("-quick" if args.quick else ""))
    args._resume_hint = f"trainings are kept in {args.cache}, finished runs in {out}/runs; rerun the same command"
    table = run_experiment(exp, out=out, cache=args.cache, workers=args.workers,
                           use_folders=default_out and not args.quick and args.dataset is None, progress=sys.stderr.isatty(),
                           log=lambda line: print(line, file=sys.stderr, flush=True), quick=args.quick,
                           command=_command(args), force=args.force)
    print(table.read_text())
    print(f"wrote {table}, {table.with_suffix('.csv')}")
    return 0


def _command(args: argparse.Namespace) -> str:
    """The command line that makes this table (from the parsed arguments, not sys.argv)."""
    parts = ["bench", "experiment", str(args.name)]
    if args.dataset:
        parts += ["--dataset", args.dataset]
    if args.quick:
        parts.append("--quick")
    if args.out is not None:
        parts += ["--out", str(args.out)]
    if str(args.cache) != "runs/cache":
        parts += ["--cache", str(args.cache)]
    if args.workers:
        parts += ["--workers", str(args.workers)]
    if args.force:
        parts.append("--force")
    return " ".join(parts)
