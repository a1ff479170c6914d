"""The hand's collision geometry: the MJCF's ``C_*`` capsules and boxes.

DexGraspNet and DGTR use exactly these primitives for the hand's surface points,
contact candidates and penetration terms; the physics scene collides the same ones.

Primitive frames: a capsule's axis is its local ``z``, from ``-half_length`` to
``+half_length``, with ``radius``; a box has ``half_extents``. ``T_link_geom`` places
each primitive in its link's frame.

Signed distances here are **positive inside** (penetration depth), negative outside.
"""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import torch

__all__ = ["HandPrimitives", "capsule_signed_distance", "box_signed_distance",
           "sample_primitive_surface"]

CAPSULE, BOX = 0, 1


@dataclasses.dataclass(frozen=True)
class HandPrimitives:
    """Collision primitives of the hand, parsed once from the compiled MJCF.

    Attributes (``G`` primitives):
        names: ``G`` geom names (``robot0:C_ffdistal`` ...).
        link: ``(G,)`` int, index into the owning link list.
        kind: ``(G,)`` int, :data:`CAPSULE` or :data:`BOX`.
        T_link_geom: ``(G, 4, 4)`` float64.
        size: ``(G, 3)``: capsule ``(radius, half_length, 0)``; box half extents.
    """

    names: tuple[str, ...]
    link: np.ndarray
    kind: np.ndarray
    T_link_geom: np.ndarray
    size: np.ndarray

    @classmethod
    def from_model(cls, model: mujoco.MjModel, link_names: tuple[str, ...]) -> "HandPrimitives":
        names, link, kind, T, size = [], [], [], [], []
        for g in range(model.ngeom):
            name = model.geom(g).name
            if not name.startswith("robot0:C_"):
                continue
            gtype = int(model.geom_type[g])
            if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
                kind.append(CAPSULE)
                size.append([model.geom_size[g, 0], model.geom_size[g, 1], 0.0])
            elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
                kind.append(BOX)
                size.append(list(model.geom_size[g]))
            else:
                raise ValueError(f"{name}: unsupported collision geom type {gtype}")
            names.append(name)
            link.append(link_names.index(model.body(model.geom_bodyid[g]).name))
            Tg = np.eye(4)
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, model.geom_quat[g])
            Tg[:3, :3] = mat.reshape(3, 3)
            Tg[:3, 3] = model.geom_pos[g]
            T.append(Tg)
        return cls(tuple(names), np.array(link), np.array(kind), np.stack(T), np.array(size, dtype=np.float64))

    def __len__(self) -> int:
        return len(self.names)

    def areas(self) -> np.ndarray:
        """``(G,)`` surface area of each primitive, m^2."""
        r, h = self.size[:, 0], self.size[:, 1]
        cap = 4 * math.pi * r * h + 4 * math.pi * r * r
        a, b, c = self.size[:, 0], self.size[:, 1], self.size[:, 2]
        box = 8 * (a * b + b * c + a * c)
        return np.where(self.kind == CAPSULE, cap, box)


def capsule_signed_distance(p_geom: torch.Tensor, radius: torch.Tensor, half_length: torch.Tensor) -> torch.Tensor:
    """``p_geom (..., 3)`` in the capsule frame -> ``(...)`` signed distance, positive inside.

    ``radius`` and ``half_length`` broadcast against ``p_geom[..., 0]``.
    """
    half_length = torch.as_tensor(half_length, dtype=p_geom.dtype, device=p_geom.device)
    z = torch.maximum(torch.minimum(p_geom[..., 2], half_length), -half_length)
    dx, dy, dz = p_geom[..., 0], p_geom[..., 1], p_geom[..., 2] - z
    return radius - torch.sqrt(dx * dx + dy * dy + dz * dz + 1e-30)  # eps keeps the gradient finite at 0


def box_signed_distance(p_geom: torch.Tensor, half_extents: torch.Tensor) -> torch.Tensor:
    """``p_geom (..., 3)`` in the box frame, ``half_extents (..., 3)`` -> ``(...)``, positive inside."""
    q = p_geom.abs() - half_extents  # (..., 3)
    outside = torch.sqrt((q.clamp_min(0) ** 2).sum(-1) + 1e-30)
    inside = q.amax(dim=-1).clamp_max(0)
    return -(torch.where(q.amax(dim=-1) > 0, outside, inside))


def sample_primitive_surface(kind: int, size: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform by area on one primitive's surface, ``(n, 3)`` in its frame."""
    if kind == CAPSULE:
        r, h = float(size[0]), float(size[1])
        side, cap = 4 * math.pi * r * h, 4 * math.pi * r * r
        on_side = rng.random(n) < side / (side + cap)
        theta = rng.uniform(0, 2 * math.pi, n)
        pts = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(-h, h, n)], axis=1)
        sph = rng.normal(size=(n, 3))
        sph = r * sph / np.linalg.norm(sph, axis=1, keepdims=True)
        sph[:, 2] += np.where(sph[:, 2] >= 0, h, -h)
        return np.where(on_side[:, None], pts, sph)
    a = np.asarray(size, dtype=np.float64)
    face_area = np.array([a[1] * a[2], a[0] * a[2], a[0] * a[1]]).repeat(2)  # +-x, +-y, +-z
    face = rng.choice(6, size=n, p=face_area / face_area.sum())
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    pts = rng.uniform(-1, 1, size=(n, 3)) * a
    pts[np.arange(n), axis] = sign * a[axis]
    return pts
