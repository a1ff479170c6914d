"""Timing of the hold test on a dataset (one core, then a pool); backs ``bench perf judge``.

:func:`judge_timing` measures, on ``n`` grasps per object: per-grasp simulation time on
one core (settle + six directions, early exits on), the bare ``mj_step`` cost on the
same scenes times the steps a full-length grasp needs (settle + 6 x hold), and
throughput (grasps/s) with 1 and 2 workers.

:func:`judge_breakdown` measures where the judge's CPU time goes, end to end, per grasp:
the parent's preparation (input checks, penetration gate, hand depth, squeeze targets),
scene compilation, simulation, Q1 and diversity -- each stage's ``time.process_time``
on one thread, in a fresh interpreter per code tree, alternating object by object with a
baseline revision (a temporary ``git worktree``) when one is given, so that a ratio is
measured side by side under the same load.
"""
from __future__ import annotations

import time

import mujoco
import numpy as np
import torch

from dgtr.data.dexgraspnet import DexGraspNetDataset
from dgtr.grasp import group_by_scale
from sim_eval.physics.hold import JudgeHands, SceneCache, prepare_grasps, simulate_prepared
from sim_eval.physics.pool import HoldTestPool
from sim_eval.physics.protocol import get_protocol
from sim_eval.physics.simulate import reset_scene

__all__ = ["judge_timing", "judge_breakdown", "STAGES"]


def judge_timing(ds: DexGraspNetDataset, *, n: int = 10, protocol: str = "dexgraspnet",
                 throughput: bool = True) -> dict:
    """Returns ``sim_s_per_grasp``, ``n_simulated``, ``mj_step_us`` (per object),
    ``full_grasp_steps``, ``grasps_per_s`` ``{1: .., 2: ..}`` (see the module doc; empty
    without ``throughput``)."""
    p = get_protocol(protocol)
    hands, cache = JudgeHands(), SceneCache()
    sim_s, n_sim, step_us, work = 0.0, 0, [], []
    for code in ds.codes:
        obj = ds.load_object(code)
        g = ds.grasps(code, dtype=torch.float64).subsample(n)
        work.append((obj, g))
        prep = prepare_grasps(obj, g, protocol=p, hands=hands)
        for scale, idx in group_by_scale(prep.scale, np.flatnonzero(prep.to_simulate)).items():
            scene = cache.get(code, obj.scaled_pieces, scale=scale, protocol=p)
            t0 = time.perf_counter()
            simulate_prepared(scene, prep, idx)
            sim_s += time.perf_counter() - t0
            n_sim += len(idx)
            b = idx[0]  # bare mj_step on a settled grasp
            reset_scene(scene, prep.start[b], prep.target[b], prep.R_palm_obj[b], prep.t_palm_obj[b])
            mujoco.mj_step(scene.model, scene.data, nstep=p.settle_steps)
            t0 = time.perf_counter()
            mujoco.mj_step(scene.model, scene.data, nstep=500)
            step_us.append((time.perf_counter() - t0) / 500 * 1e6)
    gps = {}
    for workers in ((1, 2) if throughput else ()):
        with HoldTestPool(workers=workers) as pool:
            pool.run(*work[0], protocol=p)  # warm-up: worker start, compile
            t0 = time.perf_counter()
            done = sum(len(pool.run(o, g, protocol=p)) for o, g in work)
            gps[workers] = done / (time.perf_counter() - t0)
    return dict(sim_s_per_grasp=sim_s / max(n_sim, 1), n_simulated=n_sim, mj_step_us=step_us,
                full_grasp_steps=p.settle_steps + 6 * p.hold_steps, grasps_per_s=gps)


STAGES = ("prepare", "compile", "simulate", "q1", "diversity")

#: run in a fresh interpreter for each tree; uses only APIs that older revisions
#: (``baseline``) have too: prepare_grasps, simulate_prepared, SceneCache, JudgeHands, q1,
#: diversity_metrics
_BREAKDOWN_SCRIPT = r"""
import json, sys, time
import numpy as np, torch
torch.set_num_threads(1)
from dgtr.data.specs import open_dataset
from dgtr.grasp import group_by_scale
from dgtr.hand.model import HandModel
from sim_eval.metrics.diversity import diversity_metrics
from sim_eval.metrics.q1 import q1
from sim_eval.physics.hold import JudgeHands, SceneCache, prepare_grasps, simulate_prepared
from sim_eval.physics.protocol import get_protocol
root, code, n, protocol = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
ds = open_dataset(root)
p = get_protocol(protocol)
hands, cache, hand = JudgeHands(), SceneCache(), HandModel()
obj = ds.load_object(code)
g = ds.grasps(code, dtype=torch.float64).subsample(n)
t = {}
def clock(name, fn):
    c = time.process_time()
    out = fn()
    t[name] = t.get(name, 0.0) + time.process_time() - c
    return out
prep = clock("prepare", lambda: prepare_grasps(obj, g, protocol=p, hands=hands))
held = 0
for scale, idx in group_by_scale(prep.scale, np.flatnonzero(prep.to_simulate)).items():
    scene = clock("compile", lambda: cache.get(code, obj.scaled_pieces, scale=scale, protocol=p))
    out = clock("simulate", lambda: simulate_prepared(scene, prep, idx))
    held += int(np.asarray(out["held"]).all(1).sum())
clock("q1", lambda: q1(hand, obj, g, penetration_m=prep.penetration_m))
clock("diversity", lambda: diversity_metrics(g))
print(json.dumps(dict(n=len(g), held_all=held, **t)))
"""


def _breakdown_one(tree, root: str, code: str, n: int, protocol: str) -> dict:
    from dgtr.provenance import run_in_tree

    return run_in_tree(tree, _BREAKDOWN_SCRIPT, root, code, n, protocol, what=f"judge breakdown of {code}")


def judge_breakdown(root: str, *, n: int = 20, protocol: str = "dexgraspnet", baseline: str | None = None,
                    progress=None) -> dict[str, dict]:
    """CPU-seconds per grasp of each stage of the judge (:data:`STAGES`) on ``n``
    grasps of each object of the dataset ``root``, for this tree (``"current"``) and,
    with ``baseline``, for that git revision (see the module doc). Returns ``{code:
    {stage: s per grasp, ..., "total": .., "n": grasps, "held_all": grasps held in all
    six}}``. Absolute paths: ``root`` is resolved before the trees are entered."""
    import contextlib
    from pathlib import Path

    from dgtr.data.specs import absolute_spec, open_dataset
    from dgtr.provenance import revision_worktree

    spec = absolute_spec(root)
    codes = open_dataset(spec).codes
    with contextlib.ExitStack() as stack:
        trees = [("current", Path(__file__).resolve().parents[2])]
        if baseline:
            trees.append((baseline, stack.enter_context(revision_worktree(baseline))))
        sums = {name: dict.fromkeys((*STAGES, "n", "held_all"), 0.0) for name, _ in trees}
        for code in codes:
            for name, tree in trees:  # alternating: both trees see the same load
                r = _breakdown_one(tree, spec, code, n, protocol)
                for k in sums[name]:
                    sums[name][k] += r.get(k, 0.0)
                if progress:
                    progress(name, code, r)
    out = {}
    for name, s in sums.items():
        N = max(s["n"], 1)
        row = {k: s[k] / N for k in STAGES}
        row.update(total=sum(row.values()), n=int(s["n"]), held_all=int(s["held_all"]))
        out[name] = row
    return out
