"""AB-TTA settings on the validation objects of ``mini:train`` (never ``mini:test``).

    python scripts/tta_validation.py refine OUT        # refine and time every (start, setting)
    bench run --dataset mini:train --objects @dgtr/model/weights/dgtr_mini/split.json:val \\
        --workers 1 --out OUT/judged --methods $(python scripts/tta_validation.py methods OUT)
    python scripts/tta_validation.py table OUT         # Markdown: success, eta_np, Pen, seconds per object
    python scripts/tta_validation.py speed 2           # old vs new default, s per object on 2 threads

(``bash scripts/tta_validation.sh OUT`` runs the three.) Two sets of starting grasps
per validation object (``split.json``'s ``val``), both at the benchmark's observation
cloud (``bench run``'s: 4,096 farthest-point samples, seed 0):

- ``raw``: the first shipped DGTR's (``dgtr_mini``'s) 16 predictions, before AB-TTA.
- ``push``: the object's first 16 ground-truth grasps, each moved :data:`PUSH` along its
  palm normal into the object.

Each setting of :data:`SETTINGS` refines each object's 16 grasps in one call, timed on
one thread (``OMP_NUM_THREADS=1``; a shared machine: compare the seconds within one run).
The refined grasps go to ``OUT/grasps/<start>_<setting>/<code>.npz`` (``file:`` layout 1).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
#: the checkpoint results/tta_moderation/ was made with (the default until issue 23's retrain)
CHECKPOINT = ROOT / "dgtr" / "model" / "weights" / "dgtr_mini"
SPLIT = CHECKPOINT / "split.json"
PUSH = 0.007  # m, along the palm normal (the palm frame's -y), as tests/test_dgtr_tta.py
N_GRASPS = 16

#: the old defaults (before the [learning] issue's faster AB-TTA), spelled out
# (moderate_translation=True: the translation frozen, the default until a44bc06, when results/tta_val was made)
OLD = dict(steps=200, lr_joints=5e-3, lr_rotation=1e-3, lr_schedule="constant", nearest_candidates=0, nearest_tree=False,
           pen_margin=0.0, moderate_translation=True)
#: the same computation as OLD, through the exact shortcuts (CloudNeighbours then, CloudTree on the CPU now;
#: the pen culling was NearHand's points within 1 cm of the bounding spheres then, InsidePairs' pairs within
#: 1 cm of being inside now -- still exact, a wider margin than InsidePairs' default 5 mm)
EXACT = dict(nearest_candidates=32, nearest_tree=True, pen_margin=0.01)
SETTINGS = {
    "none": None,  # the starting grasps themselves
    "old200": {**OLD, **EXACT},
    "s100_lr2_cos": {**OLD, **EXACT, "steps": 100, "lr_joints": 1e-2, "lr_rotation": 2e-3, "lr_schedule": "cosine"},
    "s50_lr4_cos": {**OLD, **EXACT, "steps": 50, "lr_joints": 2e-2, "lr_rotation": 4e-3, "lr_schedule": "cosine"},
    "s50_lr2_cos": {**OLD, **EXACT, "steps": 50, "lr_joints": 1e-2, "lr_rotation": 2e-3, "lr_schedule": "cosine"},
    "s30_lr6_cos": {**OLD, **EXACT, "steps": 30, "lr_joints": 3e-2, "lr_rotation": 6e-3, "lr_schedule": "cosine"},
    # the module doc's two design choices, redone here on the fast setting
    "s50_lr4_cos_mean": {**OLD, **EXACT, "steps": 50, "lr_joints": 2e-2, "lr_rotation": 4e-3, "lr_schedule": "cosine",
                         "dist_reduction": "mean"},
    "s50_lr4_cos_sq": {**OLD, **EXACT, "steps": 50, "lr_joints": 2e-2, "lr_rotation": 4e-3, "lr_schedule": "cosine",
                       "pen_exponent": 2.0},
}
STARTS = ("raw", "push")


def starting_grasps() -> dict[str, dict[str, tuple]]:
    """``{start: {code: (grasps, cloud (P, 3))}}``."""
    from bench.evaluate import observations
    from dgtr.data.specs import open_dataset
    from dgtr.model.method import DGTRMethod

    codes = json.loads(SPLIT.read_text())["val"]
    ds = open_dataset("mini:train")
    model = DGTRMethod(checkpoint=str(CHECKPOINT), tta=False)
    out = {s: {} for s in STARTS}
    for code in codes:
        obj, gt = ds.load_object(code), ds.grasps(code)
        obs = observations(code, obj, gt.scale.numpy())
        if len(obs) != 1:
            raise ValueError(f"{code}: expected one scale, got {len(obs)}")
        cloud = obs[0].points
        out["raw"][code] = (model.predict(obs, seed=0)[0], cloud)
        g = gt[:N_GRASPS].to(dtype=torch.float32)
        out["push"][code] = (dataclasses.replace(g, translation=g.translation - PUSH * g.rotation[:, :, 1]), cloud)
    return out


def refine(out: Path) -> None:
    from baselines.predictions import save_prediction
    from dgtr.hand.model import HandModel
    from dgtr.model.tta import TTAConfig, ab_tta

    torch.set_num_threads(1)
    hand = HandModel(n_surface_points=1024)
    timing = {}
    for start, objects in starting_grasps().items():
        for name, fields in SETTINGS.items():
            seconds = []
            for code, (grasps, cloud) in objects.items():
                if fields is None:
                    refined = grasps
                else:
                    t0 = time.perf_counter()
                    with torch.enable_grad():
                        refined = ab_tta(hand, grasps, cloud, TTAConfig(**fields))
                    seconds.append(time.perf_counter() - t0)
                save_prediction(out / "grasps" / f"{start}_{name}" / f"{code}.npz", refined)
            timing[f"{start}_{name}"] = sum(seconds) / len(seconds) if seconds else 0.0
            print(f"{start}_{name}: {timing[f'{start}_{name}']:.2f} s per object", flush=True)
    (out / "timing.json").write_text(json.dumps(timing, indent=1))


def speed(threads: int, rounds: int = 2) -> None:
    """Seconds per object of the old and the new default AB-TTA on the ``raw`` starts,
    interleaved object by object (the same machine load for both); the best of ``rounds``."""
    from dgtr.hand.model import HandModel
    from dgtr.model.tta import TTAConfig, ab_tta

    torch.set_num_threads(threads)
    hand = HandModel(n_surface_points=1024)
    configs = {"old": TTAConfig(**OLD), "new": TTAConfig()}
    best = {name: [] for name in configs}
    for grasps, cloud in starting_grasps()["raw"].values():
        for name, cfg in configs.items():
            times = []
            for _ in range(rounds):
                t0 = time.perf_counter()
                with torch.enable_grad():
                    ab_tta(hand, grasps, cloud, cfg)
                times.append(time.perf_counter() - t0)
            best[name].append(min(times))
    mean = {name: sum(t) / len(t) for name, t in best.items()}
    print(f"{threads} threads, {len(best['old'])} objects of {N_GRASPS} grasps: old {mean['old']:.2f} s per object, "
          f"new {mean['new']:.2f} s per object, ratio {mean['old'] / mean['new']:.1f}x")


def methods(out: Path) -> str:
    return ",".join(f"{label}=file:{out / 'grasps' / label}"
                    for label in sorted(p.name for p in (out / "grasps").iterdir()))


def table(out: Path) -> str:
    timing = json.loads((out / "timing.json").read_text())
    with (out / "judged" / "summary.csv").open(newline="") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    lines = ["| start | setting | success_any | success_all | eta_np | Pen (cm) | Q1 | s / object (1 thread) |",
             "|---|---|---|---|---|---|---|---|"]
    for start in STARTS:
        for name, fields in SETTINGS.items():
            r = rows[f"{start}_{name}"]
            lines.append(f"| {start} | {name} | {float(r['success_any']):.1f} | {float(r['success_all']):.1f} | "
                         f"{float(r['eta_np']):.1f} | {float(r['pen_cm']):.3f} | {float(r['q1']):.3f} | "
                         f"{timing[f'{start}_{name}']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    what, folder = sys.argv[1], Path(sys.argv[2]) if len(sys.argv) > 2 else None
    if what == "refine":
        refine(folder)
    elif what == "speed":
        speed(int(sys.argv[2]))
    elif what == "methods":
        print(methods(folder))
    elif what == "table":
        print(table(folder))
    else:
        raise SystemExit(f"expected refine, methods or table, got {what!r}")
