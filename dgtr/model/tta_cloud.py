"""The object cloud as AB-TTA's steps see it: each keypoint's nearest cloud point, and
the cloud points that may be inside the hand. Both are exact shortcuts, not
approximations: they give the terms the whole cloud gives, to float rounding (tests).

- :func:`nearest_cloud_distance`: the reference, every query against every cloud point.
- :class:`CloudNeighbours`: the same distances over an optimisation, from a short list of
  candidate cloud points per keypoint, refreshed only when a keypoint has moved too far
  for the list to be sure to hold its nearest point.
- :class:`NearHand`: the cloud points within a margin of the hand's primitives'
  bounding spheres, kept until a primitive moves more than the margin; the others are
  outside the hand, so they add nothing to the penetration term (value or gradient).

Why the candidate list is exact. At a refresh the keypoint sits at ``q0``; its ``M``
nearest cloud points are kept, the nearest at ``d1`` and the ``M``-th at ``rM``. Later the
keypoint is at ``q``, ``delta = |q - q0|`` away. Its nearest point is at most ``d1 + delta``
from ``q`` (the old nearest is), so at most ``d1 + 2 delta`` from ``q0``: inside the list
whenever ``d1 + 2 delta <= rM``. And ``d(q) >= d1 - delta``, so a keypoint with ``d1 - delta
>= far`` is at least ``far`` from the cloud whatever the list holds: AB-TTA asks only
whether such a keypoint is within ``tau``, not how far it is.

Shapes: ``B`` grasps, ``K`` keypoints, ``P`` cloud points, ``M`` candidates per keypoint,
``G`` hand primitives.
"""
from __future__ import annotations

import torch

__all__ = ["nearest_cloud_distance", "nearest_indices", "CloudNeighbours", "NearHand", "PAD_DISTANCE"]

#: clouds are padded with a point this far (m) from the origin: it is never inside a hand
#: nor the nearest point to one, so it adds nothing to any term
PAD_DISTANCE = 1.0e3

_CDIST_BUDGET = 1 << 24  # distances per gradient-free chunk (64 MiB in float32)


