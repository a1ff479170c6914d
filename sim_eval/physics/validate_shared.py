"""Validate the hold test on the shared DexGraspNet sample: positives vs negative controls.

    python -m sim_eval.physics.validate_shared --root ../shared/dexgraspnet_sample \\
        --protocol dexgraspnet --workers 2 [--max-per-object N] [--set timestep=0.001 ...]

Every grasp in the sample passed DexGraspNet's Isaac six-direction test, so a faithful
test holds most of them (target: ``success_all >= 90%``), while three negative controls
must fail (target ``<= 2%`` each):

- ``palm_away``: the palm moved 5 cm away from the object, along object centre -> palm
  (``translation + 0.05 * unit(translation)``);
- ``open_hand``: every joint 0;
- ``other_object``: grasp ``i`` of object ``k`` evaluated on object ``k + 1`` (cyclic),
  with its own scale.

Prints one table per protocol (per object and overall, success_all / success_any) and
writes the full record (protocol, counts, failure reasons, timings) as JSON to ``--out``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from dgtr.data.dexgraspnet import DexGraspNetDataset
from sim_eval.provenance import git_commit, package_versions, parse_overrides
from dgtr.grasp import GraspBatch
from sim_eval.physics.hold_test import HoldResult
from sim_eval.physics.pool import HoldTestPool
from sim_eval.physics.protocol import PRESETS, get_protocol

__all__ = ["controls", "main"]

CONDITIONS = ("positive", "palm_away", "open_hand", "other_object")


def controls(grasps: GraspBatch, other: GraspBatch) -> dict[str, GraspBatch]:
    """The four conditions for one object: ``grasps`` of it, ``other``: the previous
    object's grasps (evaluated on this object)."""
    t = grasps.translation
    away = t + 0.05 * t / t.norm(dim=1, keepdim=True).clamp_min(1e-9)
    return dict(positive=grasps,
                palm_away=dataclasses.replace(grasps, translation=away),
                open_hand=dataclasses.replace(grasps, joints=torch.zeros_like(grasps.joints)),
                other_object=other)


def _subset(g: GraspBatch, n: int | None) -> GraspBatch:
    if n is None or n >= len(g):
        return g
    idx = torch.as_tensor(np.unique(np.linspace(0, len(g) - 1, n).round().astype(int)))
    return g[idx]


def run_protocol(ds: DexGraspNetDataset, name: str, overrides: dict, *, workers: int,
                 max_per_object: int | None) -> dict:
    protocol = get_protocol(name, **overrides)
    codes = ds.codes
    objs = {c: ds.load_object(c) for c in codes}
    grasps = {c: _subset(ds.grasps(c, dtype=torch.float64), max_per_object) for c in codes}
    rows = {}
    totals = {k: [] for k in CONDITIONS}
    t0 = time.perf_counter()
    jobs = [(c, cond, g) for i, c in enumerate(codes)
            for cond, g in controls(grasps[c], grasps[codes[i - 1]]).items()]
    with HoldTestPool(workers=workers) as pool:
        results = pool.run_many(((objs[c], g) for c, _, g in jobs), protocol=protocol)
        for (c, cond, _), r in zip(jobs, results):
            rows.setdefault(c, {})
            totals[cond].append(r)
            rows[c][cond] = r.summary()
            print(f"  {c[:40]:40s} {cond:13s} n={len(r):4d} all={r.success_all.mean():6.1%} "
                  f"any={r.success_any.mean():6.1%} {r.seconds:6.1f}s {rows[c][cond]['failure_reasons']}",
                  flush=True)
    wall = time.perf_counter() - t0
    overall = {k: HoldResult.cat(v).summary() for k, v in totals.items()}
    n_sim = sum(len(r) for v in totals.values() for r in v)
    return dict(protocol=protocol.to_dict(), per_object=rows, overall=overall, wall_s=wall,
                grasps_per_s=n_sim / wall, workers=workers)


def render(record: dict) -> str:
    lines = [f"### protocol `{record['protocol']['name']}`  ({record['wall_s']:.0f} s wall, "
             f"{record['grasps_per_s']:.2f} grasps/s, {record['workers']} workers)", "",
             "| object | n | " + " | ".join(f"{c} all / any" for c in CONDITIONS) + " |",
             "|---|---|" + "---|" * len(CONDITIONS)]
    for code, row in list(record["per_object"].items()) + [("**overall**", record["overall"])]:
        cells = [f"{row[c]['success_all']:.1%} / {row[c]['success_any']:.1%}" for c in CONDITIONS]
        lines.append(f"| {code} | {row['positive']['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", default="../shared/dexgraspnet_sample")
    ap.add_argument("--protocol", action="append", choices=sorted(PRESETS),
                    help="repeat for several (default: dexgraspnet)")
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--max-per-object", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="protocol override, e.g. --set timestep=0.001")
    ap.add_argument("--out", default=None, help="JSON record (default runs/physics_validation.json)")
    args = ap.parse_args(argv)
    ds = DexGraspNetDataset(args.root)
    try:
        overrides = parse_overrides(args.set)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    records = []
    for name in args.protocol or ["dexgraspnet"]:
        print(f"protocol {name} {overrides or ''}", flush=True)
        rec = run_protocol(ds, name, overrides, workers=args.workers, max_per_object=args.max_per_object)
        records.append(rec)
        print(render(rec), flush=True)
    out = Path(args.out or "runs/physics_validation.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(git=git_commit(), versions=package_versions(), root=str(args.root),
                max_per_object=args.max_per_object, cpu_count=os.cpu_count())
    out.write_text(json.dumps(dict(meta=meta, records=records), indent=1, default=str))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
