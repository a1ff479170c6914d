"""Q1 (Ferrari-Canny), following DGTR's evaluation protocol.

Per grasp (all choices below are the protocol's, written down so a number can be checked):

1. Contacts: for each of the hand's 17 links, its surface point deepest into the
   object, or if none is inside, nearest to it (hand surface points: the
   :class:`~dgtr.hand.model.HandModel`'s 1,024). A link contributes a contact if that
   point is within :data:`CONTACT_THRESHOLD` (1 cm) of the object surface. One contact
   per link.
2. Contact point = the nearest object surface point, with its outward normal ``n``.
3. Friction cone, mu = 1, 8 edges: ``f_j = -n + mu (cos t_j u + sin t_j v)``,
   ``t_j = 2 pi j / 8``, where ``(u, v)`` complete ``n`` to an orthonormal frame
   (forces push into the object; the sign does not change Q1).
4. Wrenches ``[f, 10 (p x f)]`` about the object frame's origin (the normalised
   object's centre), plus the zero wrench.
5. Q1 = the smallest distance from the origin to a facet of the wrenches' convex hull
   (scipy / qhull), capped at 1. Q1 = 0 when the hull is degenerate (qhull fails with
   and without facet merging, e.g. fewer than 7 affinely independent wrenches; a
   precision error without merging alone is retried with it), when the origin is not strictly
   inside, or when the grasp's Pen (object points inside the hand) is ``>= 5 mm``.

How step 5 is computed (:func:`q1_from_contacts`): not from the whole hull (qhull builds
thousands of 6-D facets from about 110 wrenches) but by cutting planes on a growing
subset ``S`` of the wrenches, each added to one incremental qhull hull. ``hull(S)`` lies
inside ``hull(W)``, so its inscribed ball (radius ``q``, touching its nearest facet, of
normal ``u``) lies inside ``hull(W)``'s: ``Q1(W) >= q``. If no wrench lies beyond that
facet's plane (``max_i w_i . u <= q``), the plane supports ``hull(W)`` too and
``Q1(W) <= q``: so ``Q1(W) = q`` exactly. Otherwise the wrenches farthest along the
nearest facets' normals join ``S`` and the hull is updated. ``S`` starts as the wrenches
extreme along the 12 axis directions; while ``hull(S)`` leaves the origin out, the
wrenches beyond the facets that do so join it. A start or an update qhull refuses, and a
facet that leaves the origin out with no wrench beyond it, go to the whole hull
(:func:`q1_full_hull`, the definition), so every zero and every degenerate case is
decided as before. The two agree on every shared DexGraspNet grasp (``tests/test_metrics.py``
checks 1e-6); the hull step's CPU time: ``tests/benchmarks/test_perf_metrics.py -k hull``.

Arrays: ``B`` grasps, ``L`` links.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import ConvexHull, QhullError

__all__ = ["q1_from_contacts", "q1_full_hull", "grasp_contacts", "q1", "CONTACT_THRESHOLD", "FRICTION", "N_CONE_EDGES",
           "TORQUE_SCALE", "PENETRATION_LIMIT"]

CONTACT_THRESHOLD = 0.01  # m
FRICTION = 1.0
N_CONE_EDGES = 8
TORQUE_SCALE = 10.0
PENETRATION_LIMIT = 0.005  # m


def grasp_contacts(hand, obj, grasps, *, threshold: float = CONTACT_THRESHOLD, chunk: int = 64
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One contact per link (see module doc).

    Returns ``points (B, L, 3)`` on the object surface (object frame, metres),
    ``normals (B, L, 3)`` outward, and ``valid (B, L)`` bool (within ``threshold``).
    """
    pts, nrm, ok = [], [], []
    L = hand.num_links
    with torch.no_grad():
        for i in range(0, len(grasps), chunk):
            g = grasps[i:i + chunk].to(device=hand.device, dtype=hand.dtype)
            T = hand.link_poses(g)
            p = hand.surface_points(T)  # (b, N, 3)
            scale = g.scale[:, None].to(obj.dtype)
            pq = p.to(obj.dtype)
            # Exact distances only where they can change the answer. ``ub = -lower bound``
            # caps the signed distance of points outside the object; inside points all have
            # ``ub = 0``, the largest possible cap, so round 1 evaluates every one of them.
            # Round 1 evaluates, per link, the points with the highest cap; round 2 every
            # point whose cap still beats its link's best exact value. Points past the
            # threshold can never make a link valid.
            b, N = pq.shape[:2]
            link = hand.surface_link.to(pq.device).expand(b, N)
            ub = -obj.distance_lower_bound(pq, scale, cutoff=threshold)  # (b, N): >= sd outside, 0 inside
            ub = torch.where(ub > -threshold, ub, -torch.inf)
            sd = torch.full_like(ub, -torch.inf)
            known = torch.zeros_like(ub, dtype=torch.bool)
            for round_ in range(2):
                if round_ == 0:
                    cap = ub.new_full((b, L), -torch.inf).scatter_reduce(1, link, ub, reduce="amax")
                    need = (ub == cap.gather(1, link)) & torch.isfinite(ub)
                else:
                    best = sd.new_full((b, L), -torch.inf).scatter_reduce(1, link, sd, reduce="amax")
                    need = ~known & (ub > best.gather(1, link))
                if need.any():
                    sd[need] = obj.signed_distance(pq[need], scale.expand_as(ub)[need])
                    known |= need
            # per link: the deepest (largest signed distance) surface point
            first, best = hand.deepest_per_link(sd)  # (b, L)
            sel = p.gather(1, first[..., None].expand(b, L, 3))  # (b, L, 3)
            _, c, n = obj.closest(sel.to(obj.dtype), g.scale[:, None, None].to(obj.dtype).squeeze(-1))
            pts.append(c.double().cpu().numpy())
            nrm.append(n.double().cpu().numpy())
            ok.append((best > -threshold).cpu().numpy())
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(ok)


