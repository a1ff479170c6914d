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

**Loss** (GraspTTA's training objective, Jiang et al. 2021, Sec. 3.1, with the
weights and reductions of its training code: hwjiang1510/GraspTTA does not ship it --
its README offers it by e-mail -- and the values below are those of the raw
``train_obman_mano_vertex.py`` / ``utils/loss.py`` copied into derived repositories;
losses summed over a hand's numbers and points, averaged over the batch)::

    loss = 0.1 recon + surface + 10 kl + 1000 penetration + 18750 contact + self_penetration

- ``recon``: squared error of the 31 numbers of the grasp vector, summed (official
  ``param_loss``: MANO's 61 parameters, summed, weight 0.1);
- ``surface``: squared distance of corresponding hand surface points, summed over 778
  points -- the mean over the ``train.hand_points`` points times 778, MANO's vertex count,
  so the term weighs what the official per-vertex sum weighs at any sample size
  (official: the chamfer distance of the 778 vertices, ``point_reduction='sum'``,
  weight 1);
- ``kl``: KL divergence to ``N(0, I)``, summed over the latent (official ``10 KLD`` inside
  ``CVAE_loss_mano``, weight 1);
- ``penetration``: squared depths of the object points inside the reconstructed hand,
  summed and rescaled to GraspTTA's 3000 object points (official ``100 x`` the interior
  points' squared distances, weight 10);
- ``contact``: GraspTTA's hand-centric ``cmap`` loss (``CMap_loss3``): the object points
  within ``contact_band`` (official 1 cm) of the reconstructed hand's surface, each one's
  squared distance to the nearest of the hand's prior contact points (contact candidates
  and the palm's palmar face, :func:`baselines.contactnet.prior_contact_points`; official:
  MANO's 204 prior vertices on the fingers and palm), mean over those
  points of the batch (:func:`baselines.contactnet.hand_centric_sums`); official ``3000
  x`` that mean divided once more by the batch size, weight 1000: at its batch of 160,
  18750 on the mean;
- ``self_penetration``: the ShadowHand's (MANO needs none; weight 1, no official value).

The official consistency term (``-5`` times the overlap of the hard 5 mm contact maps of
the reconstructed and ground-truth hands, weight 10) has no gradient (a product of two
thresholded maps) and is left out.

**Test-time adaptation** (option ``tta``, default on): :func:`baselines.contactnet.contact_tta`
with the shipped ContactNet (option ``contactnet``: another checkpoint); its settings are
the options ``tta_<field>`` of :class:`baselines.contactnet.ContactTTAConfig` (default:
GraspTTA's 300 steps and its consistency, hand-centric and penetration weights), e.g.
``tta_steps=100``, ``tta_w_hand_centric=1000``.

With these weights the KL term outweighs what the latent could explain of a grasp
(10 per nat against ``0.1`` per squared grasp-vector unit and 778 per square metre of
surface error), so the posterior stays near ``N(0, I)`` and a sample is set by its
object far more than by ``z`` (``tests/test_baselines_grasptta.py``); the official
CVAE is as strongly regularised, and its generation script draws its diversity from
random object rotations and the adaptation.

Deviations: MANO's 61 parameters become the ShadowHand's 31 (translation / 0.22, 6-D
rotation, 22 joints on [-1, 1]; the official ``recon`` is on MANO's raw parameters, in
metres and radians); the PointNet object encoder becomes the shared PointNet++ (the
issue's rule: one encoder for every method), and the layer sizes (official: encoder
1024/512/256, decoder 1024/256, a 64-D latent) are :class:`GraspCVAEConfig`'s; the
official CVAE's encoder reads the hand as a PointNet code of its 778 vertices, this one
the grasp vector; ``surface`` is the distance of corresponding points (the ShadowHand's
surface samples correspond one to one) for the official chamfer distance; ``contact``'s
18750 is the official weight at the official batch of 160 grasps, held at any batch
size; the hand-centric ``contact`` term counts from the first step (the official
switches it on after 4 of its 100 epochs); the ShadowHand's signed distance stands for
the official normal-based inside test, and its ``hand_points`` surface points for
MANO's 778 vertices; sampling draws ``z`` only (the official generation also rotates the
object at random); GraspTTA's ContactNet is trained on perturbed hands (see
:mod:`baselines.contactnet`).
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn

from baselines.common import Baseline, GraspCodec, ObjectEncoder, hand_losses, mlp
from baselines.contactnet import GRASPTTA_OBJECT_POINTS, ContactNetRecipe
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
    """The weights of the loss terms (module doc) and the ``contact`` term's band (metres)."""

    recon: float = 0.1
    surface: float = 1.0
    kl: float = 10.0
    penetration: float = 1000.0
    contact: float = 18750.0
    self_penetration: float = 1.0
    contact_band: float = 0.01


#: MANO's vertex count: the ``surface`` term is a sum over this many points
MANO_VERTICES = 778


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
        K = batch["translation"].shape[1]
        x = GraspCodec.encode(batch["translation"], batch["rotation"], batch["joints"])  # (B, K, 31)
        x_hat, mu, logvar = model(batch["points"], x, generator)
        scale = batch["scale"].repeat_interleave(K)
        t, R, q = GraspCodec.decode_parts(x_hat.flatten(0, 1), clamp=False)
        pred = GraspBatch(t, R, q, scale)
        target = GraspBatch(*(batch[k].flatten(0, 1) for k in ("translation", "rotation", "joints")), scale)
        points = batch["points"].repeat_interleave(K, dim=0)  # (BK, P, 3)
        h = hand_losses(hand, pred, points, target=target, which=("surface", "penetration", "self_penetration"))
        terms = dict(recon=(x_hat - x).square().sum(-1).mean(), surface=MANO_VERTICES * h["surface"].mean(),
                     kl=gaussian_kl(mu, logvar).mean(),
                     penetration=GRASPTTA_OBJECT_POINTS / points.shape[1] * h["penetration"].mean(),
                     contact=hand_centric_contact(hand, pred, points, w.contact_band),
                     self_penetration=h["self_penetration"].mean())
        terms["loss"] = sum(getattr(w, k) * v for k, v in terms.items())
        return terms


def gaussian_kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """``KL(N(mu, exp(logvar)) || N(0, I))`` of ``(..., latent)`` -> ``(...)``, summed over the latent."""
    return -0.5 * (1 + logvar - mu.square() - logvar.exp()).sum(-1)


def hand_centric_contact(hand, grasps: GraspBatch, points: torch.Tensor, band: float) -> torch.Tensor:
    """GraspTTA's training ``cmap`` loss (module doc) of ``G`` grasps on ``points (G, P, 3)``:
    a scalar, the mean squared distance (square metres) from the object points within
    ``band`` of a hand's surface to the hand's nearest prior contact point
    (:func:`~baselines.contactnet.prior_contact_points`), over all such points of the
    batch (0 when there are none)."""
    from baselines.contactnet import hand_centric_sums, prior_contact_points

    T = hand.link_poses(grasps)
    with torch.no_grad():
        near = torch.cdist(points, hand.surface_points(T)).amin(-1) < band  # (G, P)
    total, count = hand_centric_sums(points, prior_contact_points(hand, T), near)
    return total.sum() / count.sum().clamp_min(1)


class GraspTTAMethod(Baseline):
    """GraspTTA (see the module doc). Options: ``checkpoint``, ``device``, ``n_grasps``,
    ``tta`` (default ``True``), ``contactnet`` (a ContactNet checkpoint; default the
    shipped one), ``tta_<field>``: a field of :class:`~baselines.contactnet.ContactTTAConfig`
    (``tta_steps`` default 300, ``tta_w_hand_centric``, ``tta_band``, ...)."""

    recipe = GraspTTARecipe()
    #: the ContactNet its test-time adaptation runs on: ``bench train contactnet``
    components = (ContactNetRecipe(),)

    def __init__(self, *, checkpoint=None, device: str = "cpu", n_grasps: int = 16, tta: bool = True,
                 contactnet=None, **tta_fields) -> None:
        self.tta_config = tta_config(tta_fields, "grasptta")
        super().__init__(checkpoint=checkpoint, device=device, n_grasps=n_grasps)
        self.tta = bool(tta)
        self.contactnet = self.hand = None
        if self.tta:
            from baselines.contactnet import load_contactnet
            from dgtr.hand.model import HandModel

            self.contactnet = load_contactnet(contactnet, device=self.device)
            self.hand = HandModel(n_surface_points=256).to(device=self.device)

    @classmethod
    def check_options(cls, options: dict) -> None:
        """``options``: the ``tta_<field>`` ones (the named ones are the registry's)."""
        tta_config(options, "grasptta")

    def sample(self, clouds, scales, observations, generator):
        x = self.model.sample(clouds, self.n_grasps, generator)  # (B, n, 31)
        out = [GraspCodec.decode(x[b], s) for b, s in enumerate(scales)]
        if self.tta:
            out = refine(self.contactnet, self.hand, out, clouds, config=self.tta_config)
        return out


def tta_config(fields: dict, method: str):
    """``{"tta_<field>": value}`` -> a :class:`~baselines.contactnet.ContactTTAConfig`; an
    unknown option or a bad value raises :class:`MethodError` naming it."""
    from baselines.contactnet import ContactTTAConfig
    from dgtr.learning.method import prefixed_options

    return prefixed_options(fields, ContactTTAConfig, method=method,
                            others="checkpoint, device, n_grasps, tta, contactnet")


def refine(contactnet, hand, batches: list[GraspBatch], clouds: torch.Tensor, steps: int | None = None, *,
           config=None) -> list[GraspBatch]:
    """ContactNet test-time adaptation of every batch at once (``clouds (B, n_points, 3)``)
    under ``config`` (a :class:`~baselines.contactnet.ContactTTAConfig`; default its
    defaults), with ``steps`` in place of its step count when given."""
    from baselines.contactnet import ContactTTAConfig, contact_tta

    config = config or ContactTTAConfig()
    if steps is not None:
        config = dataclasses.replace(config, steps=int(steps))
    sizes = [len(b) for b in batches]
    owner = torch.cat([torch.full((n,), i, dtype=torch.long) for i, n in enumerate(sizes)]).to(clouds.device)
    with torch.no_grad():
        code = contactnet.encode(clouds)  # one per object
    done = contact_tta(contactnet, hand, GraspBatch.cat(batches), clouds[owner], config, code=code[owner])
    owner = owner.cpu()
    return [done[owner == i] for i in range(len(batches))]
