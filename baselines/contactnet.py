"""ContactNet: object points + a hand -> the contact map a good grasp would make; and the
contact-consistency test-time adaptation that GraspTTA and UniDexGrasp both run on it.

**The contact map** (GraspTTA, Jiang et al. 2021): for each object point, with ``d`` its
distance to the nearest hand surface point, ``c(d) = 1 - 2 (sigmoid(100 d) - 0.5)``:
1 on the hand, 0.5 at 1.1 cm, about 0.02 at 5 cm (:func:`contact_map`).

**The network** (:class:`ContactNet`): a per-object-point MLP over ``[xyz, the offset to
the hand's nearest surface point and its length, the object's global code (the shared
PointNet++), the hand's global code (a PointNet over its surface points)]`` -> one logit
per object point; ``sigmoid`` gives the predicted map.

**Training** (``bench train contactnet``): the input hand is a ground-truth grasp,
perturbed with probability ``perturb_prob`` (translation ``N(0, sigma_t)`` per axis,
rotation by an axis-angle ``N(0, sigma_r)``, joints ``N(0, sigma_q)``); the target is the
*unperturbed* grasp's map; loss: mean squared error. Deviation from GraspTTA, which
trains on ground-truth hands only: there the network's input already is the target
hand, so it learns the geometric map; perturbing the input teaches it the map of the
good grasp near a near-miss one, which is what test-time adaptation asks of it.

**Test-time adaptation** (:func:`contact_tta`): the hand (translation, 6-D rotation,
joints) is optimised with Adam so that its geometric contact map agrees with ContactNet's
prediction for it (the prediction is recomputed every step and held fixed within it),
plus object penetration, self-penetration and joint limits.
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn

from baselines.common import ObjectEncoder, mlp
from baselines.recipe import BaselineRecipe
from dgtr.learning.config import MethodConfig
from dgtr.grasp import GraspBatch

__all__ = ["ContactNet", "ContactNetRecipe", "contact_map", "contact_tta", "ContactTTAConfig", "load_contactnet",
           "SHIPPED_CONTACTNET"]

from pathlib import Path

SHIPPED_CONTACTNET = Path(__file__).resolve().parent / "weights" / "contactnet"


def contact_map(distance: torch.Tensor) -> torch.Tensor:
    """GraspTTA's map ``1 - 2 (sigmoid(100 d) - 0.5)`` of distances ``d`` (metres)."""
    return 1 - 2 * (torch.sigmoid(100 * distance) - 0.5)


def nearest_offsets(points: torch.Tensor, hand_points: torch.Tensor) -> torch.Tensor:
    """``points (B, P, 3)``, ``hand_points (B, H, 3)`` -> ``(B, P, 3)`` offset to each
    point's nearest hand point (differentiable in both: the argmin is held fixed)."""
    with torch.no_grad():
        idx = torch.cdist(points.detach(), hand_points.detach()).argmin(-1)  # (B, P)
    return hand_points.gather(1, idx[..., None].expand(-1, -1, 3)) - points


@dataclasses.dataclass(frozen=True)
class ContactNetConfig:
    encoder: str = "cpu"
    width: int = 256
    hand_width: int = 128
    hidden: int = 128


@dataclasses.dataclass(frozen=True)
class ContactNetLoss:
    perturb_prob: float = 0.75
    sigma_t: float = 0.01
    sigma_r: float = 0.1
    sigma_q: float = 0.1


class ContactNet(nn.Module):
    """``forward(points (B, P, 3), hand_points (B, H, 3), code=None, offsets=None) -> logits
    (B, P)``; ``code``: the object's global code from :meth:`encode` (computed when
    ``None``; the test-time loop computes it once); ``offsets``: :func:`nearest_offsets` of
    the two when the caller has them."""

    def __init__(self, config: ContactNetConfig = ContactNetConfig()):
        super().__init__()
        self.config = config
        self.encoder = ObjectEncoder(config.encoder, config.width)
        self.hand_net = mlp([3, 64, config.hand_width], final_activation=True)
        self.point_net = mlp([7, 64, 64], final_activation=True)
        self.head = mlp([64 + config.width + config.hand_width, config.hidden, config.hidden, 1])

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        return self.encoder(points)[2]

    def forward(self, points: torch.Tensor, hand_points: torch.Tensor, code: torch.Tensor | None = None,
                offsets: torch.Tensor | None = None):
        if code is None:
            code = self.encode(points)
        off = nearest_offsets(points, hand_points) if offsets is None else offsets
        local = self.point_net(torch.cat([points, off, off.norm(dim=-1, keepdim=True)], dim=-1))  # (B, P, 64)
        centre = points.mean(1, keepdim=True)
        hand = self.hand_net(hand_points - centre).max(dim=1).values  # (B, hand_width)
        # the head's first layer on [local, code, hand], with the per-grasp part computed once per
        # grasp instead of once per point (the same function as the concatenation, 3x cheaper)
        first, W = self.head[0], self.head[0].weight
        w = self.config.width
        per_grasp = code @ W[:, 64:64 + w].T + hand @ W[:, 64 + w:].T + first.bias  # (B, hidden)
        h = local @ W[:, :64].T + per_grasp[:, None]
        return self.head[1:](h).squeeze(-1)


