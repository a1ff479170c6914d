"""What every learned baseline shares: the object encoder, the grasp vector, the hand losses.

**The method side** (:class:`Baseline`): the one adapter of every learned method
(:class:`dgtr.learning.adapter.LearnedMethod`), with the baselines' ``n_grasps`` option and
their shipped checkpoints in ``baselines/weights/<name>``.

**The encoder** is the shared PointNet++ (:class:`dgtr.learning.pointnet2.PointNet2Encoder`,
DGTR's) in one of two sizes (:data:`ENCODERS`):

- ``"cpu"`` (the default): the shipped DGTR checkpoint's CPU configuration
  (``dgtr/model/configs/mini_cpu.toml``): 1,024 input points, set-abstraction centroids
  256/128/64, k 32/16/8. Every baseline table of this project uses it, so the comparison
  with DGTR is at one encoder size.
- ``"paper"``: DGTR's paper configuration, 4,096 points, centroids 1024/512/128.
- ``"tiny"``: 128 points, centroids 32/16/8, k 8/4/4: for the tests only.

:class:`ObjectEncoder` returns the encoder's ``M`` point features and their max-pool
(a global code, ``(B, 256)``): the generative baselines condition on the global code,
SceneDiffuser's denoiser attends to the point features.

**The grasp vector** (:class:`GraspCodec`): a grasp as 31 numbers, each of order 1::

    x = [ t / 0.22 (3) | first two columns of R (6) | 2 (q - lower) / (upper - lower) - 1 (22) ]

(translation over DGTR's per-axis range, the 6-D rotation of Zhou et al., the joints
mapped onto ``[-1, 1]`` over their limits). Decoding orthonormalises the rotation and
clamps the joints into their limits, so a decoded grasp is always valid.

**The hand losses** (:func:`hand_losses`) are DGTR's, on the same hand model: surface-point
distance to a ground-truth hand, object penetration (squared depth of the object's points
inside the hand, :func:`dgtr.hand.penetration.penetration_energy`), self-penetration, and
the contact-distance term of SMPT.
"""
from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from dgtr.geometry.rotations import matrix_to_rot6d, rot6d_to_matrix
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import clamp_joints, denormalize_joints, normalize_joints
from dgtr.learning.adapter import LearnedMethod
from dgtr.learning.blocks import mlp  # noqa: F401  (re-exported: the baselines' MLPs are DGTR's)
from dgtr.learning.method import MethodError

__all__ = ["Baseline", "WEIGHTS_DIR", "ENCODERS", "ObjectEncoder", "GraspCodec", "GRASP_DIM", "TRANSLATION_RANGE", "hand_losses",
           "contact_distance", "mlp"]

#: where the shipped baseline checkpoints live (baselines/weights/<name>/)
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


class Baseline(LearnedMethod):
    """A learned baseline: :class:`LearnedMethod` with ``n_grasps`` (grasps per
    observation, default 16) and its shipped checkpoint in ``baselines/weights/<name>``."""

    def __init__(self, *, checkpoint: str | Path | None = None, device: str = "cpu", n_grasps: int = 16) -> None:
        if not isinstance(n_grasps, int) or isinstance(n_grasps, bool) or n_grasps < 1:
            raise MethodError(f"n_grasps: expected a positive integer, got {n_grasps!r}")
        self.n_grasps = n_grasps
        self.shipped_checkpoint = WEIGHTS_DIR / self.name
        super().__init__(checkpoint=checkpoint, device=device)


#: encoder name -> (input points, set-abstraction centroids, k)
ENCODERS = {"cpu": (1024, (256, 128, 64), (32, 16, 8)), "paper": (4096, (1024, 512, 128), (32, 16, 8)),
            "tiny": (128, (32, 16, 8), (8, 4, 4))}
GRASP_DIM = 31
#: metres per axis; DGTR's translation head's range (DGTRConfig.translation_range)
TRANSLATION_RANGE = 0.22
#: metres: DGTR's contact threshold (dgtr.model.criterion.CONTACT_THRESHOLD)
CONTACT_THRESHOLD = 0.02


