"""DexGraspNet's grasp energy, batched over hands.

    E = E_fc + 100 E_dis + 100 E_pen + 10 E_spen + 1 E_joints  [+ 100 E_hpen]

with ``n_contact = 4`` contact points per hand chosen among the hand's 140 contact
candidates (indices ``contact_idx (B, 4)``):

- ``E_fc = || sum_i [n_i ; x_i x n_i] ||^2``: the net wrench of unit forces along the
  object's outward normals at the contacts ``x_i`` (object frame, metres). Zero when
  the normal forces balance: DexGraspNet's differentiable force-closure proxy
  ``|| c^T G ||^2`` with ``G_i = [I ; [x_i]_x]``.
- ``E_dis = sum_i |sd_obj(x_i)|``: contacts on the surface.
- ``E_pen = sum_p relu(sd_hand(p))`` over object surface points ``p``: the object
  inside the hand (metres, summed; :func:`dgtr.hand.penetration.penetration_energy`).
- ``E_hpen = sum_q depth_obj(q)`` over the hand's 1,024 surface points ``q``: the hand
  inside the object, depth into the deepest convex piece
  (:meth:`ObjectModel.piece_depth`). **Not in DexGraspNet**: its ``E_pen`` samples the
  object only (2,000 points there, :attr:`SynthesisConfig.n_object_points` here), and a
  fingertip slips between sparse samples; this dense, cheap term (one GEMM) stops it.
  :data:`DEXGRASPNET_WEIGHTS` sets its weight to 0; :data:`WEIGHTS` (our default) to 100.
- ``E_spen``: the hand's self-penetration (:meth:`HandModel.self_penetration_energy`).
- ``E_joints``: joint-limit violation (:meth:`HandModel.joint_limit_energy`).

Every term is ``(B,)``; :func:`grasp_energy` returns them by name plus the weighted
``total``. An unknown or unweighted term is an error, never silently dropped.
"""
from __future__ import annotations

import torch

from dgtr.geometry.rotations import rot6d_to_matrix
from dgtr.grasp import GraspBatch
from dgtr.hand.penetration import penetration_energy

__all__ = ["WEIGHTS", "DEXGRASPNET_WEIGHTS", "HandPose", "grasp_energy", "force_closure_energy",
           "hand_in_object_energy"]

DEXGRASPNET_WEIGHTS = {"E_fc": 1.0, "E_dis": 100.0, "E_pen": 100.0, "E_hpen": 0.0, "E_spen": 10.0,
                       "E_joints": 1.0}
WEIGHTS = {**DEXGRASPNET_WEIGHTS, "E_hpen": 100.0}


class HandPose:
    """Optimisation variables of ``B`` hands: ``translation (B,3)``, ``rot6d (B,6)``,
    ``joints (B,22)`` packed as ``x (B, 31)``; ``scale (B,)`` fixed."""

    def __init__(self, x: torch.Tensor, scale: torch.Tensor):
        if x.ndim != 2 or x.shape[1] != 31:
            raise ValueError(f"x: expected shape (B, 31), got {tuple(x.shape)}")
        self.x, self.scale = x, scale

    @staticmethod
    def pack(grasps: GraspBatch) -> torch.Tensor:
        R = grasps.rotation
        return torch.cat([grasps.translation, R[..., :, 0], R[..., :, 1], grasps.joints], dim=1)

    def grasps(self) -> GraspBatch:
        x = self.x
        return GraspBatch(x[:, :3], rot6d_to_matrix(x[:, 3:9]), x[:, 9:], self.scale)


def force_closure_energy(x: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """``x (B, C, 3)`` contact points, ``n (B, C, 3)`` unit outward normals -> ``(B,)``."""
    wrench = torch.cat([n.sum(1), torch.cross(x, n, dim=-1).sum(1)], dim=-1)  # (B, 6)
    return (wrench ** 2).sum(-1)


def hand_in_object_energy(hand, obj, T: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``(B,)``: ``sum_q depth_obj(q)`` over the hand's surface points, exact value and gradient.

    The gradient-free pass finds, for the points within the object's bounding sphere,
    the depth into the deepest convex piece and the face plane it is measured to
    (:meth:`ObjectModel.piece_depth`); the gradient pass evaluates only the points
    inside, each against its one plane (:meth:`ObjectModel.plane_depth`).
    """
    with torch.no_grad():
        q = hand.surface_points(T.detach()).to(obj.dtype)  # (B, N, 3)
        s = scale.to(q)[:, None].expand(q.shape[:2])
        near = q.norm(dim=-1) < obj.radius * s
        depth = q.new_zeros(q.shape[:2])
        plane = torch.full(q.shape[:2], -1, dtype=torch.long, device=q.device)
        if near.any():
            depth[near], plane[near] = obj.piece_depth(q[near], s[near], return_plane=True)
        b, n = torch.nonzero(depth > 0, as_tuple=True)
    out = T.new_zeros(len(T)) + 0 * T.sum()  # keeps the graph connected
    if len(b):
        p = hand.surface_point_pairs(T, b, n)  # (M, 3)
        d = obj.plane_depth(p.to(obj.dtype), plane[b, n], scale[b].to(obj.dtype)).clamp_min(0).to(T.dtype)
        out = out.index_add(0, b, d)
    return out


def grasp_energy(hand, obj, grasps: GraspBatch, contact_idx: torch.Tensor, object_points: torch.Tensor,
                 *, weights: dict[str, float] | None = None) -> dict[str, torch.Tensor]:
    """All energy terms of ``B`` hands.

    Args:
        hand: :class:`~dgtr.hand.model.HandModel`; obj: :class:`~dgtr.objects.model.ObjectModel`.
        grasps: ``B`` grasps (differentiable).
        contact_idx: ``(B, C)`` long, indices into the 140 contact candidates.
        object_points: ``(P, 3)`` normalised object surface points (scaled per grasp here).
    Returns:
        ``{"E_fc", "E_dis", "E_pen", "E_hpen", "E_spen", "E_joints", "total"}``, each
        ``(B,)`` (``E_hpen`` is not computed, and reads 0, when its weight is 0).
    """
    weights = WEIGHTS if weights is None else weights
    unknown = set(weights) - set(WEIGHTS)
    if unknown or set(WEIGHTS) - set(weights):
        raise KeyError(f"weights: expected exactly the terms {sorted(WEIGHTS)}, got {sorted(weights)}")
    T = hand.link_poses(grasps)  # (B, L, 4, 4)
    cand = hand.contact_candidates(T)  # (B, 140, 3)
    x = cand.gather(1, contact_idx[..., None].expand(-1, -1, 3))  # (B, C, 3)
    sd, _, n = obj.closest(x.to(obj.dtype), grasps.scale[:, None].to(obj.dtype))
    sd, n = sd.to(x.dtype), n.to(x.dtype)
    pts = object_points.to(x)[None] * grasps.scale[:, None, None]  # (B, P, 3)
    terms = {
        "E_fc": force_closure_energy(x, n),
        "E_dis": sd.abs().sum(-1),
        "E_pen": penetration_energy(hand, T, pts),
        "E_hpen": (hand_in_object_energy(hand, obj, T, grasps.scale) if weights["E_hpen"]
                   else x.new_zeros(len(x))),
        "E_spen": hand.self_penetration_energy(T),
        "E_joints": hand.joint_limit_energy(grasps.joints),
    }
    terms["total"] = sum(weights[k] * terms[k] for k in WEIGHTS)
    return terms
