"""``bench``: the command-line entry point of dgtr-bench.

Subcommands register in :data:`COMMANDS` (name -> (help, add_arguments, run)).
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]


def _add_inspect(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", type=Path, help="a DexGraspNet-layout folder (root/dataset/*.npy, root/meshdata/)")
    p.add_argument("--grasps", action="store_true",
                   help="also measure, per object, the median over its grasps of the maximum penetration "
                        "of object surface points into the hand (mm) and of the number of hand links "
                        "within 2 mm of the object")
    p.add_argument("--csv", action="store_true",
                   help="print the per-object table as CSV: object,n_grasps,pen_mm_median,contact_links_median")
    p.add_argument("--points", type=int, default=4096, help="object surface points for --grasps (default 4096)")


def _run_inspect(args: argparse.Namespace) -> int:
    from dgtr.data.inspect import inspect_dataset

    progress = None
    if not args.csv and sys.stderr.isatty():
        from tqdm import tqdm

        progress = lambda xs: tqdm(xs, desc="objects", unit="obj", file=sys.stderr)  # noqa: E731
    reports = inspect_dataset(args.path, grasps=args.grasps or args.csv, n_points=args.points, progress=progress)
    if args.csv:
        w = csv.writer(sys.stdout, lineterminator="\n")
        w.writerow(["object", "n_grasps", "pen_mm_median", "contact_links_median"])
        for r in reports:
            w.writerow([r.code, r.n_grasps, _fmt(r.pen_mm_median, 3), _fmt(r.contact_links_median, 1)])
        return 0
    print(f"{args.path}: {len(reports)} objects, {sum(r.n_grasps for r in reports)} grasps")
    head = f"{'object':<48} {'grasps':>6}  scales"
    if args.grasps:
        head += "  pen_mm_median  contact_links_median"
    print(head)
    for r in reports:
        line = f"{r.code:<48} {r.n_grasps:>6}  {','.join(f'{s:g}' for s in r.scales)}"
        if args.grasps:
            line += f"  {_fmt(r.pen_mm_median, 3):>13}  {_fmt(r.contact_links_median, 1):>20}"
        print(line)
    problems = [(r.code, p) for r in reports for p in r.problems]
    print(f"problems: {len(problems)}" if problems else "problems: none")
    for code, p in problems:
        print(f"  {code}: {p}")
    return 0


def _add_run(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", required=True,
                   help="dexgraspnet:PATH (a DexGraspNet-layout folder) or mini (the bundled benchmark)")
    p.add_argument("--methods", required=True, help="comma-separated method names, e.g. gt or dgtr,ddg")
    p.add_argument("--protocol", default="dexgraspnet", help="hold-test preset: dexgraspnet (default) or dexgraspbench")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one protocol parameter (repeatable), e.g. --set timestep=0.001")
    p.add_argument("--grasps-per-object", type=int, default=None, metavar="K",
                   help="evaluate the first K grasps per object (default: all)")
    p.add_argument("--max-objects", type=int, default=None, metavar="N", help="the first N objects by code")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="simulation processes (default: all cores)")
    p.add_argument("--out", type=Path, required=True, help="output folder (summary.csv, grasps.csv, objects.csv, manifest.json)")


def _run_run(args: argparse.Namespace) -> int:
    from bench.run import SUMMARY_COLUMNS, run_benchmark
    from sim_eval.provenance import parse_overrides

    for name, v in (("--grasps-per-object", args.grasps_per_object), ("--max-objects", args.max_objects),
                    ("--workers", args.workers)):
        if v is not None and v < 1:
            raise ValueError(f"{name}: expected a positive integer, got {v}")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if not methods:
        raise ValueError("--methods: give at least one method name")
    rows = run_benchmark(dataset=args.dataset, methods=methods, protocol=args.protocol,
                         protocol_overrides=parse_overrides(args.overrides),
                         grasps_per_object=args.grasps_per_object, max_objects=args.max_objects,
                         seed=args.seed, workers=args.workers, out=args.out, progress=sys.stderr.isatty())
    print(" | ".join(SUMMARY_COLUMNS))
    for r in rows:
        print(" | ".join(f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c]) for c in SUMMARY_COLUMNS))
    print(f"wrote {args.out}/summary.csv, grasps.csv, objects.csv, manifest.json")
    return 0


def _fmt(x, nd: int) -> str:
    return "" if x is None else f"{x:.{nd}f}"


COMMANDS = {
    "inspect": ("show what a dataset folder holds: objects, grasps, scales, problems", _add_inspect, _run_inspect),
    "run": ("evaluate methods on a dataset: MuJoCo six-direction test, Q1, Pen, diversity", _add_run, _run_run),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bench",
        description="dgtr-bench: physics-validated benchmark for dexterous grasp generation "
                    "(DGTR, baselines, MuJoCo judge).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_, add, run) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        add(p)
        p.set_defaults(_run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return args._run(args)
    except (ValueError, KeyError, TypeError, FileNotFoundError, ImportError) as e:
        # Errors the user can act on: one clear line, no traceback. Everything else raises.
        print(f"bench {args.command}: error: {e}", file=sys.stderr)
        return 1
