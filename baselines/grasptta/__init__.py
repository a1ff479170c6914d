"""GraspTTA (Jiang et al., ICCV 2021, "Hand-Object Contact Consistency Reasoning for Human
Grasps Generation") for the ShadowHand: a CVAE over the hand's parameters conditioned on
the object, then test-time adaptation on ContactNet's contact map.

    bench train contactnet --out runs/contactnet     # shared with UniDexGrasp
    bench train grasptta --out runs/grasptta
    bench run --dataset mini:test --methods grasptta

**CVAE** (:class:`GraspCVAE`): encoder ``q(z | object code, x)`` (an MLP on the shared
PointNet++'s global code and the 31-D grasp vector) -> ``(mu, log sigma^2)`` of a
``latent``-D Gaussian; decoder ``p(x | object code, z)`` (an MLP). Sampling: ``z ~ N(0, I)``,
the 16 samples of an object in one batch with the same object code.

**Loss**: ``recon`` (squared error in the grasp vector), ``surface`` (squared distance of
corresponding hand surface points, GraspTTA's vertex loss), ``kl`` (to ``N(0, I)``),
``penetration`` and ``self_penetration`` of the reconstructed hand.

**Test-time adaptation** (option ``tta``, default on): :func:`baselines.contactnet.contact_tta`
with the shipped ContactNet (option ``contactnet``: another checkpoint).

Deviations: MANO's 61 parameters become the ShadowHand's 31 (translation, 6-D rotation,
22 joints); the PointNet object encoder becomes the shared PointNet++ (the issue's rule:
one encoder for every method); GraspTTA's ContactNet is trained on perturbed hands (see
:mod:`baselines.contactnet`).
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn

from baselines.common import Baseline, GraspCodec, ObjectEncoder, hand_losses, mlp
from baselines.contactnet import ContactNetRecipe
from baselines.recipe import BaselineRecipe
from dgtr.learning.config import MethodConfig
from dgtr.grasp import GraspBatch

__all__ = ["GraspCVAE", "GraspTTARecipe", "GraspTTAMethod"]


@dataclasses.dataclass(frozen=True)
class GraspCVAEConfig:
    encoder: str = "cpu"
    width: int = 256
    hidden: int = 256
    latent: int = 32


@dataclasses.dataclass(frozen=True)
class GraspCVAELoss:
    recon: float = 1.0
    surface: float = 100.0
    kl: float = 0.01
    penetration: float = 10.0
    self_penetration: float = 1.0


class GraspCVAE(nn.Module):
    """``forward(points (B, P, 3), x (B, K, 31)) -> (x_hat, mu, logvar)`` each ``(B, K, .)``;
    :meth:`sample` ``(points, n) -> (B, n, 31)``."""

    def __init__(self, config: GraspCVAEConfig = GraspCVAEConfig()):
        super().__init__()
        self.latent = config.latent
        self.encoder = ObjectEncoder(config.encoder, config.width)
        self.q = mlp([config.width + 31, config.hidden, config.hidden, 2 * config.latent])
        self.p = mlp([config.width + config.latent, config.hidden, config.hidden, 31])

    def decode(self, code: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``code (B, W)``, ``z (B, K, latent)`` -> ``(B, K, 31)``."""
        y = self.p(torch.cat([code[:, None].expand(-1, z.shape[1], -1), z], dim=-1))
        return GraspCodec.bound(y)

    def forward(self, points: torch.Tensor, x: torch.Tensor, generator=None):
        code = self.encoder(points)[2]
        mu, logvar = self.q(torch.cat([code[:, None].expand(-1, x.shape[1], -1), x], dim=-1)).chunk(2, dim=-1)
        logvar = logvar.clamp(-10, 10)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device)
        return self.decode(code, mu + eps * (0.5 * logvar).exp()), mu, logvar

    def sample(self, points: torch.Tensor, n: int, generator=None) -> torch.Tensor:
        code = self.encoder(points)[2]
        z = torch.randn(len(points), n, self.latent, generator=generator, device=points.device)
        return self.decode(code, z)


