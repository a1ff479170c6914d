"""``bench report``: a self-contained HTML report of run folders (:mod:`bench.report`)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.arguments import output_path

NAME = "report"
HELP = ("an offline HTML report of finished bench run folders: summary table, quality vs diversity, success per "
        "direction, Q1 (and margin) ROC/AUC against simulated success, failure reasons, a grasp gallery")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="folders that `bench run --out` wrote")
    p.add_argument("--out", type=output_path, default=None,
                   help="the HTML file to write (default: RUN_DIR/report.html of the first run)")
    p.add_argument("--no-gallery", dest="gallery", action="store_false",
                   help="leave out the rendered single-grasp gallery (the slow part)")
    p.add_argument("--gallery-methods", default=None, metavar="LABEL,...",
                   help="methods shown in the gallery (default: every method of every run)")
    p.add_argument("--gallery-objects", type=int, default=2, metavar="N",
                   help="objects per method in the gallery, the first by the run's order (default 2)")
    p.add_argument("--per-object", type=int, default=8, metavar="K", help="grasps (tiles) per object (default 8)")
    p.add_argument("--tile-size", type=int, default=200, metavar="PX", help="tile size in pixels (default 200)")
    p.add_argument("--backend", choices=("auto", "mujoco", "matplotlib"), default="auto",
                   help="renderer for the gallery (auto: MuJoCo's offscreen GL when it loads, else matplotlib)")


def run(args: argparse.Namespace) -> int:
    from bench.render.backends import prefer_headless_gl

    prefer_headless_gl()  # before anything imports mujoco
    from bench.report import build_report
    from dgtr.errors import UsageError

    for name, v in (("--gallery-objects", args.gallery_objects), ("--per-object", args.per_object),
                    ("--tile-size", args.tile_size)):
        if v < 1:
            raise UsageError(f"{name} must be at least 1, got {v}")
    methods = [m for m in args.gallery_methods.split(",") if m] if args.gallery_methods else None
    out = args.out or args.runs[0] / "report.html"
    path = build_report(args.runs, out, gallery=args.gallery, gallery_objects=args.gallery_objects,
                        per_object=args.per_object, tile_size=args.tile_size, backend=args.backend,
                        gallery_methods=methods, log=lambda line: print(line, file=sys.stderr, flush=True))
    print(f"wrote {path}")
    return 0