def nearest_indices(query: torch.Tensor, points: torch.Tensor, k: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradient-free ``k`` nearest cloud points: ``query (B, K, 3)``, ``points (B, P, 3)`` ->
    ``(indices (B, K, k) long, squared distances (B, K, k))``, nearest first.

    Squared distances as one batched product ``[q, 1] . [-2p, |p|^2]`` (no broadcast
    copy), plus ``|q|^2``; in chunks of grasps of at most :data:`_CDIST_BUDGET` distances.
    The squared distances carry the product's rounding: recompute the ones you keep.
    """
    B, K, P = query.shape[0], query.shape[1], points.shape[1]
    if points.ndim != 3 or points.shape[0] != B:
        raise ValueError(f"points: expected shape ({B}, P, 3), got {tuple(points.shape)}")
    step = max(1, _CDIST_BUDGET // max(1, K * P))
    idx, d2 = [], []
    with torch.no_grad():
        for q, p in zip(query.detach().split(step), points.detach().split(step)):
            qa = torch.cat([q, q.new_ones(q.shape[:2] + (1,))], -1)  # (b, K, 4)
            pa = torch.cat([-2 * p, (p * p).sum(-1, keepdim=True)], -1)  # (b, P, 4)
            s = torch.bmm(qa, pa.transpose(1, 2))  # (b, K, P): |p|^2 - 2 q.p
            best = s.min(-1, keepdim=True) if k == 1 else s.topk(min(k, P), dim=-1, largest=False)
            idx.append(best.indices)
            d2.append(best.values + (q * q).sum(-1, keepdim=True))
    if not idx:
        empty = torch.zeros(0, K, k, device=query.device)
        return empty.long(), empty.to(query.dtype)
    return torch.cat(idx), torch.cat(d2)


def _distance_to(query: torch.Tensor, points: torch.Tensor, nearest: torch.Tensor) -> torch.Tensor:
    """``(B, K)`` exact, differentiable distance from ``query (B, K, 3)`` to the cloud points
    ``nearest (B, K)`` of ``points (B, P, 3)``."""
    p_near = points.gather(1, nearest[..., None].expand(-1, -1, 3))  # (B, K, 3)
    diff = query - p_near
    return (diff * diff).sum(-1).clamp_min(1e-18).sqrt()


def nearest_cloud_distance(query: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``query (B, K, 3)``, ``points (B, P, 3)`` -> ``(B, K)`` distance from each query
    point to its nearest cloud point; differentiable w.r.t. both (the gradient of a
    minimum is the gradient at the minimiser).

    The nearest point is found without gradients (:func:`nearest_indices`); the distance
    to it is then recomputed exactly, so the value does not carry the product's rounding.
    """
    return _distance_to(query, points, nearest_indices(query, points)[0][..., 0])


class CloudNeighbours:
    """Nearest-cloud distances of keypoints that move a little per call (see the module doc).

    ``points (B, P, 3)``: one cloud per grasp, fixed. ``candidates``: ``M``, cloud points
    kept per keypoint. ``far``: keypoints surely at least this far from the cloud (and not
    in ``always``) are not searched. Each :meth:`distance` call refreshes the keypoints
    whose list may no longer hold their nearest point (all on the first call);
    :attr:`refreshed` counts keypoint refreshes, for tests and profiling.
    """

    def __init__(self, points: torch.Tensor, *, candidates: int = 48, far: float = 0.0) -> None:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, P, 3), got {tuple(points.shape)}")
        if candidates < 1:
            raise ValueError(f"candidates: expected >= 1, got {candidates}")
        self.points, self.far = points, float(far)
        self.m = min(int(candidates), points.shape[1])
        self.anchor = self.cand = self.d1 = self.rm = self.slack = None
        self.refreshed = 0

    def _refresh(self, q: torch.Tensor, stale: torch.Tensor) -> None:
        """Re-anchor at ``q (B, K, 3)`` the keypoints ``stale (B, K)`` bool (and, padding each
        grasp's list to the longest, a few others: re-anchoring is always safe)."""
        rows = stale.any(-1).nonzero().flatten()  # (r,)
        width = int(stale.sum(-1).max())
        keys = (~stale[rows]).to(torch.uint8).argsort(dim=-1, stable=True)[:, :width]  # (r, w): the stale ones first
        q_sub = q[rows].gather(1, keys[..., None].expand(-1, -1, 3))  # (r, w, 3)
        idx, d2 = nearest_indices(q_sub, self.points[rows], self.m)  # (r, w, M)
        d = d2.clamp_min(0).sqrt()
        # the product's rounding (~1e-7 m at hand scale) may only shrink the radius known to be
        # safe and the bound on the distance: slack on both, from the points kept
        kept = self.points[rows].gather(1, idx.flatten(1)[..., None].expand(-1, -1, 3))  # (r, w*M, 3)
        scale = q_sub.abs().amax(-1) + kept.abs().amax(-1).view(idx.shape).amax(-1)  # (r, w)
        slack = 1e-6 * (1 + scale)
        r, k = rows[:, None].expand_as(keys), keys
        self.anchor[r, k], self.cand[r, k] = q_sub, idx
        self.d1[r, k], self.rm[r, k], self.slack[r, k] = d[..., 0], d[..., -1], slack
        self.refreshed += int(stale.sum())

    def distance(self, query: torch.Tensor, always: torch.Tensor | None = None) -> torch.Tensor:
        """``query (B, K, 3)`` -> ``(B, K)``: the exact nearest-cloud distance (as
        :func:`nearest_cloud_distance`, value and gradient) of every keypoint that may be
        within ``far`` of the cloud or is in ``always (B, K)`` bool; for the others a
        gradient-free lower bound ``>= far``."""
        with torch.no_grad():
            q = query.detach()
            if self.anchor is None:
                B, K = q.shape[:2]
                self.anchor, self.cand = q.clone(), torch.zeros(B, K, self.m, dtype=torch.long, device=q.device)
                self.d1, self.rm, self.slack = q.new_zeros(B, K), q.new_zeros(B, K), q.new_zeros(B, K)
                self._refresh(q, torch.ones(B, K, dtype=torch.bool, device=q.device))
            delta = (q - self.anchor).norm(dim=-1)  # (B, K)
            needed = self.d1 - self.slack - delta < self.far
            if always is not None:
                needed |= always
            stale = needed & (self.d1 + 2 * delta > self.rm - 2 * self.slack)  # (B, K)
            if stale.any():
                self._refresh(q, stale)
                delta = (q - self.anchor).norm(dim=-1)
            cand = self.points.gather(1, self.cand.flatten(1)[..., None].expand(-1, -1, 3))  # (B, K*M, 3)
            cd = (q[:, :, None] - cand.view(*self.cand.shape, 3)).pow(2).sum(-1)  # (B, K, M)
            nearest = self.cand.gather(-1, cd.argmin(-1, keepdim=True))[..., 0]  # (B, K)
            bound = (self.d1 - self.slack - delta).clamp_min(self.far)
        exact = _distance_to(query, self.points, nearest)
        return torch.where(needed, exact, bound)


