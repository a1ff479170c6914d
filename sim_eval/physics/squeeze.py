"""Actuator targets for the hold test, computed in torch through the differentiable hand.

DexGraspNet's squeeze (``squeeze_targets``), as in its Isaac validation script:

1. For each hand link, take its surface point deepest inside, or nearest to, the object
   (the point of largest object signed distance, positive inside).
2. If that point is within ``threshold`` (1 mm) of the object, its target is the point
   moved ``distance`` (1 mm) further in, along the object's inward normal.
3. Energy ``E = sum over admitted links |p - target|^2`` (targets detached), and the
   targets are one gradient step on the joints: ``q_target = q - step * dE/dq`` with
   ``step = 500``. The palm pose is not a variable (the hand root is fixed).

Because the step acts on the squared distance (DexGraspNet's ``validate_grasps.py``:
``(target - p).square().sum()``, then ``q += 500 * grad``), ``dE/dq = -2 d J^T n_in``
per link, i.e. ``q_target = q + 2 * step * d * J^T n_in = q + J^T n_in`` for
DexGraspNet's numbers: a "1 mm" nudge that moves fingertips about 10 mm (median over
distal links, largest point motion; 4096 hand surface points, 7 mm with 1024 because
fewer touching links find a sample within the threshold) -- well past the contact, which
is why the actuators' torque limits set the grip force. (A sum of plain distances would
give ``q + 500 J^T n_in``, about 110 mm: every finger at its joint limit.) The point
count is ``Protocol.squeeze_points``: pass a ``hand`` with that many surface points.

DexGraspBench's closing (``pregrasp_squeeze_joints``): pre-grasp ``q * 0.9``, squeeze
``q * 1.1``, both clamped into the joint limits.
"""
from __future__ import annotations


import torch

from dgtr.grasp import GraspBatch
from dgtr.hand.joints import clamp_joints
from dgtr.hand.model import HandModel

__all__ = ["squeeze_targets", "pregrasp_squeeze_joints"]


def squeeze_targets(hand: HandModel, obj, grasps: GraspBatch, *, threshold: float = 0.001,
                    distance: float = 0.001, step: float = 500.0, clamp: bool = True) -> torch.Tensor:
    """DexGraspNet's pre-squeezed joint targets (see the module doc).

    Args:
        hand: the differentiable hand (its ``surface_points`` are the candidates).
        obj: an :class:`~dgtr.objects.model.ObjectModel`; ``grasps.scale`` scales it.
        grasps: ``B`` finite grasps (joints already clamped for simulation).
        threshold, distance: m. step: gradient step on the joints.

    Returns:
        ``(B, 22)`` joint targets, clamped into the joint limits unless ``clamp=False``, detached, dtype of
        ``grasps.joints``.
    """
    B = len(grasps)
    if B == 0:
        return grasps.joints.clone()
    g = grasps.to(device=hand.device, dtype=hand.dtype)
    joints = g.joints.detach().clone().requires_grad_(True)
    T_obj_link = g.T_obj_palm[:, None] @ hand.forward_kinematics(joints)  # (B, L, 4, 4)
    p_obj = hand.surface_points(T_obj_link)  # (B, N, 3)
    # Only points within `threshold` of the object can be admitted; a conservative
    # half-space bound skips the exact (and, far from the object, slow) nearest-triangle
    # search for all the others.
    scale = g.scale[:, None].expand(B, p_obj.shape[1])  # (B, N)
    near = obj.distance_lower_bound(p_obj.detach(), scale, cutoff=threshold) <= threshold  # (B, N)
    sd = torch.full((B, p_obj.shape[1]), -torch.inf, dtype=hand.dtype, device=p_obj.device)
    normal = torch.zeros_like(p_obj.detach())
    if near.any():
        sd_near, _, n_near = obj.closest(p_obj.detach()[near], scale[near])
        sd[near] = sd_near.to(hand.dtype)
        normal[near] = n_near.to(hand.dtype)
    L = hand.num_links
    best, best_sd = hand.deepest_per_link(sd)  # (B, L): the point of the largest signed distance
    admitted = best_sd > -threshold  # (B, L)
    p = p_obj.gather(1, best[..., None].expand(B, L, 3))  # (B, L, 3)
    n = normal.detach().gather(1, best[..., None].expand(B, L, 3))  # (B, L, 3)
    target = (p - distance * n).detach()  # 1 mm further inside
    energy = (((p - target) ** 2).sum(-1) * admitted).sum()
    (grad,) = torch.autograd.grad(energy, joints, allow_unused=True)
    if grad is None:  # no link admitted anywhere: targets = joints
        grad = torch.zeros_like(joints)
    out = joints.detach() - step * grad
    out = clamp_joints(out) if clamp else out
    return out.to(dtype=grasps.joints.dtype, device=grasps.joints.device)


def pregrasp_squeeze_joints(joints: torch.Tensor, *, pregrasp_factor: float = 0.9,
                            squeeze_factor: float = 1.1, clamp: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """``joints (B, 22)`` -> ``(pregrasp (B, 22), squeeze (B, 22))``, clamped into the
    limits unless ``clamp`` is false (a protocol whose ``joint_limits`` is not ``"mjcf"``)."""
    if joints.ndim != 2 or joints.shape[1] != 22:
        raise ValueError(f"joints: expected shape (B, 22), got {tuple(joints.shape)}")
    pre, squeeze = joints * pregrasp_factor, joints * squeeze_factor
    return (clamp_joints(pre), clamp_joints(squeeze)) if clamp else (pre, squeeze)
