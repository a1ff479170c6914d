"""A headless picture of a method's grasps, coloured by what the judge made of them.

    bench picture --dataset mini:test --method dgtr --objects 4 --out results/dgtr_mini_test/predictions.png

For each of the first ``--objects`` objects (or the codes given), the method predicts
from the run's observation cloud (:func:`bench.evaluate.observations`, the seed of
``bench run``), the judge runs the six-direction hold test on every grasp, and one
panel per view shows the object cloud (grey) with every hand as its surface points,
coloured by outcome: green, held in all six directions; orange, held in some; red, in
none (slipped, or refused at the penetration gate); each panel's title counts them.
Nothing here is a metric: the tables come from ``bench run``.

:func:`grasp_panels` predicts and judges (one panel per object), :func:`draw` writes the
PNG; the command line is :mod:`bench.commands.picture`.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

COLOURS = {"all": "#1a9850", "some": "#f39c12", "none": "#d73027"}
VIEWS = ((20, -60), (70, 30))  # (elevation, azimuth) degrees

__all__ = ["COLOURS", "VIEWS", "outcome", "grasp_panels", "draw"]


def outcome(held: np.ndarray) -> np.ndarray:
    """``held (B, 6)`` bool -> ``(B,)`` one of ``"all"``, ``"some"``, ``"none"``."""
    n = held.sum(1)
    return np.where(n == held.shape[1], "all", np.where(n > 0, "some", "none"))


def grasp_panels(ds, method, codes: list[str], *, protocol, seed: int = 0, workers: int | None = None,
                 log=None) -> list[dict]:
    """One panel per object of ``codes`` that got grasps: ``method`` predicts from the
    observation of the object's first scale (``seed`` as ``bench run --seed``) and the
    judge runs ``protocol`` on every grasp (a pool of ``workers``). ``log(line)``: one line
    per object (default: stderr). Panels as :func:`draw` takes them."""
    from bench.evaluate import observations
    from dgtr.grasp import GraspBatch
    from dgtr.hand.model import HandModel
    from sim_eval.physics.pool import HoldTestPool

    log = log or (lambda line: print(line, file=sys.stderr))
    hand = HandModel(n_surface_points=256)
    panels = []
    with HoldTestPool(workers=workers) as pool:
        for code in codes:
            obj = ds.load_object(code)
            obs = observations(code, obj, ds.grasps(code, dtype=torch.float64).scale.numpy(), seed=seed)
            obs = obs[:1]  # one scale per object
            grasps = method.predict(obs, seed=seed)[0]
            if not isinstance(grasps, GraspBatch) or len(grasps) == 0:
                log(f"{code}: no grasps")
                continue
            r = pool.run(obj, grasps, protocol=protocol)
            with torch.no_grad():
                pts = hand.surface_points(hand.link_poses(grasps.to(dtype=hand.dtype)))
            panels.append(dict(code=code, cloud=obs[0].points.numpy(), hands=pts.numpy(),
                               outcome=outcome(np.asarray(r.held, bool))))
            log(f"{code}: {len(grasps)} grasps, held in all six directions: "
                f"{int((panels[-1]['outcome'] == 'all').sum())}")
    return panels


def draw(panels: list[dict], path: Path, *, title: str) -> None:
    """``panels``: dicts with ``code``, ``cloud (P, 3)``, ``hands (B, S, 3)``, ``outcome (B,)``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(3.2 * len(panels), 3.2 * len(VIEWS)), dpi=90)
    for c, p in enumerate(panels):
        counts = {k: int((p["outcome"] == k).sum()) for k in COLOURS}
        for r, (elev, azim) in enumerate(VIEWS):
            ax = fig.add_subplot(len(VIEWS), len(panels), r * len(panels) + c + 1, projection="3d")
            cl = p["cloud"]
            ax.scatter(cl[:, 0], cl[:, 1], cl[:, 2], s=1.0, c="#555555", alpha=0.25, linewidths=0)
            for h, o in zip(p["hands"], p["outcome"]):
                ax.scatter(h[:, 0], h[:, 1], h[:, 2], s=1.5, c=COLOURS[o], alpha=0.8, linewidths=0)
            allpts = np.concatenate([cl, p["hands"].reshape(-1, 3)])
            centre, half = allpts.mean(0), (allpts.max(0) - allpts.min(0)).max() / 2
            for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
                setter(m - half, m + half)
            ax.view_init(elev=elev, azim=azim)
            ax.set_axis_off()
            if r == 0:
                ax.set_title(f"{p['code']}\nheld 6/6: {counts['all']}, some: {counts['some']}, none: {counts['none']}",
                             fontsize=8)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
