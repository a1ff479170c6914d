"""Object points inside the hand: the project's one penetration kernel.

Every quantity that asks "how deep are the object's points inside the hand?" is
computed here, from :meth:`HandModel.signed_distance` (positive inside):

- :func:`object_penetration`: per grasp, the deepest of the object points, ``max_p
  sd_hand(p)`` (gradient-free, chunked). The judge's start-penetration gate and the
  Pen metric are this one number (:mod:`sim_eval.metrics.penetration` documents the
  object point set they share); ``bench inspect`` counts contact links from its
  per-link form.
- :func:`penetration_energy`: ``sum_p relu(sd_hand(p))``, differentiable, for the
  synthesis energy ``E_pen`` and the learned methods' penetration losses (``exponent=2``:
  the squared depths, DGTR's object-penetration loss).
- :func:`sum_inside`: the exact, cheap gradient pattern of the reference kernel
  (``penetration_energy(..., culled=False)``); the default, culled one differentiates
  one (point, primitive) pair per point inside (:meth:`HandModel.depth_inside`).
- :func:`hand_in_object_depth`: the other side -- the deepest of the hand's own surface
  points inside the object. The paper's Pen looks only at object points, so a hand
  buried inside the object scores Pen 0; the judge's gate and ``eta_np`` therefore
  count a grasp as penetrating when *either* side is deeper than the threshold.
- :func:`penetration_points`: the one object point set the gate, Pen and ``bench
  inspect`` evaluate it on (4,096 farthest-point samples of the surface, from 8x as many
  area-uniform samples, seed :data:`PEN_SEED`, normalised object). Its seed is fixed (a
  metric must not move with ``--seed``) and differs from the observation clouds'
  (``--seed``, default 0, also :class:`~dgtr.data.torch_dataset.GraspSetDataset`'s): a
  method that clears the points it was shown is still measured on points it was not.

Shapes: ``B`` grasps, ``P`` object points, ``L`` hand links.
"""
from __future__ import annotations

from typing import Callable

import torch

from dgtr.grasp import GraspBatch

__all__ = ["object_penetration", "hand_in_object_depth", "penetration_energy", "energy_of_deepest", "sum_inside",
           "penetration_points", "PEN_POINTS", "PEN_SEED", "HAND_DEPTH_POINTS"]

PEN_POINTS = 4096
PEN_SEED = 7919
#: hand surface points (area-proportional over the collision primitives, the HandModel's
#: fixed seed) that :func:`hand_in_object_depth` tests against the object
HAND_DEPTH_POINTS = 1024


def penetration_points(obj, n: int = PEN_POINTS) -> torch.Tensor:
    """``(n, 3)`` float64 points of the normalised object (see the module doc); cached
    by the object (:meth:`ObjectModel.surface_points`)."""
    return obj.surface_points(n, seed=PEN_SEED)[0].to(torch.float64)


def object_penetration(hand, grasps: GraspBatch, object_points: torch.Tensor, *, per_link: bool = False,
                       clamped: bool = False, chunk: int = 64) -> torch.Tensor:
    """Deepest signed distance of the object's points inside the hand, per grasp.

    Args:
        hand: :class:`~dgtr.hand.model.HandModel` (its dtype and device are used).
        grasps: ``B`` grasps (finite: check :meth:`GraspBatch.valid_mask` first).
        object_points: ``(P, 3)`` points of the *normalised* object; scaled here by
            each grasp's ``scale``.
        per_link: also keep the link axis.
        clamped: return ``max(0, .)`` -- the depth of the deepest point inside, 0 when
            none is -- through :meth:`HandModel.depth_inside`, which evaluates only the
            (point, primitive) pairs within the primitive's bounding sphere: the same
            numbers as the unclamped result clamped at 0 (to rounding; a test), at a
            fraction of the cost (the judge's gate and Pen use it). Not with ``per_link``.

    Returns:
        ``(B,)`` metres (or ``(B, L)`` with ``per_link``), in ``hand.dtype``: positive
        when some point is inside the hand; negative values are the clearance of the
        nearest point (not clamped -- Pen clamps at 0), unless ``clamped``.
    """
    if clamped and per_link:
        raise ValueError("object_penetration: clamped and per_link do not go together")
    out = []
    pts = object_points.to(device=hand.device, dtype=hand.dtype)
    with torch.no_grad():
        for i in range(0, len(grasps), chunk):
            g = grasps[i:i + chunk].to(device=hand.device, dtype=hand.dtype)
            T = hand.link_poses(g)  # (b, L, 4, 4)
            p = pts[None] * g.scale[:, None, None]  # (b, P, 3)
            sd = (hand.depth_inside(T, p) if clamped  # (b, P)
                  else hand.signed_distance(T, p, per_link=per_link))  # (b, P) or (b, P, L)
            out.append(sd.amax(dim=1))
    if not out:
        shape = (0, hand.num_links) if per_link else (0,)
        return torch.zeros(shape, dtype=hand.dtype, device=hand.device)
    return torch.cat(out)


