"""AB-TTA's seconds per object in two source trees, side by side on one machine.

    git worktree add /tmp/before <commit>
    python scripts/tta_speed_trees.py /tmp/before . --threads 2 --objects 10

Each tree runs in its own process (its own ``dgtr``), the default AB-TTA (``TTAConfig()``
of that tree) on the raw grasps of one checkpoint for both (``--checkpoint``, default this
tree's shipped one, so that only the code differs) of the first ``--objects`` validation
objects (``results/dgtr_full23_select/objects.json:val30``, ``mini:train-full``, each at
its dataset scale, ``bench run``'s 4,096-point cloud at seed 0), after a 3-step warm-up.
The trees alternate ``--rounds`` times, so both see the same machine load; each object's
best round counts. Prints seconds per object and the ratio. Only validation objects: a
speed measurement chooses nothing, but nothing here touches ``mini:test`` either.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, sys, time, torch
torch.set_num_threads(int(sys.argv[1]))
from bench.evaluate import observations
from dgtr.data.specs import open_dataset
from dgtr.model.method import DGTRMethod
from dgtr.model.tta import TTAConfig, ab_tta
codes = json.loads(open(sys.argv[3]).read())["val30"][:int(sys.argv[2])]
ds = open_dataset("mini:train-full")
method = DGTRMethod(checkpoint=sys.argv[4], tta=False)
out = {}
for code in codes:
    obs = observations(code, ds.load_object(code), ds.grasps(code).scale.numpy()[:1])
    grasps = method.predict(obs, seed=0)[0]
    with torch.enable_grad():
        ab_tta(method.hand, grasps, obs[0].points, TTAConfig(steps=3))
        t0 = time.perf_counter()
        ab_tta(method.hand, grasps, obs[0].points, TTAConfig())
        out[code] = time.perf_counter() - t0
print(json.dumps(out))
'''


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", type=Path, help="the first source tree (e.g. a git worktree of the old commit)")
    ap.add_argument("after", type=Path, help="the second source tree")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--objects", type=int, default=10, help="how many of the 30 validation objects (1-30)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="the DGTR checkpoint both trees refine the raw grasps of (default: this tree's shipped one)")
    args = ap.parse_args(argv)
    if args.checkpoint is None:
        from dgtr.model.method import SHIPPED_CHECKPOINT

        args.checkpoint = SHIPPED_CHECKPOINT
    if not (args.checkpoint / "weights.pt").is_file():
        ap.error(f"--checkpoint {args.checkpoint}: no weights.pt there")
    if not 1 <= args.objects <= 30:
        ap.error("--objects: 1 to 30")
    objects = ROOT / "results" / "dgtr_full23_select" / "objects.json"
    times: dict[str, list[dict[str, float]]] = {"before": [], "after": []}
    for _ in range(args.rounds):
        for name in ("before", "after"):
            tree = getattr(args, name).resolve()
            if not (tree / "dgtr" / "model" / "tta.py").is_file():
                ap.error(f"{tree}: not a dgtr-bench source tree")
            run = subprocess.run([sys.executable, "-c", CHILD, str(args.threads), str(args.objects), str(objects),
                                  str(args.checkpoint.resolve())],
                                 cwd=tree, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(tree)})
            if run.returncode:
                print(run.stderr[-3000:], file=sys.stderr)
                return 1
            times[name].append(json.loads(run.stdout.strip().splitlines()[-1]))
    best = {name: {c: min(r[c] for r in rounds) for c in rounds[0]} for name, rounds in times.items()}
    for code in best["before"]:
        print(f"{code}: before {best['before'][code]:.2f} s, after {best['after'][code]:.2f} s")
    mean = {name: sum(b.values()) / len(b) for name, b in best.items()}
    print(f"checkpoint {args.checkpoint}")
    print(f"{args.threads} threads, {len(best['before'])} objects of 16 grasps: before {mean['before']:.2f} s, "
          f"after {mean['after']:.2f} s per object, ratio {mean['before'] / mean['after']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
