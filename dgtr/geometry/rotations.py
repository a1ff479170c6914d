"""Rotation conversions, batched over any leading shape, in torch.

Conventions (each one is a fact the rest of the project relies on):

- Quaternions are ``wxyz`` with unit norm; ``q`` and ``-q`` are the same rotation.
  :func:`matrix_to_quaternion` returns the representative with ``w >= 0``.
- Rotation matrices act on column vectors: ``p_world = R_world_local @ p_local``.
- Axis-angle is a 3-vector ``axis * angle`` with ``angle`` in ``[0, pi]``.
- Euler angles are DexGraspNet's ``WRJRx, WRJRy, WRJRz``: static (extrinsic) axes
  applied x, then y, then z, i.e. ``R = Rz(ez) @ Ry(ey) @ Rx(ex)``.
- 6D is Zhou et al.'s continuous representation: the first two *columns* of ``R``,
  concatenated ``(r00, r10, r20, r01, r11, r21)``; back by Gram-Schmidt.

Shapes: ``(..., 4)`` quaternions, ``(..., 3, 3)`` matrices, ``(..., 3)`` axis-angle and
Euler, ``(..., 6)`` 6D.
"""
from __future__ import annotations

import torch

__all__ = [
    "random_rotations",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "axis_angle_to_quaternion",
    "quaternion_to_axis_angle",
    "euler_xyz_to_matrix",
    "matrix_to_euler_xyz",
    "rot6d_to_matrix",
    "matrix_to_rot6d",
]