class ObjectEncoder(nn.Module):
    """DGTR's PointNet++ (:data:`ENCODERS` ``[name]``) with a max-pooled global code.

    ``points (B, P, 3)`` (``P >= n_points``; metres, object frame at scale) ->
    ``(xyz (B, M, 3), features (B, M, width), code (B, width))``.
    """

    def __init__(self, name: str = "cpu", width: int = 256):
        super().__init__()
        from dgtr.learning.pointnet2 import PointNet2Encoder

        if name not in ENCODERS:
            raise ValueError(f"encoder: {name!r}, expected one of {sorted(ENCODERS)}")
        self.n_points, centroids, k = ENCODERS[name]
        self.width = width
        self.net = PointNet2Encoder(n_centroids=centroids, k=k, out_channels=width)

    def forward(self, points: torch.Tensor):
        xyz, feats = self.net(points)
        return xyz, feats, feats.max(dim=1).values


class GraspCodec:
    """Grasps <-> the 31-D vector of the module doc (stateless)."""

    dim = GRASP_DIM

    @staticmethod
    def encode(translation: torch.Tensor, rotation: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """``(..., 3)``, ``(..., 3, 3)``, ``(..., 22)`` -> ``(..., 31)``."""
        return torch.cat([translation / TRANSLATION_RANGE, matrix_to_rot6d(rotation),
                          2 * normalize_joints(joints) - 1], dim=-1)

    @staticmethod
    def bound(y: torch.Tensor) -> torch.Tensor:
        """A network's raw ``(..., 31)`` output -> a grasp vector whose translation and
        joints lie in ``[-1, 1]`` (``tanh``; the 6-D rotation is left free)."""
        return torch.cat([torch.tanh(y[..., :3]), y[..., 3:9], torch.tanh(y[..., 9:])], dim=-1)

    @staticmethod
    def decode_parts(x: torch.Tensor, *, clamp: bool = True):
        """``(..., 31)`` -> ``(translation, rotation, joints)``; joints clamped to limits
        when ``clamp`` (a differentiable clamp: the gradient is zero outside)."""
        t = x[..., :3] * TRANSLATION_RANGE
        R = rot6d_to_matrix(x[..., 3:9])
        q = denormalize_joints((x[..., 9:] + 1) / 2)
        return t, R, clamp_joints(q) if clamp else q

    @classmethod
    def decode(cls, x: torch.Tensor, scale) -> GraspBatch:
        """``(G, 31)`` -> a :class:`GraspBatch` of ``G`` valid grasps at ``scale``."""
        t, R, q = cls.decode_parts(x)
        s = torch.as_tensor(scale, dtype=x.dtype, device=x.device).reshape(-1).expand(len(x)).clone()
        return GraspBatch(t, R, q, s)


def contact_distance(hand, T: torch.Tensor, points: torch.Tensor,
                     threshold: float = CONTACT_THRESHOLD) -> torch.Tensor:
    """DGTR's SMPT distance term: ``(B,)`` mean over the hand's 140 contact candidates of
    ``d [d < threshold]``, ``d`` the distance to the nearest object point. ``T (B, L, 4, 4)``,
    ``points (B, P, 3)``."""
    from dgtr.model.tta import nearest_cloud_distance

    d = nearest_cloud_distance(hand.contact_candidates(T), points)  # (B, 140)
    return (d * (d.detach() < threshold)).mean(-1)


def hand_losses(hand, pred: GraspBatch, points: torch.Tensor, *, target: GraspBatch | None = None,
                which=("surface", "penetration", "self_penetration", "distance")) -> dict[str, torch.Tensor]:
    """Per-grasp ``(B,)`` losses of ``pred`` on the object ``points (B, P, 3)``:

    - ``surface``: mean squared distance between corresponding surface points of ``pred``
      and ``target`` (square metres; the ShadowHand's points correspond one to one, as
      MANO's vertices do in GraspTTA's reconstruction loss);
    - ``penetration``: squared depth of the object's points inside the hand, summed;
    - ``self_penetration``: :meth:`HandModel.self_penetration_energy`;
    - ``distance``: :func:`contact_distance`.
    """
    from dgtr.hand.penetration import penetration_energy

    T = hand.link_poses(pred)
    out = {}
    if "surface" in which and target is not None:
        S, S_gt = hand.surface_points(T), hand.surface_points(hand.link_poses(target))
        out["surface"] = (S - S_gt).square().sum(-1).mean(-1)
    if "penetration" in which:
        out["penetration"] = penetration_energy(hand, T, points, exponent=2)
    if "self_penetration" in which:
        out["self_penetration"] = hand.self_penetration_energy(T)
    if "distance" in which:
        out["distance"] = contact_distance(hand, T, points)
    return out


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """``t (B,)`` -> ``(B, dim)`` sinusoidal embedding (Transformer / DDPM)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    a = t.float()[:, None] * freqs[None]
    return torch.cat([a.sin(), a.cos()], dim=-1)
