"""``bench inspect``: what a dataset folder holds (objects, grasps, scales, problems)."""
from __future__ import annotations

import argparse
import csv
import sys

from bench.arguments import positive_int
from bench.commands import format_optional

NAME = "inspect"
HELP = "show what a dataset folder holds: objects, grasps, scales, problems"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", help="a DexGraspNet-layout folder (root/dataset/*.npy, root/meshdata/), "
                                "dexgraspnet:PATH, or mini (the bundled benchmark)")
    p.add_argument("--split", default=None,
                   help="only this split's objects (train or test for mini; needs a manifest.json with splits)")
    p.add_argument("--grasps", action="store_true",
                   help="also measure, per object, the median over its grasps of the maximum penetration "
                        "of object surface points into the hand (mm) and of the number of hand links "
                        "within 2 mm of the object")
    p.add_argument("--csv", action="store_true",
                   help="print the per-object table as CSV: object,n_grasps,scales (with --grasps also "
                        "pen_mm_median,contact_links_median)")
    p.add_argument("--points", type=positive_int, default=4096, help="object surface points for --grasps (default 4096)")


def run(args: argparse.Namespace) -> int:
    from dgtr.data.specs import open_dataset
    from dgtr.data.inspection import inspect_dataset

    ds = open_dataset(args.path, split=args.split)
    progress = None
    if not args.csv and sys.stderr.isatty():
        from tqdm import tqdm

        progress = lambda xs: tqdm(xs, desc="objects", unit="obj", file=sys.stderr)  # noqa: E731
    reports = inspect_dataset(ds, grasps=args.grasps, n_points=args.points, progress=progress)
    if args.csv:
        w = csv.writer(sys.stdout, lineterminator="\n")
        head = ["object", "n_grasps", "scales"] + (["pen_mm_median", "contact_links_median"] if args.grasps else [])
        w.writerow(head)
        for r in reports:
            row = [r.code, r.n_grasps, " ".join(f"{s:g}" for s in r.scales)]
            if args.grasps:
                row += [format_optional(r.pen_mm_median, 3), format_optional(r.contact_links_median, 1)]
            w.writerow(row)
        return _verdict(reports)
    where = ds.name or f"{ds.root}" + (f" [{ds.split}]" if ds.split else "")
    print(f"{where}: {len(reports)} objects, {sum(r.n_grasps for r in reports)} grasps")
    head = f"{'object':<48} {'grasps':>6}  scales"
    if args.grasps:
        head += "  pen_mm_median  contact_links_median"
    print(head)
    for r in reports:
        line = f"{r.code:<48} {r.n_grasps:>6}  {','.join(f'{s:g}' for s in r.scales)}"
        if args.grasps:
            line += f"  {format_optional(r.pen_mm_median, 3):>13}  {format_optional(r.contact_links_median, 1):>20}"
        print(line)
    problems = [(r.code, p) for r in reports for p in r.problems]
    print(f"problems: {len(problems)}" if problems else "problems: none")
    for code, p in problems:
        print(f"  {code}: {p}")
    return _verdict(reports)


def _verdict(reports) -> int:
    """Exit 1 (with one line) when some object cannot be used at all."""
    from dgtr.errors import DataError

    bad = [r for r in reports if r.unusable]
    if bad:
        raise DataError(f"{len(bad)} of {len(reports)} objects unusable: "
                        + "; ".join(f"{r.code} ({r.unusable})" for r in bad[:3])[:600]
                        + (f"; and {len(bad) - 3} more" if len(bad) > 3 else ""))
    return 0
