"""Pen and the ratios built on it (DGTR's protocol).

- **Pen**: the maximum penetration depth of 4,096 object surface points (farthest-point
  sampled) into the hand, per grasp, in cm (0 if no point is inside the hand).
- **eta_np**: % of grasps with Pen < 0.5 cm.
- **eta_tb**: % of grasps with Q1 > 0 (torque balance; see :mod:`sim_eval.metrics.q1`).
"""
from __future__ import annotations

import numpy as np
import torch

from dgtr.data.inspect import penetration_and_contacts

__all__ = ["penetration_cm", "eta_np", "eta_tb", "PEN_POINTS", "NON_PENETRATION_CM"]

PEN_POINTS = 4096
NON_PENETRATION_CM = 0.5


def penetration_cm(hand, obj, grasps, *, object_points: torch.Tensor | None = None) -> np.ndarray:
    """``(B,)`` Pen in cm. ``object_points (P, 3)``: normalised surface points (default: 4,096 FPS)."""
    if object_points is None:
        object_points, _ = obj.surface_points(PEN_POINTS)
    pen_m, _ = penetration_and_contacts(hand, grasps, object_points)
    return pen_m.double().cpu().numpy() * 100.0


def eta_np(pen_cm: np.ndarray) -> float:
    """% of grasps with Pen < 0.5 cm."""
    pen_cm = np.asarray(pen_cm)
    return float(100.0 * (pen_cm < NON_PENETRATION_CM).mean()) if len(pen_cm) else float("nan")


def eta_tb(q1: np.ndarray) -> float:
    """% of grasps with Q1 > 0."""
    q1 = np.asarray(q1)
    return float(100.0 * (q1 > 0).mean()) if len(q1) else float("nan")
