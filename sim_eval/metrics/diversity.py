"""Diversity of a set of grasps of one object: DGTR's occupancy metrics and two others.

DGTR's delta_t, delta_r, delta_q (xi = 16 bins). The paper leaves details open; the
choices made here:

- **delta_t**: each palm translation ``t (3,)`` is reduced to its direction
  ``t / |t|`` (the object frame's origin is the normalised object's centre) and
  assigned to the nearest of 16 Fibonacci-sphere directions by cosine similarity.
  One 16-bin histogram; occupancy = occupied bins / 16. A zero translation counts in
  the bin of direction ``+z``.
- **delta_r**: the palm rotation's three static-axis xyz Euler angles (DexGraspNet's
  ``WRJR*``, ``ex, ez`` in ``(-pi, pi]``, ``ey`` in ``[-pi/2, pi/2]``) are each binned
  into 16 equal bins over ``[-pi, pi]``; the three occupancies are averaged. Note
  ``ey`` can reach only the middle 8 bins (a 9th only at exactly ``+pi/2``), so
  delta_r <= (16 + 8 + 16) / 48 = 83% in practice (85% at most).
- **delta_q**: each of the 22 joints is binned into 16 equal bins over its limits
  (values outside are clamped into the end bins); the 22 occupancies are averaged.

All three are percentages (0-100) for one object; a benchmark averages them over
objects. Identical grasps give 1/16 = 6.25% on every dimension.

Also:

- **joint_std** (DexGrasp-Anything's "Div"): the mean over the 22 joints of the
  standard deviation of the joint angle across the grasps, radians.
- **pca_diversity**: our reading of DexGraspBench's PCA diversity, as its exact
  definition was not available to us: the share of the variance of the normalised
  joint angles (``[0, 1]`` over the limits) that the first principal component does
  *not* explain, in %. 0 when all grasps vary along one synergy (or not at all).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from dgtr.geometry.rotations import matrix_to_euler_xyz
from dgtr.hand.joints import normalize_joints

__all__ = ["DIVERSITY_KEYS", "fibonacci_sphere", "delta_t", "delta_r", "delta_q", "joint_std", "pca_diversity",
           "diversity_metrics", "N_BINS"]

N_BINS = 16


def fibonacci_sphere(n: int = N_BINS) -> np.ndarray:
    """``(n, 3)`` unit directions spread evenly on the sphere (golden-angle spiral)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = math.pi * (3 - math.sqrt(5)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _occupancy(bins: np.ndarray, n: int = N_BINS) -> float:
    """``bins (B,)`` int -> % of the ``n`` bins used."""
    return 100.0 * len(np.unique(bins)) / n


def delta_t(translation: np.ndarray | torch.Tensor, n: int = N_BINS) -> float:
    """``translation (B, 3)`` -> % of the 16 Fibonacci directions occupied."""
    t = np.asarray(translation, dtype=np.float64)
    if len(t) == 0:
        return 0.0
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    d = np.where(norm > 1e-12, t / np.maximum(norm, 1e-12), np.array([[0.0, 0.0, 1.0]]))
    return _occupancy(np.argmax(d @ fibonacci_sphere(n).T, axis=1), n)


def delta_r(rotation: np.ndarray | torch.Tensor, n: int = N_BINS) -> float:
    """``rotation (B, 3, 3)`` -> mean % occupancy of the three Euler angles' 16 bins on [-pi, pi]."""
    R = torch.as_tensor(np.asarray(rotation), dtype=torch.float64)
    if len(R) == 0:
        return 0.0
    e = matrix_to_euler_xyz(R).numpy()  # (B, 3)
    bins = np.clip(np.floor((e + math.pi) / (2 * math.pi) * n), 0, n - 1).astype(int)
    return float(np.mean([_occupancy(bins[:, k], n) for k in range(3)]))


def delta_q(joints: np.ndarray | torch.Tensor, n: int = N_BINS) -> float:
    """``joints (B, 22)`` radians -> mean % occupancy of each joint's 16 bins over its limits."""
    q = torch.as_tensor(np.asarray(joints), dtype=torch.float64)
    if len(q) == 0:
        return 0.0
    u = normalize_joints(q).numpy()
    bins = np.clip(np.floor(u * n), 0, n - 1).astype(int)
    return float(np.mean([_occupancy(bins[:, j], n) for j in range(bins.shape[1])]))


def joint_std(joints: np.ndarray | torch.Tensor) -> float:
    """``joints (B, 22)`` -> mean over joints of the std across grasps (rad)."""
    q = np.asarray(joints, dtype=np.float64)
    return float(q.std(axis=0).mean()) if len(q) > 1 else 0.0


def pca_diversity(joints: np.ndarray | torch.Tensor) -> float:
    """``joints (B, 22)`` -> % of normalised-joint variance outside the first principal component."""
    q = torch.as_tensor(np.asarray(joints), dtype=torch.float64)
    if len(q) < 2:
        return 0.0
    u = normalize_joints(q).numpy()
    s = np.linalg.svd(u - u.mean(0), compute_uv=False) ** 2
    total = s.sum()
    return float(100.0 * (1 - s[0] / total)) if total > 1e-20 else 0.0


#: the keys of :func:`diversity_metrics`, in order
DIVERSITY_KEYS = ("delta_t", "delta_r", "delta_q", "joint_std", "pca_diversity")


def diversity_metrics(grasps) -> dict[str, float]:
    """All diversity numbers (:data:`DIVERSITY_KEYS`) of one object's
    :class:`~dgtr.grasp.GraspBatch`; all 0 for an empty batch."""
    t = grasps.translation.detach().double().cpu().numpy()
    R = grasps.rotation.detach().double().cpu().numpy()
    q = grasps.joints.detach().double().cpu().numpy()
    return {"delta_t": delta_t(t), "delta_r": delta_r(R), "delta_q": delta_q(q),
            "joint_std": joint_std(q), "pca_diversity": pca_diversity(q)}
