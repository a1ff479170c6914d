"""The object cloud as AB-TTA's steps see it: each keypoint's nearest cloud point, and
the cloud points that may be inside the hand. Both are exact shortcuts, not
approximations: they give the terms the whole cloud gives, to float rounding (tests).

- :func:`nearest_cloud_distance`: the reference, every query against every cloud point.
- :class:`CloudNeighbours`: the same distances over an optimisation, from a short list of
  candidate cloud points per keypoint, refreshed only when a keypoint has moved too far
  for the list to be sure to hold its nearest point (any device).
- :class:`CloudTree`: the same distances from a k-d tree per distinct cloud
  (``scipy.spatial.cKDTree``, CPU): each call finds every keypoint's nearest point anew.
- :class:`InsidePairs`: the (cloud point, primitive) pairs whose signed distance is above
  ``-margin``, kept per grasp until one of its primitives may have moved a point by
  ``margin``; the others are outside the hand, so they add nothing to the penetration
  term (value or gradient), which is computed from the kept pairs alone.

Why the candidate list is exact. At a refresh the keypoint sits at ``q0``; its ``M``
nearest cloud points are kept, the nearest at ``d1`` and the ``M``-th at ``rM``. Later the
keypoint is at ``q``, ``delta = |q - q0|`` away. Its nearest point is at most ``d1 + delta``
from ``q`` (the old nearest is), so at most ``d1 + 2 delta`` from ``q0``: inside the list
whenever ``d1 + 2 delta <= rM``. And ``d(q) >= d1 - delta``, so a keypoint with ``d1 - delta
>= far`` is at least ``far`` from the cloud whatever the list holds: AB-TTA asks only
whether such a keypoint is within ``tau``, not how far it is.

Why the pairs are exact. A primitive's signed distance ``sd(p) = f(T^-1 p)`` has a
1-Lipschitz ``f`` (capsules and boxes: exact distance fields). When its pose goes from
``(R0, t0)`` to ``(R, t)``, a point ``p`` at ``x = R0^T (p - t0)`` in the old frame moves in
the primitive's frame by ``|R^T ((R0 - R) x + t0 - t)| <= |R - R0|_F |x| + |t - t0|``. So
with ``delta = |R - R0|_F (rho + margin) + |t - t0|`` (``rho`` the bounding radius): a pair
within ``rho + margin`` of the old centre and ``sd <= -margin`` then is outside now while
``delta < margin``; a pair farther than ``rho + margin`` is farther than ``rho`` now (the
centre moved less than ``margin``), outside the bounding sphere, outside the primitive.

Shapes: ``B`` grasps, ``K`` keypoints, ``P`` cloud points, ``M`` candidates per keypoint,
``G`` hand primitives.
"""
from __future__ import annotations

import torch

__all__ = ["nearest_cloud_distance", "nearest_indices", "CloudNeighbours", "CloudTree", "InsidePairs", "PAD_DISTANCE"]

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


class CloudTree:
    """Nearest-cloud distances from one k-d tree per distinct cloud (CPU; see the module doc).

    ``points (B, P, 3)``: one cloud per grasp, fixed, on the CPU; grasps that share a cloud
    (equal values) share its tree. :meth:`distance` has :meth:`CloudNeighbours.distance`'s
    contract: the exact distance (value and gradient) of every keypoint within ``far`` of
    the cloud or in ``always``, a gradient-free ``far`` for the others (with ``far = 0``,
    the exact distance of every keypoint, where the candidate lists may give lower bounds
    for some). The tree works in float64 with a bound slightly above ``far``, so a keypoint
    within ``far`` in ``points``' dtype but not in float64 still gets its exact distance; the
    distance it returns is recomputed from the nearest index in ``points``' dtype, so it
    equals :func:`nearest_cloud_distance` to rounding (two points tied to rounding may swap).
    """

    def __init__(self, points: torch.Tensor, *, far: float = 0.0) -> None:
        from scipy.spatial import cKDTree

        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, P, 3), got {tuple(points.shape)}")
        if points.device.type != "cpu":
            raise ValueError(f"CloudTree works on the CPU; points are on {points.device} (use CloudNeighbours)")
        self.points, self.far = points, float(far)
        first: list[int] = []  # one grasp per distinct cloud
        group = torch.empty(len(points), dtype=torch.long)
        for i in range(len(points)):
            same = next((j for j, f in enumerate(first) if torch.equal(points[f], points[i])), None)
            if same is None:
                same = len(first)
                first.append(i)
            group[i] = same
        cloud = points.detach().double().numpy()
        self.trees = [cKDTree(cloud[f]) for f in first]
        self.members = [(group == j).nonzero().flatten() for j in range(len(first))]

    def distance(self, query: torch.Tensor, always: torch.Tensor | None = None) -> torch.Tensor:
        """``query (B, K, 3)`` -> ``(B, K)`` (see the class doc)."""
        import numpy as np

        B, K = query.shape[:2]
        nearest = torch.zeros(B, K, dtype=torch.long)
        needed = torch.zeros(B, K, dtype=torch.bool)
        q = query.detach().double().numpy()
        must = None if always is None else always.numpy()
        bound = self.far * (1 + 1e-6) + 1e-9 if self.far > 0 else np.inf  # rounding slack: see the class doc
        for tree, rows in zip(self.trees, self.members):
            r = rows.numpy()
            x = q[r].reshape(-1, 3)
            d, i = tree.query(x, k=1, distance_upper_bound=bound)
            if must is not None:
                redo = must[r].reshape(-1) & ~np.isfinite(d)
                if redo.any():
                    d[redo], i[redo] = tree.query(x[redo], k=1)
            found = np.isfinite(d)
            i[~found] = 0
            nearest[rows] = torch.from_numpy(i.reshape(len(r), K).astype(np.int64))
            needed[rows] = torch.from_numpy(found.reshape(len(r), K))
        if always is not None:
            needed |= always
        exact = _distance_to(query, self.points, nearest)
        return torch.where(needed, exact, exact.new_full((), self.far).expand_as(exact))