def perturb(t: torch.Tensor, R: torch.Tensor, q: torch.Tensor, loss: ContactNetLoss, g: torch.Generator):
    """Randomly perturbed copies of grasps ``(N, 3)``, ``(N, 3, 3)``, ``(N, 22)`` (each
    with probability ``perturb_prob``)."""
    from dgtr.geometry.rotations import axis_angle_to_matrix
    from dgtr.hand.joints import clamp_joints

    N = len(t)
    on = (torch.rand(N, 1, generator=g) < loss.perturb_prob).to(t)
    dt = torch.randn(N, 3, generator=g).to(t) * loss.sigma_t * on
    dR = axis_angle_to_matrix(torch.randn(N, 3, generator=g).to(t) * loss.sigma_r * on)
    dq = torch.randn(N, 22, generator=g).to(t) * loss.sigma_q * on
    return t + dt, dR @ R, clamp_joints(q + dq)


class ContactNetRecipe(BaselineRecipe):
    checkpoint_name = "contactnet"
    ModelConfig, LossConfig = ContactNetConfig, ContactNetLoss
    train_defaults = dict(steps=600, batch_size=8, grasps_per_object=2)

    def build(self, model_config) -> ContactNet:
        return ContactNet(model_config)

    def batch_losses(self, model, batch, config: MethodConfig, hand, generator):
        B, K = batch["translation"].shape[:2]
        t, R, q = (batch[k].flatten(0, 1) for k in ("translation", "rotation", "joints"))
        scale = batch["scale"].repeat_interleave(K)
        points = batch["points"].repeat_interleave(K, dim=0)  # (BK, P, 3)
        with torch.no_grad():
            gt = hand.surface_points(hand.link_poses(GraspBatch(t, R, q, scale)))
            target = contact_map(nearest_offsets(points, gt).norm(dim=-1))
            tp, Rp, qp = perturb(t, R, q, config.loss, generator)
            inp = hand.surface_points(hand.link_poses(GraspBatch(tp, Rp, qp, scale)))
        code = model.encode(batch["points"]).repeat_interleave(K, dim=0)
        pred = torch.sigmoid(model(points, inp, code))
        mse = (pred - target).square().mean()
        return dict(loss=mse, mse=mse)


@dataclasses.dataclass(frozen=True)
class ContactTTAConfig:
    """``steps`` of Adam at ``lr`` on (translation / 0.22, 6-D rotation, joints / limits);
    weights of the consistency, penetration, self-penetration and joint-limit terms."""

    steps: int = 100
    lr: float = 2e-3
    w_contact: float = 1.0
    w_penetration: float = 100.0
    w_self_penetration: float = 10.0
    w_joints: float = 1.0


@torch.enable_grad()
def contact_tta(net: ContactNet, hand, grasps: GraspBatch, points: torch.Tensor,
                config: ContactTTAConfig = ContactTTAConfig(), code: torch.Tensor | None = None) -> GraspBatch:
    """Refine ``grasps`` (``G``) on their objects' clouds ``points (G, P, 3)`` (see the
    module doc; ``P``: ContactNet's encoder's input size). ``code (G, W)``: the clouds'
    ContactNet codes when the caller has them (an object's grasps share one). Returns
    ``G`` valid grasps."""
    from baselines.common import GraspCodec
    from dgtr.hand.penetration import penetration_energy

    if len(grasps) == 0 or config.steps == 0:
        return grasps
    dev, dtype = points.device, torch.float32
    x = GraspCodec.encode(grasps.translation.to(dev, dtype), grasps.rotation.to(dev, dtype),
                          grasps.joints.to(dev, dtype)).detach().requires_grad_(True)
    pts = points.to(dtype)
    if code is None:
        with torch.no_grad():
            code = net.encode(pts)
    opt = torch.optim.Adam([x], lr=config.lr)
    scale = grasps.scale.to(dev, dtype)
    for _ in range(config.steps):
        t, R, q = GraspCodec.decode_parts(x, clamp=False)
        g = GraspBatch(t, R, q, scale)
        T = hand.link_poses(g)
        S = hand.surface_points(T)  # (G, H, 3)
        off = nearest_offsets(pts, S)  # one nearest-neighbour search for both maps
        with torch.no_grad():
            target = torch.sigmoid(net(pts, S.detach(), code, offsets=off.detach()))
        geo = contact_map(off.norm(dim=-1))
        loss = (config.w_contact * (geo - target).square().sum(-1)
                + config.w_penetration * penetration_energy(hand, T, pts, exponent=1)
                + config.w_self_penetration * hand.self_penetration_energy(T)
                + config.w_joints * hand.joint_limit_energy(q)).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return GraspCodec.decode(x.detach(), scale).to(dtype=grasps.translation.dtype)


def load_contactnet(path: str | Path | None = None, *, device="cpu") -> ContactNet:
    """ContactNet from a checkpoint folder (default: the shipped one)."""
    from dgtr.learning.adapter import load_trained

    model, _ = load_trained(ContactNetRecipe(), path or SHIPPED_CONTACTNET, device=device)
    return model
