"""``bench render``: pictures of a finished run's grasps (:mod:`bench.render`)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.arguments import output_path, positive_int

NAME = "render"
HELP = "pictures of a finished run's grasps: a grid per method and object, or one grasp's hold as frames"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (HELP + ". Grid mode (default): per method and object, one tile per grasp -- the hand's "
                     "visual mesh on the object, framed and labelled by the judge's outcome in grasps.csv "
                     "(green held 6/6, orange held some, red none, purple refused at the penetration gate, "
                     "grey invalid input). --rollout: one grasp judged again with the run's protocol, its "
                     "six directions as frames (a PNG, rows = time, columns = direction, and a GIF).")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a finished `bench run` folder (manifest.json, grasps.csv, "
                   "predictions/)")
    p.add_argument("--methods", default=None, help="method labels, comma-separated (default: all of the run's)")
    p.add_argument("--objects", default=None, help="object codes, comma-separated (default: all of the run's)")
    p.add_argument("--per-object", type=positive_int, default=8, metavar="K",
                   help="grasps per grid, the first K by index (default 8)")
    p.add_argument("--size", type=positive_int, default=None, metavar="PX",
                   help="tile size in pixels (default 256; 160 with --rollout)")
    p.add_argument("--backend", choices=("auto", "mujoco", "matplotlib"), default="auto",
                   help="auto (default): MuJoCo's offscreen renderer when OpenGL loads (MUJOCO_GL=egl "
                   "headless), else matplotlib")
    p.add_argument("--out", type=output_path, default=None, metavar="DIR",
                   help="folder for the PNGs (default RUN_DIR/pictures)")
    p.add_argument("--interactive", action="store_true",
                   help="instead of PNGs, one offline HTML page per method and object: the grasps in 3-D "
                   "(WebGL; drag to orbit, wheel to zoom, a button per grasp coloured by its outcome); "
                   "--per-object K grasps each (default 8)")
    r = p.add_argument_group("rollout (--rollout)")
    r.add_argument("--rollout", action="store_true", help="draw one grasp's hold, direction by direction")
    r.add_argument("--method", default=None, help="the method label (--rollout)")
    r.add_argument("--object", dest="code", default=None, metavar="CODE", help="the object code (--rollout)")
    r.add_argument("--grasp", type=int, default=None, metavar="I", help="grasp_index in grasps.csv (--rollout)")
    r.add_argument("--frames", type=positive_int, default=8, help="times per direction (--rollout; default 8)")
    r.add_argument("--full-hold", action="store_true",
                   help="no early exit, early success or early end of the settle: watch the whole hold (--rollout)")


def _names(text: str | None, have: list[str], what: str) -> list[str]:
    from dgtr.errors import UsageError

    if text is None:
        return list(have)
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in have]
    if unknown or not names:
        raise UsageError(f"--{what} {text}: unknown {', '.join(unknown) or '(none given)'}; the run has "
                         f"{', '.join(have)}")
    return names


def _backend(requested: str) -> str:
    from bench.render.backends import select_backend

    backend = select_backend(requested)
    print(f"backend: {backend}", file=sys.stderr)
    return backend


def run(args: argparse.Namespace) -> int:
    from bench.render.backends import prefer_headless_gl

    prefer_headless_gl()
    from PIL import Image

    from bench.render.run_folder import RunFolderView
    from dgtr.errors import UsageError

    run_ = RunFolderView.open(args.run_dir)
    out = args.out if args.out is not None else run_.root / "pictures"
    if args.rollout:
        from bench.render.rollout import render_rollout

        missing = [o for o, v in (("--method", args.method), ("--object", args.code), ("--grasp", args.grasp))
                   if v is None]
        if missing:
            raise UsageError(f"--rollout: also give {', '.join(missing)}")
        run_.check(method=args.method, code=args.code)
        backend = _backend(args.backend)
        r = render_rollout(run_, method=args.method, code=args.code, grasp=args.grasp, size=args.size or 160,
                           frames=args.frames, backend=backend, full_hold=args.full_hold)
        png, gif = r.save(out)
        note = "" if r.matches_run else f" (the rerun differs from the run: held {r.held.astype(int).tolist()} vs " \
                                        f"{r.run_held.astype(int).tolist()})"
        print(f"wrote {png} and {gif}{note}")
        return 0
    methods = _names(args.methods, run_.methods, "methods")
    codes = _names(args.objects, run_.codes, "objects")
    if args.interactive:
        from bench.render.interactive import interactive_page

        def write(m: str, c: str) -> Path:
            return interactive_page(run_, method=m, code=c, per_object=args.per_object, out=out / f"{m}_{c}.html")

        return _each_pair(run_, methods, codes, out, write, "page")
    from bench.render.grid import render_grid

    backend = _backend(args.backend)
    out.mkdir(parents=True, exist_ok=True)

    def draw(m: str, c: str) -> Path:
        image = render_grid(run_, method=m, code=c, per_object=args.per_object, size=args.size or 256,
                            backend=backend)
        path = out / f"{m}_{c}.png"
        Image.fromarray(image).save(path, optimize=True)
        return path

    return _each_pair(run_, methods, codes, out, draw, "picture")


def _each_pair(run_, methods: list[str], codes: list[str], out, write, what: str) -> int:
    """``write(method, code) -> path`` for every pair with grasps in the run (the others
    skipped, said on stderr), with a progress line each."""
    n = 0
    for m in methods:
        for c in codes:
            if not run_.has(m, c):
                print(f"{m} on {c}: no grasps, skipped", file=sys.stderr)
                continue
            path = write(m, c)
            n += 1
            print(f"[{n}] wrote {path} ({path.stat().st_size / 1e6:.1f} MB)", file=sys.stderr)
    print(f"wrote {n} {what}(s) in {out}")
    return 0