class InsidePairs:
    """The (cloud point, primitive) pairs that may be inside the hand, for hands that move a
    little per call, and the penetration energy from them (see the module doc).

    ``hand``: the :class:`~dgtr.hand.model.HandModel`; ``points (B, P, 3)``: one cloud per
    grasp, fixed. Each :meth:`energy` call re-chooses the pairs of the grasps whose
    primitives may have moved a point by ``margin`` since theirs were chosen (all on the
    first call); :attr:`refreshed` counts grasp refreshes.
    """

    def __init__(self, hand, points: torch.Tensor, *, margin: float = 0.005) -> None:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, P, 3), got {tuple(points.shape)}")
        if not margin > 0:
            raise ValueError(f"margin: expected > 0, got {margin!r}")
        self.hand, self.cloud, self.margin = hand, points, float(margin)
        self.reach = hand.bounding_radii.to(points.dtype) + self.margin  # (G,)
        self.anchor = None  # (B, G, 4, 4): each grasp's primitive poses when its pairs were chosen
        empty = torch.zeros(0, dtype=torch.long, device=points.device)
        self.b = self.g = self.flat = empty  # (M,) each: the kept pairs' grasp, primitive, index into (B * P)
        self.xyz = points.new_zeros(0, 3)
        self.refreshed = 0

    def _choose(self, T_geom: torch.Tensor, rows: torch.Tensor) -> None:
        """Re-choose the pairs of grasps ``rows (r,)`` at primitive poses ``T_geom (B, G, 4, 4)``."""
        i, p, g = self.hand.pairs_within(T_geom[rows], self.cloud[rows], self.reach * self.reach)
        b = rows[i]
        xyz = self.cloud[b, p]
        keep = self.hand.primitive_pair_signed_distance(T_geom[b, g], xyz, g) > -self.margin
        b, p, g = b[keep], p[keep], g[keep]
        old = ~torch.isin(self.b, rows)
        self.b = torch.cat([self.b[old], b])
        self.g = torch.cat([self.g[old], g])
        self.xyz = torch.cat([self.xyz[old], xyz[keep]])  # (M, 3): the pairs' points
        self.flat = torch.cat([self.flat[old], b * self.cloud.shape[1] + p])  # (M,): into (B * P)
        self.anchor[rows] = T_geom[rows]
        self.refreshed += len(rows)

    def depth_inside(self, T_obj_link: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``T_obj_link (B, L, 4, 4)`` -> ``(depth (B, P), primitive (B, P) long)``: what
        :meth:`HandModel.depth_inside` returns for the whole cloud (``return_primitive``),
        gradient-free."""
        with torch.no_grad():
            T_geom = self.hand.primitive_poses(T_obj_link.detach())  # (B, G, 4, 4)
            if self.anchor is None:
                self.anchor = T_geom.clone()
                self._choose(T_geom, torch.arange(len(T_geom), device=T_geom.device))
            else:
                dR = (T_geom[..., :3, :3] - self.anchor[..., :3, :3]).flatten(-2).norm(dim=-1)  # (B, G)
                dt = (T_geom[..., :3, 3] - self.anchor[..., :3, 3]).norm(dim=-1)
                stale = (dR * self.reach + dt >= self.margin).any(-1)  # (B,)
                if stale.any():
                    self._choose(T_geom, stale.nonzero().flatten())
            B, P = self.cloud.shape[:2]
            out = self.cloud.new_zeros(B, P)
            prim = torch.full((B, P), -1, dtype=torch.long, device=self.cloud.device)
            if len(self.b):
                sd = self.hand.primitive_pair_signed_distance(T_geom.flatten(0, 1)[self.b * T_geom.shape[1] + self.g],
                                                              self.xyz, self.g)
                flat = self.flat
                out.view(-1).scatter_reduce_(0, flat, sd.clamp_min(0), reduce="amax")
                best = (sd > 0) & (sd == out.view(-1)[flat])
                prim.view(-1)[flat[best]] = self.g[best]
        return out, prim

    def energy(self, T_obj_link: torch.Tensor, *, exponent: float = 1.0) -> torch.Tensor:
        """``(B,)``: :func:`~dgtr.hand.penetration.penetration_energy` of the whole cloud,
        value and gradient, from the kept pairs."""
        from dgtr.hand.penetration import energy_of_deepest

        depth, prim = self.depth_inside(T_obj_link)
        return energy_of_deepest(self.hand, T_obj_link, self.cloud, depth, prim, exponent=exponent)
