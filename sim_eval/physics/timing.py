"""Timing of the hold test on the shared sample (one core, then a pool).

    python -m sim_eval.physics.timing --root ../shared/dexgraspnet_sample --n 10

Prints: per-grasp time on one core (settle + six directions, early exits on), the bare
``mj_step`` cost on the same scenes times the steps a full-length grasp needs
(settle + 6 x hold), and throughput (grasps/s) with 1 and 2 workers.
"""
from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
import torch

from dgtr.data.dexgraspnet import DexGraspNetDataset
from dgtr.hand.model import HandModel
from sim_eval.physics.hold_test import SceneCache, prepare_grasps, scale_groups, simulate_prepared
from sim_eval.physics.pool import HoldTestPool
from sim_eval.physics.protocol import get_protocol
from sim_eval.physics.simulate import _reset
from sim_eval.physics.validate_shared import _subset


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", default="../shared/dexgraspnet_sample")
    ap.add_argument("--n", type=int, default=10, help="grasps per object")
    ap.add_argument("--protocol", default="dexgraspnet")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ds = DexGraspNetDataset(args.root)
    p = get_protocol(args.protocol)
    hand = HandModel(dtype=torch.float64)
    cache = SceneCache()
    sim_s, n_sim, step_us, work = 0.0, 0, [], []
    for code in ds.codes:
        obj = ds.load_object(code)
        g = _subset(ds.grasps(code, dtype=torch.float64), args.n)
        work.append((obj, g))
        prep = prepare_grasps(obj, g, protocol=p, hand=hand)
        for scale, idx in scale_groups(prep.scale, np.flatnonzero(prep.to_simulate)).items():
            scene = cache.get(code, obj.scaled_pieces, scale=scale, protocol=p)
            t0 = time.perf_counter()
            simulate_prepared(scene, prep, idx)
            sim_s += time.perf_counter() - t0
            n_sim += len(idx)
            b = idx[0]  # bare mj_step on a settled grasp
            _reset(scene, prep.start[b], prep.target[b], prep.R_palm_obj[b], prep.t_palm_obj[b])
            mujoco.mj_step(scene.model, scene.data, nstep=p.settle_steps)
            t0 = time.perf_counter()
            mujoco.mj_step(scene.model, scene.data, nstep=500)
            step_us.append((time.perf_counter() - t0) / 500 * 1e6)
    full_steps = p.settle_steps + 6 * p.hold_steps
    print(f"per grasp, one core, simulation only: {sim_s / n_sim:.3f} s ({n_sim} grasps)")
    print(f"bare mj_step: {np.mean(step_us):.0f} us (per object {np.round(step_us).astype(int).tolist()}) "
          f"x {full_steps} steps = {np.mean(step_us) * full_steps / 1e6:.3f} s per full-length grasp")
    for workers in (1, 2):
        with HoldTestPool(workers=workers) as pool:
            pool.run(*work[0], protocol=p)  # warm-up: worker start, compile
            t0 = time.perf_counter()
            n = sum(len(pool.run(o, g, protocol=p)) for o, g in work)
            dt = time.perf_counter() - t0
        print(f"throughput, {workers} worker(s) (incl. torch prep in the parent): {n / dt:.2f} grasps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
