"""Evaluation of one object: observations in, per-grasp metrics out.

- :func:`observations`: the harness's one observation per (object, scale) -- the same
  farthest-point cloud for every method (:class:`~dgtr.learning.method.Observation`).
- :func:`evaluate_object`: the judge and the metrics for one object's grasps: the
  six-direction test (whose start penetration *is* Pen) and Q1, both in the pool's
  workers, and the object's diversity (:func:`object_metrics`).

A grasp that :meth:`GraspBatch.valid_mask` rejects (non-finite, not a rotation, scale
outside ``[MIN_SCALE, MAX_SCALE]``) fails everywhere: not held, Q1 = 0, Pen and hand depth
NaN (left out of their means, counted as penetrating by eta_np), reason ``invalid_input``.
"""
from __future__ import annotations

import numpy as np
import torch

from dgtr.learning.method import Observation
from dgtr.grasp import GraspBatch, group_by_scale, valid_scale_mask
from sim_eval.metrics.diversity import diversity_metrics
from sim_eval.metrics.penetration import pen_cm

__all__ = ["observations", "evaluate_object", "object_metrics", "OBSERVATION_POINTS"]

OBSERVATION_POINTS = 4096


def observations(code: str, obj, scales, *, n_points: int = OBSERVATION_POINTS, seed: int = 0,
                 points: bool = True) -> list[Observation]:
    """One :class:`Observation` per distinct valid scale of ``scales`` (in increasing
    order): ``n_points`` farthest-point samples of ``obj``'s surface (seeded), at that
    scale. Scales that are not finite or outside ``[MIN_SCALE, MAX_SCALE]`` get none (a dataset's
    grasps at such scales are not evaluated; ``bench run`` reports how many).
    ``points=False``: empty ``(0, 3)`` clouds, nothing sampled (no method reads them)."""
    if points:
        pts, normals = obj.surface_points(n_points, seed=seed)
        pts, normals = pts.to(torch.float32), normals.to(torch.float32)
    else:
        pts = normals = torch.zeros(0, 3)
    scales = np.asarray(scales, dtype=np.float64).reshape(-1)
    scales = scales[valid_scale_mask(scales)]
    return [Observation(code=code, scale=s, points=pts * s, normals=normals) for s in group_by_scale(scales)]


def evaluate_object(obj, grasps: GraspBatch, *, pool, protocol) -> dict[str, np.ndarray | dict | float]:
    """Per-grasp metrics of one object's ``B`` grasps, and its diversity.

    Args:
        obj: :class:`~dgtr.objects.model.ObjectModel`. grasps: ``B`` grasps (any values).
        pool: a :class:`~sim_eval.physics.pool.HoldTestPool` (its workers run the hold
            test and Q1). protocol: a Protocol.

    Returns:
        :func:`object_metrics` of the pool's result.
    """
    return object_metrics(grasps, pool.run(obj, grasps, protocol=protocol, q1=True))


def object_metrics(grasps: GraspBatch, hold) -> dict[str, np.ndarray | dict | float]:
    """The metrics of ``grasps (B)`` from their judged ``hold``
    (:class:`~sim_eval.physics.hold.HoldResult` with ``q1``, from
    ``pool.run(..., q1=True)`` or ``pool.collect``).

    Returns:
        ``q1 (B,)``, ``pen_cm (B,)``, ``hand_depth_cm (B,)`` (both NaN where invalid),
        ``held (B, 6)``,
        ``displacement (B, 6)``, ``rotation_deg (B, 6)``, ``reason (B,)``, ``seconds``,
        ``margin_g (B, 6)`` (``None`` when the margin was not computed), and
        ``diversity`` (:func:`diversity_metrics` of the valid grasps).
    """
    if hold.q1 is None:
        raise ValueError("hold: no Q1 in this result (judge it with q1=True)")
    ok = grasps.valid_mask().cpu().numpy()
    pen = pen_cm(hold.penetration_m)  # the gate's number: one kernel, one point set
    hand_depth = pen_cm(hold.hand_depth_m)  # the other side (a buried hand)
    return dict(q1=hold.q1, pen_cm=pen, hand_depth_cm=hand_depth, held=hold.held, displacement=hold.displacement,
                rotation_deg=hold.rotation_deg, reason=hold.grasp_reason, seconds=hold.seconds,
                margin_g=hold.margin_g,
                diversity=diversity_metrics(grasps[torch.as_tensor(np.flatnonzero(ok))]))