def _cone_edges(normals: np.ndarray, mu: float, k: int) -> np.ndarray:
    """``normals (M, 3)`` outward -> ``(M, k, 3)`` friction cone edges pushing inward."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(n, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    theta = 2 * math.pi * np.arange(k) / k
    return -n[:, None] + mu * (np.cos(theta)[None, :, None] * u[:, None] + np.sin(theta)[None, :, None] * v[:, None])


def _wrenches(points: np.ndarray, normals: np.ndarray, mu: float, n_edges: int,
              torque_scale: float) -> np.ndarray:
    """``points (M, 3)``, ``normals (M, 3)`` -> ``(M k, 6)`` cone-edge wrenches (no zero wrench)."""
    f = _cone_edges(normals, mu, n_edges).reshape(-1, 3)  # (M k, 3)
    p = np.repeat(points, n_edges, axis=0)
    return np.concatenate([f, torque_scale * np.cross(p, f)], axis=1)


def _as_contacts(points, normals) -> tuple[np.ndarray, np.ndarray]:
    return (np.asarray(points, dtype=np.float64).reshape(-1, 3),
            np.asarray(normals, dtype=np.float64).reshape(-1, 3))


#: the origin counts as strictly inside a facet's half-space beyond this distance
_INSIDE = 1e-12
#: facets checked per cutting-plane round (the nearest ones): 8 is the fastest of 1, 8, 32
#: on the shared grasps
_ROUND_FACETS = 8
_AXES = np.concatenate([np.eye(6), -np.eye(6)])  # (12, 6)


def q1_full_hull(points: np.ndarray, normals: np.ndarray, *, mu: float = FRICTION,
                 n_edges: int = N_CONE_EDGES, torque_scale: float = TORQUE_SCALE) -> float:
    """Q1 of one contact set by the definition: every facet of the wrenches' hull.
    ``points (M, 3)``, outward ``normals (M, 3)``, object frame; a value in ``[0, 1]``."""
    points, normals = _as_contacts(points, normals)
    if len(points) == 0:
        return 0.0
    return _q1_whole_hull(_wrenches(points, normals, mu, n_edges, torque_scale))


def _q1_whole_hull(w: np.ndarray) -> float:
    """``w (n, 6)`` wrenches (the zero wrench is added here) -> Q1 from their whole hull."""
    pts = np.concatenate([w, np.zeros((1, 6))])
    try:
        # "Q0": no pre-merging of facets. Same Q1 as the 6-D default "Qx" on the shared
        # grasps (identical to 1e-12) at ~1.7x the speed.
        hull = ConvexHull(pts, qhull_options="Q0")
    except (QhullError, ValueError):
        try:  # a precision error without merging (QH6115, "concave"): qhull's default merges facets
            hull = ConvexHull(pts)
        except (QhullError, ValueError):  # degenerate: flat in some wrench direction
            return 0.0
    offsets = hull.equations[:, -1]  # n . x + offset <= 0 inside, |n| = 1
    if not (offsets < -_INSIDE).all():
        return 0.0
    return float(min(1.0, (-offsets).min()))


def q1_from_contacts(points: np.ndarray, normals: np.ndarray, *, mu: float = FRICTION,
                     n_edges: int = N_CONE_EDGES, torque_scale: float = TORQUE_SCALE) -> float:
    """Q1 of one contact set: ``points (M, 3)``, outward ``normals (M, 3)``, object frame.

    Returns a value in ``[0, 1]`` (see module doc for the zero cases): the same number as
    :func:`q1_full_hull`, by cutting planes on an incremental hull (module doc).
    """
    points, normals = _as_contacts(points, normals)
    if len(points) == 0:
        return 0.0
    w = _wrenches(points, normals, mu, n_edges, torque_scale)  # (n, 6)
    chosen = np.zeros(len(w), dtype=bool)
    chosen[np.argmax(w @ _AXES.T, axis=0)] = True
    try:
        hull = ConvexHull(np.concatenate([np.zeros((1, 6)), w[chosen]]), incremental=True, qhull_options="Q0")
    except (QhullError, ValueError):  # too few wrenches to span 6-D yet: the definition decides
        return _q1_whole_hull(w)
    try:
        while True:
            eq = hull.equations  # (F, 7): unit normal, offset; n . x + offset <= 0 inside
            dist = -eq[:, -1]
            outside = dist <= _INSIDE
            if outside.any():  # the origin not strictly inside hull(S) yet: grow S past those facets
                along = w @ eq[outside, :6].T  # (n, f)
                beyond = along.max(0) > dist[outside] + _INSIDE
            else:
                near = np.argsort(dist)[:_ROUND_FACETS]
                along = w @ eq[near, :6].T  # (n, k)
                beyond = along.max(0) > dist[near] + _INSIDE
                if not beyond[0]:  # the nearest facet's plane supports every wrench: exact
                    return float(min(1.0, dist[near[0]]))
            if not beyond.any():  # no wrench beyond a facet that leaves the origin out: the definition decides
                break
            new = np.unique(np.argmax(along[:, beyond], axis=0))
            new = new[~chosen[new]]
            if len(new) == 0:  # rounding: the definition decides
                break
            chosen[new] = True
            hull.add_points(w[new])
    except (QhullError, ValueError):
        pass
    finally:
        hull.close()
    return _q1_whole_hull(w)


def q1(hand, obj, grasps, *, penetration_m: np.ndarray | None = None, **kw) -> np.ndarray:
    """``(B,)`` Q1 of each grasp. ``penetration_m (B,)``, if given, zeroes grasps at >= 5 mm
    (their contacts and hulls are not computed: the answer is 0 whatever they are)."""
    out = np.zeros(len(grasps))
    keep = np.arange(len(grasps))
    if penetration_m is not None:
        keep = np.flatnonzero(~(np.asarray(penetration_m, dtype=np.float64) >= PENETRATION_LIMIT))
    if len(keep) == 0:
        return out
    sub = grasps if len(keep) == len(grasps) else grasps[torch.as_tensor(keep)]
    points, normals, valid = grasp_contacts(hand, obj, sub, **kw)
    out[keep] = [q1_from_contacts(points[b][valid[b]], normals[b][valid[b]]) for b in range(len(points))]
    return out