def quaternion_to_matrix(q_wxyz: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` wxyz (normalised here) -> ``(..., 3, 3)``."""
    q = q_wxyz / q_wxyz.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` -> ``(..., 4)`` wxyz with ``w >= 0``.

    Shepperd's method: of the four candidate formulas, use the one whose
    denominator is largest, so the result is stable for every rotation.
    """
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # four candidate |4 q_i^2| values
    t = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1)  # (..., 4)
    best = t.argmax(dim=-1, keepdim=True)  # (..., 1)
    s = torch.sqrt(t.clamp_min(1e-12)) * 2  # (..., 4): 4 * |q_i|
    cand_w = torch.stack([s[..., 0] / 4,
                          (m[..., 2, 1] - m[..., 1, 2]) / s[..., 1],
                          (m[..., 0, 2] - m[..., 2, 0]) / s[..., 2],
                          (m[..., 1, 0] - m[..., 0, 1]) / s[..., 3]], dim=-1)
    cand_x = torch.stack([(m[..., 2, 1] - m[..., 1, 2]) / s[..., 0],
                          s[..., 1] / 4,
                          (m[..., 0, 1] + m[..., 1, 0]) / s[..., 2],
                          (m[..., 0, 2] + m[..., 2, 0]) / s[..., 3]], dim=-1)
    cand_y = torch.stack([(m[..., 0, 2] - m[..., 2, 0]) / s[..., 0],
                          (m[..., 0, 1] + m[..., 1, 0]) / s[..., 1],
                          s[..., 2] / 4,
                          (m[..., 1, 2] + m[..., 2, 1]) / s[..., 3]], dim=-1)
    cand_z = torch.stack([(m[..., 1, 0] - m[..., 0, 1]) / s[..., 0],
                          (m[..., 0, 2] + m[..., 2, 0]) / s[..., 1],
                          (m[..., 1, 2] + m[..., 2, 1]) / s[..., 2],
                          s[..., 3] / 4], dim=-1)
    q = torch.stack([c.gather(-1, best).squeeze(-1) for c in (cand_w, cand_x, cand_y, cand_z)], dim=-1)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` -> ``(..., 3, 3)`` by Rodrigues' formula (stable near zero)."""
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)  # (..., 1)
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-8
    # sin(t)/t and (1 - cos t)/t^2 with Taylor fallbacks
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    x, y, z = axis_angle.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(axis_angle.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand_as(K)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


def quaternion_to_axis_angle(q_wxyz: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` -> ``(..., 3)``, angle in ``[0, pi]``."""
    q = q_wxyz / q_wxyz.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    xyz = q[..., 1:]
    sin_half = xyz.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, q[..., :1])  # (..., 1)
    small = sin_half < 1e-8
    scale = torch.where(small, 2 / q[..., :1], angle / sin_half.clamp_min(1e-12))
    return xyz * scale


def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` -> ``(..., 4)`` wxyz."""
    angle = axis_angle.norm(dim=-1, keepdim=True)
    half = angle / 2
    small = angle < 1e-8
    k = torch.where(small, 0.5 - angle * angle / 48, torch.sin(half) / angle.clamp_min(1e-12))
    q = torch.cat([torch.cos(half), axis_angle * k], dim=-1)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` -> ``(..., 3)`` (via the quaternion, stable at 0 and pi)."""
    return quaternion_to_axis_angle(matrix_to_quaternion(R))


def _rot_x(a: torch.Tensor) -> torch.Tensor:
    c, s, o, z = torch.cos(a), torch.sin(a), torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(a.shape + (3, 3))


def _rot_y(a: torch.Tensor) -> torch.Tensor:
    c, s, o, z = torch.cos(a), torch.sin(a), torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(a.shape + (3, 3))


def _rot_z(a: torch.Tensor) -> torch.Tensor:
    c, s, o, z = torch.cos(a), torch.sin(a), torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def euler_xyz_to_matrix(euler: torch.Tensor) -> torch.Tensor:
    """DexGraspNet ``(WRJRx, WRJRy, WRJRz)`` ``(..., 3)`` -> ``Rz @ Ry @ Rx`` ``(..., 3, 3)``."""
    ex, ey, ez = euler.unbind(-1)
    return _rot_z(ez) @ _rot_y(ey) @ _rot_x(ex)


def matrix_to_euler_xyz(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`euler_xyz_to_matrix`: ``(..., 3, 3)`` -> ``(..., 3)``.

    ``ey`` in ``[-pi/2, pi/2]``, ``ex, ez`` in ``(-pi, pi]``. At gimbal lock
    (``|ey| = pi/2``) ``ex`` is set to 0 and ``ez`` carries the whole yaw.
    """
    # R = Rz Ry Rx: R[2,0] = -sin(ey), R[2,1] = cos(ey) sin(ex), R[2,2] = cos(ey) cos(ex),
    # R[1,0] = sin(ez) cos(ey), R[0,0] = cos(ez) cos(ey).
    cy = torch.sqrt(R[..., 0, 0] ** 2 + R[..., 1, 0] ** 2)
    ey = torch.atan2(-R[..., 2, 0], cy)  # atan2, not asin: exact near the lock
    locked = cy < 1e-12
    ex = torch.where(locked, torch.zeros_like(ey), torch.atan2(R[..., 2, 1], R[..., 2, 2]))
    ez_free = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    # locked: R[0,1] = -sin(ez) (ey=+pi/2 with ex=0) and R[1,1] = cos(ez)
    ez_locked = torch.atan2(-R[..., 0, 1], R[..., 1, 1])
    ez = torch.where(locked, ez_locked, ez_free)
    return torch.stack([ex, ey, ez], dim=-1)


def rot6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` (first two columns) -> ``(..., 3, 3)`` by Gram-Schmidt."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` -> ``(..., 6)``: columns 0 and 1, concatenated."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def random_rotations(n: int, generator: torch.Generator | None = None, *, dtype=torch.float64,
                     device=None) -> torch.Tensor:
    """``(n, 3, 3)`` Haar-uniform random rotations (normalised Gaussian quaternions), drawn
    in float64 from ``generator`` and then cast to ``dtype`` on ``device`` (so a seed gives
    the same rotations whatever the dtype asked for)."""
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True)).to(dtype=dtype, device=device)
