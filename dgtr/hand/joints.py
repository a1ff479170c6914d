"""ShadowHand joint names and limits, in DexGraspNet order.

The names are the OpenAI ShadowHand MJCF's (``robot0:FFJ3`` ... ``robot0:THJ0``),
which are exactly DexGraspNet's ``qpos`` keys. They are zero-based: ``robot0:FFJ3``
is Shadow's own FFJ4 (knuckle abduction), ``robot0:FFJ0`` the distal joint.

Limits are read from the MJCF (:func:`joint_limits`) and pinned in a test against the
values below, which are the MJCF's ``range`` attributes.
"""
from __future__ import annotations

import torch

__all__ = ["JOINT_NAMES", "NUM_JOINTS", "JOINT_LOWER", "JOINT_UPPER", "joint_limits",
           "clamp_joints", "normalize_joints", "denormalize_joints"]

_FINGERS = ("FF", "MF", "RF")
JOINT_NAMES: tuple[str, ...] = tuple(
    [f"robot0:{f}J{i}" for f in _FINGERS for i in (3, 2, 1, 0)]
    + [f"robot0:LFJ{i}" for i in (4, 3, 2, 1, 0)]
    + [f"robot0:THJ{i}" for i in (4, 3, 2, 1, 0)]
)
NUM_JOINTS = len(JOINT_NAMES)  # 22

_FINGER_LO, _FINGER_HI = (-0.349, 0.0, 0.0, 0.0), (0.349, 1.571, 1.571, 1.571)
JOINT_LOWER: tuple[float, ...] = (
    _FINGER_LO * 3 + (0.0,) + _FINGER_LO + (-1.047, 0.0, -0.209, -0.524, -1.571)
)
JOINT_UPPER: tuple[float, ...] = (
    _FINGER_HI * 3 + (0.785,) + _FINGER_HI + (1.047, 1.222, 0.209, 0.524, 0.0)
)


def joint_limits(*, dtype: torch.dtype = torch.float32,
                 device: torch.device | str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(lower, upper)``, each ``(22,)`` radians, in :data:`JOINT_NAMES` order."""
    return (torch.tensor(JOINT_LOWER, dtype=dtype, device=device),
            torch.tensor(JOINT_UPPER, dtype=dtype, device=device))


def clamp_joints(joints: torch.Tensor) -> torch.Tensor:
    """``joints (..., 22)`` radians -> the same shape, clamped into :func:`joint_limits`.

    The one joint clamp of the project (grasp validation, the judge's squeeze, the
    synthesis initialisation)."""
    lo, hi = joint_limits(dtype=joints.dtype, device=joints.device)
    return torch.maximum(torch.minimum(joints, hi), lo)


def normalize_joints(joints: torch.Tensor) -> torch.Tensor:
    """``(..., 22)`` radians -> ``(..., 22)`` in ``[0, 1]`` over the joint limits."""
    lo, hi = joint_limits(dtype=joints.dtype, device=joints.device)
    return (joints - lo) / (hi - lo)


def denormalize_joints(unit: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalize_joints`."""
    lo, hi = joint_limits(dtype=unit.dtype, device=unit.device)
    return lo + unit * (hi - lo)
