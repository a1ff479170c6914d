"""Timing of the hold test on a dataset (one core, then a pool); backs ``bench perf judge``.

:func:`judge_timing` measures, on ``n`` grasps per object: per-grasp simulation time on
one core (settle + six directions, early exits on), the bare ``mj_step`` cost on the
same scenes times the steps a full-length grasp needs (settle + 6 x hold), and
throughput (grasps/s) with 1 and 2 workers.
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

__all__ = ["judge_timing"]


def judge_timing(ds: DexGraspNetDataset, *, n: int = 10, protocol: str = "dexgraspnet") -> dict:
    """Returns ``sim_s_per_grasp``, ``n_simulated``, ``mj_step_us`` (per object),
    ``full_grasp_steps``, ``grasps_per_s`` ``{1: .., 2: ..}`` (see the module doc)."""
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
    throughput = {}
    for workers in (1, 2):
        with HoldTestPool(workers=workers) as pool:
            pool.run(*work[0], protocol=p)  # warm-up: worker start, compile
            t0 = time.perf_counter()
            done = sum(len(pool.run(o, g, protocol=p)) for o, g in work)
            throughput[workers] = done / (time.perf_counter() - t0)
    return dict(sim_s_per_grasp=sim_s / max(n_sim, 1), n_simulated=n_sim, mj_step_us=step_us,
                full_grasp_steps=p.settle_steps + 6 * p.hold_steps, grasps_per_s=throughput)