class NearHand:
    """The cloud points that may be inside the hand, for a hand that moves a little per call.

    ``points (B, P, 3)``: one cloud per grasp, fixed. ``margin`` (m): the points within
    ``margin`` of some primitive's bounding sphere are kept; they stay a superset of the
    points inside the hand while no sphere centre has moved more than ``margin`` since
    they were chosen (the spheres do not change size). :meth:`points` re-chooses them for
    every grasp when one has; :attr:`refreshed` counts those calls.
    """

    def __init__(self, points: torch.Tensor, *, margin: float = 0.01) -> None:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, P, 3), got {tuple(points.shape)}")
        if not margin > 0:
            raise ValueError(f"margin: expected > 0, got {margin!r}")
        self.cloud, self.margin = points, float(margin)
        self.anchor = self.kept = None
        self.refreshed = 0

    def points(self, centres: torch.Tensor, radii: torch.Tensor) -> torch.Tensor:
        """``centres (B, G, 3)``, ``radii (G,)`` (:meth:`HandModel.bounding_spheres`) ->
        ``(B, P', 3)``: every cloud point inside those spheres, and some others, padded with
        :data:`PAD_DISTANCE` points (gradient-free: the cloud is fixed)."""
        with torch.no_grad():
            c = centres.detach()
            if self.anchor is None or ((c - self.anchor).norm(dim=-1) > self.margin).any():
                reach = radii + self.margin  # (G,)
                # |p - c|^2 - reach^2 per (point, primitive), (B, P, G), as one product
                pa = torch.cat([self.cloud, (self.cloud * self.cloud).sum(-1, keepdim=True),
                                self.cloud.new_ones(self.cloud.shape[:2] + (1,))], -1)  # (B, P, 5)
                ca = torch.cat([-2 * c, c.new_ones(c.shape[:2] + (1,)),
                                (c * c).sum(-1, keepdim=True) - (reach * reach)[:, None]], -1)  # (B, G, 5)
                near = (torch.bmm(pa, ca.transpose(1, 2)) < 0).any(-1)  # (B, P)
                width = max(1, int(near.sum(-1).max()))
                order = (~near).to(torch.uint8).argsort(dim=-1, stable=True)[:, :width]  # (B, P'): kept ones first
                kept = self.cloud.gather(1, order[..., None].expand(-1, -1, 3))
                self.kept = torch.where(near.gather(1, order)[..., None], kept, kept.new_full((), PAD_DISTANCE))
                self.anchor = c.clone()
                self.refreshed += 1
        return self.kept