class GraspTTARecipe(BaselineRecipe):
    ModelConfig, LossConfig = GraspCVAEConfig, GraspCVAELoss
    train_defaults = dict(steps=800, batch_size=8, grasps_per_object=4)

    def build(self, model_config) -> GraspCVAE:
        return GraspCVAE(model_config)

    def batch_losses(self, model, batch, config: MethodConfig, hand, generator):
        w = config.loss
        B, K = batch["translation"].shape[:2]
        x = GraspCodec.encode(batch["translation"], batch["rotation"], batch["joints"])  # (B, K, 31)
        x_hat, mu, logvar = model(batch["points"], x, generator)
        scale = batch["scale"].repeat_interleave(K)
        t, R, q = GraspCodec.decode_parts(x_hat.flatten(0, 1), clamp=False)
        target = GraspBatch(*(batch[k].flatten(0, 1) for k in ("translation", "rotation", "joints")), scale)
        h = hand_losses(hand, GraspBatch(t, R, q, scale), batch["points"].repeat_interleave(K, dim=0),
                        target=target, which=("surface", "penetration", "self_penetration"))
        terms = dict(recon=(x_hat - x).square().mean(-1).mean(), surface=h["surface"].mean(),
                     kl=(-0.5 * (1 + logvar - mu.square() - logvar.exp()).sum(-1)).mean(),
                     penetration=h["penetration"].mean(), self_penetration=h["self_penetration"].mean())
        terms["loss"] = sum(getattr(w, k) * v for k, v in terms.items())
        return terms


class GraspTTAMethod(Baseline):
    """GraspTTA (see the module doc). Options: ``checkpoint``, ``device``, ``n_grasps``,
    ``tta`` (default ``True``), ``contactnet`` (a ContactNet checkpoint; default the
    shipped one), ``tta_steps`` (default 100)."""

    recipe = GraspTTARecipe()
    #: the ContactNet its test-time adaptation runs on: ``bench train contactnet``
    components = (ContactNetRecipe(),)

    def __init__(self, *, checkpoint=None, device: str = "cpu", n_grasps: int = 16, tta: bool = True,
                 contactnet=None, tta_steps: int = 100) -> None:
        super().__init__(checkpoint=checkpoint, device=device, n_grasps=n_grasps)
        self.tta, self.tta_steps = bool(tta), int(tta_steps)
        self.contactnet = self.hand = None
        if self.tta:
            from baselines.contactnet import load_contactnet
            from dgtr.hand.model import HandModel

            self.contactnet = load_contactnet(contactnet, device=self.device)
            self.hand = HandModel(n_surface_points=256).to(device=self.device)

    def sample(self, clouds, scales, observations, generator):
        x = self.model.sample(clouds, self.n_grasps, generator)  # (B, n, 31)
        out = [GraspCodec.decode(x[b], s) for b, s in enumerate(scales)]
        if self.tta:
            out = refine(self.contactnet, self.hand, out, clouds, self.tta_steps)
        return out


def refine(contactnet, hand, batches: list[GraspBatch], clouds: torch.Tensor, steps: int) -> list[GraspBatch]:
    """ContactNet test-time adaptation of every batch at once (``clouds (B, n_points, 3)``)."""
    from baselines.contactnet import ContactTTAConfig, contact_tta

    sizes = [len(b) for b in batches]
    owner = torch.cat([torch.full((n,), i, dtype=torch.long) for i, n in enumerate(sizes)]).to(clouds.device)
    with torch.no_grad():
        code = contactnet.encode(clouds)  # one per object
    done = contact_tta(contactnet, hand, GraspBatch.cat(batches), clouds[owner], ContactTTAConfig(steps=steps),
                       code=code[owner])
    owner = owner.cpu()
    return [done[owner == i] for i in range(len(batches))]