def hand_in_object_depth(hand, obj, grasps: GraspBatch, *, chunk: int = 64) -> torch.Tensor:
    """Deepest of the hand's surface points inside the object, per grasp.

    Args:
        hand: :class:`~dgtr.hand.model.HandModel`; its ``n_surface_points`` points are
            used (the judge uses :data:`HAND_DEPTH_POINTS`).
        obj: :class:`~dgtr.objects.model.ObjectModel`, scaled by each grasp's ``scale``.
        grasps: ``B`` valid grasps (:meth:`GraspBatch.valid_mask`).

    Returns:
        ``(B,)`` metres >= 0 in ``hand.dtype``: the depth inside the deepest convex piece
        (:meth:`ObjectModel.piece_depth`, exact per piece, a lower bound where pieces
        overlap); 0 when no hand point is inside.
    """
    out = []
    with torch.no_grad():
        for i in range(0, len(grasps), chunk):
            g = grasps[i:i + chunk].to(device=hand.device, dtype=hand.dtype)
            p = hand.surface_points(hand.link_poses(g))  # (b, N, 3) object frame, at scale
            depth = obj.piece_depth(p, g.scale[:, None].to(p.dtype))  # (b, N)
            out.append(depth.to(hand.dtype).amax(dim=1))
    if not out:
        return torch.zeros(0, dtype=hand.dtype, device=hand.device)
    return torch.cat(out)


def sum_inside(depth: torch.Tensor, exact: Callable[[torch.Tensor], torch.Tensor],
               anchor: torch.Tensor, *, exponent: float = 1.0) -> torch.Tensor:
    """Exact, differentiable ``sum relu(depth) ** exponent`` when only a few points are inside.

    ``depth (B, N)`` comes from a gradient-free pass over every point; ``exact(idx)``
    recomputes, with gradients, the depth ``(B, k)`` of points ``idx (B, k)`` -- the
    ``k`` deepest per hand, ``k`` = the most inside any hand (the padding has
    ``relu = 0``). ``anchor`` keeps the graph connected when nothing is inside.
    ``exponent`` (default 1, the energies' linear depth; 2 for the learned methods'
    squared-depth losses) is applied per point before the sum. Returns ``(B,)``.
    """
    k = int((depth > 0).sum(-1).max()) if depth.numel() else 0
    if k == 0:
        return anchor.new_zeros(depth.shape[0]) + 0 * anchor.sum()
    inside = exact(depth.topk(k, dim=1).indices).clamp_min(0)  # (B, k)
    return (inside if exponent == 1 else inside ** exponent).sum(-1)


def penetration_energy(hand, T_obj_link: torch.Tensor, points: torch.Tensor, *,
                       exponent: float = 1.0, culled: bool = True) -> torch.Tensor:
    """``sum_p relu(sd_hand(p)) ** exponent`` for ``points (B, P, 3)`` (object frame, at
    scale), ``T_obj_link (B, L, 4, 4)``; exact value and gradient (:func:`sum_inside`).
    Returns ``(B,)``, summed over points: metres (``exponent=1``, the default) or square
    metres (``exponent=2``).

    The gradient-free pass that finds the points inside, and the primitive each is
    deepest in, is :meth:`HandModel.depth_inside` (bounding-sphere cull); the gradient
    pass then evaluates one (point, primitive) pair per point inside
    (:meth:`HandModel.primitive_pair_signed_distance`). ``culled=False`` runs the reference, every
    point against every primitive (:func:`sum_inside`): the same value, and the same
    gradient except where two primitives tie for deepest (a test; ``bench perf synth``
    times both). Deterministic on the CPU; on CUDA the per-hand sums use atomic adds."""
    if not culled:
        with torch.no_grad():
            sd_all = hand.signed_distance(T_obj_link.detach(), points.detach())  # (B, P)
        return sum_inside(sd_all, lambda idx: hand.signed_distance(
            T_obj_link, points.gather(1, idx[..., None].expand(-1, -1, 3))), T_obj_link, exponent=exponent)
    depth, prim = hand.depth_inside(T_obj_link.detach(), points.detach(), return_primitive=True)
    return energy_of_deepest(hand, T_obj_link, points, depth, prim, exponent=exponent)


def energy_of_deepest(hand, T_obj_link: torch.Tensor, points: torch.Tensor, depth: torch.Tensor,
                      prim: torch.Tensor, *, exponent: float = 1.0) -> torch.Tensor:
    """:func:`penetration_energy` from its gradient-free pass: ``depth (B, P)`` and ``prim
    (B, P)`` as :meth:`HandModel.depth_inside` returns them (with ``return_primitive``) for
    ``points (B, P, 3)``; one differentiable (point, primitive) pair per point inside.
    Returns ``(B,)``."""
    b, p = torch.nonzero(depth > 0, as_tuple=True)
    out = T_obj_link.new_zeros(len(T_obj_link)) + 0 * T_obj_link.sum()  # keeps the graph connected
    if len(b):
        g = prim[b, p]
        T_geom = hand.primitive_poses(T_obj_link)  # (B, G, 4, 4): one product per primitive, not per pair
        d = hand.primitive_pair_signed_distance(T_geom.flatten(0, 1)[b * T_geom.shape[1] + g], points[b, p],
                                                g).clamp_min(0)  # (M,)
        out = out.index_add(0, b, d if exponent == 1 else d ** exponent)
    return out
