"""DDG (Liu et al., RA-L 2020, "Deep Differentiable Grasp Planner for High-DOF Grippers"):
one grasp per object from one forward pass, trained with a differentiable grasp-quality
loss, penetration, and consistency with the nearest ground-truth grasp.

    bench train ddg --out runs/ddg                  # this project's trainer
    bench run --dataset mini:test --methods ddg      # the shipped checkpoint

**Model**: the shared PointNet++ (:class:`~baselines.common.ObjectEncoder`) -> global code ->
MLP (256-256) -> the 31-D grasp vector (:class:`~baselines.common.GraspCodec`), translation
and joints through ``tanh`` (inside their ranges), the 6-D rotation unconstrained.

**Loss** (per object, one prediction):

- ``consistency``: squared distance in the grasp vector to the *nearest* of the object's
  ground-truth grasps (DDG's consistency term: one prediction cannot match all of a
  multi-modal set, so it is pulled to the closest mode), plus ``surface``: the squared
  distance of corresponding hand surface points to that grasp;
- ``quality``: a differentiable force-closure proxy, DexGraspNet's
  ``|| sum_i [n_i ; x_i x n_i] ||^2`` over the ``n_contacts`` contact candidates nearest the
  object (``x_i`` on the hand, ``n_i`` the object's outward normal at the nearest point),
  and ``contact``: their distance to the object (the contacts must touch);
- ``penetration`` (squared depth of object points in the hand) and ``self_penetration``.

Deviations, and why: DDG takes multi-view depth images and uses a Q1 lower bound; here the
input is the complete point cloud every method of the table gets, and the quality term is
the force-closure proxy this project's synthesis already uses (Q1 itself is not smooth).
One grasp by design: the paper's δ is 6.25 = 1/16 of the grasps (``n_grasps`` copies of
the one grasp are returned when more are asked for, so per-grasp rates compare; by
default one).
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn

from baselines.common import Baseline, GraspCodec, ObjectEncoder, hand_losses, mlp
from baselines.recipe import BaselineRecipe
from dgtr.learning.config import MethodConfig
from dgtr.grasp import GraspBatch

__all__ = ["DDG", "DDGRecipe", "DDGMethod"]


@dataclasses.dataclass(frozen=True)
class DDGConfig:
    encoder: str = "cpu"
    width: int = 256
    hidden: int = 256


@dataclasses.dataclass(frozen=True)
class DDGLoss:
    consistency: float = 1.0
    surface: float = 100.0
    quality: float = 0.1
    contact: float = 10.0
    penetration: float = 50.0
    self_penetration: float = 10.0
    n_contacts: int = 4


class DDG(nn.Module):
    """``points (B, P, 3)`` -> ``x (B, 31)`` (the grasp vector)."""

    def __init__(self, config: DDGConfig = DDGConfig()):
        super().__init__()
        self.encoder = ObjectEncoder(config.encoder, config.width)
        self.head = mlp([config.width, config.hidden, config.hidden, 31])

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        y = self.head(self.encoder(points)[2])
        return GraspCodec.bound(y)


def force_closure_terms(hand, T: torch.Tensor, points: torch.Tensor, normals: torch.Tensor, n_contacts: int):
    """``(quality (B,), contact (B,))``: the force-closure proxy and the summed distance of
    the ``n_contacts`` contact candidates nearest the object (see the module doc)."""
    from dgtr.synthesis.energy import force_closure_energy

    c = hand.contact_candidates(T)  # (B, 140, 3)
    with torch.no_grad():
        dist, idx = torch.cdist(c.detach(), points).min(-1)  # (B, 140)
        pick = dist.topk(n_contacts, dim=1, largest=False).indices  # (B, k)
        near = idx.gather(1, pick)
    x = c.gather(1, pick[..., None].expand(-1, -1, 3))
    p = points.gather(1, near[..., None].expand(-1, -1, 3))
    n = normals.gather(1, near[..., None].expand(-1, -1, 3))
    return force_closure_energy(x, n), (x - p).norm(dim=-1).sum(-1)


class DDGRecipe(BaselineRecipe):
    ModelConfig, LossConfig = DDGConfig, DDGLoss
    train_defaults = dict(steps=600, batch_size=16, grasps_per_object=1)

    def build(self, model_config) -> DDG:
        return DDG(model_config)

    def batch_losses(self, model, batch, config: MethodConfig, hand, generator):
        w = config.loss
        x = model(batch["points"])  # (B, 31)
        # the nearest ground-truth grasp of each object, in the grasp vector
        near_t, near_R, near_q, cons = [], [], [], []
        for b, gt in enumerate(batch["all"]):
            xg = GraspCodec.encode(gt["translation"], gt["rotation"], gt["joints"])  # (G, 31)
            d = (x[b] - xg).square().mean(-1)  # (G,)
            j = int(d.detach().argmin())
            cons.append(d[j])
            near_t.append(gt["translation"][j]), near_R.append(gt["rotation"][j]), near_q.append(gt["joints"][j])
        t, R, q = GraspCodec.decode_parts(x, clamp=False)
        pred = GraspBatch(t, R, q, batch["scale"])
        target = GraspBatch(torch.stack(near_t), torch.stack(near_R), torch.stack(near_q), batch["scale"])
        h = hand_losses(hand, pred, batch["points"], target=target, which=("surface", "penetration",
                                                                          "self_penetration"))
        quality, contact = force_closure_terms(hand, hand.link_poses(pred), batch["points"], batch["normals"],
                                               w.n_contacts)
        terms = dict(consistency=torch.stack(cons).mean(), surface=h["surface"].mean(), quality=quality.mean(),
                     contact=contact.mean(), penetration=h["penetration"].mean(),
                     self_penetration=h["self_penetration"].mean())
        terms["loss"] = sum(getattr(w, k) * v for k, v in terms.items())
        return terms


class DDGMethod(Baseline):
    """DDG (see the module doc). Options: ``checkpoint``, ``device``, ``n_grasps``
    (default 1: one grasp by design)."""

    recipe = DDGRecipe()

    def __init__(self, *, checkpoint=None, device: str = "cpu", n_grasps: int = 1) -> None:
        super().__init__(checkpoint=checkpoint, device=device, n_grasps=n_grasps)

    def sample(self, clouds, scales, observations, generator):
        x = self.model(clouds)  # (B, 31): deterministic
        return [GraspCodec.decode(x[b:b + 1].expand(self.n_grasps, -1), s) for b, s in enumerate(scales)]
