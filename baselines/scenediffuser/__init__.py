"""SceneDiffuser (Huang et al., CVPR 2023), its dexterous-grasp task: a conditional DDPM over
the grasp, the object as condition, with optional physics-guided sampling.

    bench train scenediffuser --out runs/scenediffuser
    bench run --dataset mini:test --methods sd=scenediffuser,sdg=scenediffuser --method-arg sdg.guidance=1.0

**Denoiser** (:class:`Denoiser`): ``eps(x_t, t, object)``: the noisy 31-D grasp vector
(:class:`~baselines.common.GraspCodec`) plus a sinusoidal timestep embedding becomes one
token that cross-attends to the shared PointNet++'s point features (SceneDiffuser's
scene-conditioned cross-attention), ``layers`` times, then a linear map to ``eps``.

**Schedule and sampler**: ``diffusers``' :class:`DDPMScheduler` (``timesteps`` steps, the
``squaredcos_cap_v2`` cosine schedule, which keeps a short chain well conditioned,
epsilon prediction, samples clipped to [-1, 1]: every coordinate of the grasp vector
lives there). Training: ``|| eps - eps_theta(sqrt(a_t) x_0 + sqrt(1 - a_t) eps, t) ||^2``.

**Physics guidance** (option ``guidance``, default 0: off): at every reverse step the
predicted clean grasp ``x_0`` is scored by object penetration plus the contact-distance
term (:func:`baselines.common.hand_losses`), and the sample moves down its gradient
(``guidance`` times the gradient, clipped per grasp to norm 1), SceneDiffuser's
optimisation-guided sampling.

Deviations: SceneDiffuser's denoiser is a U-Net over a sequence; a grasp is one vector,
so one token with cross-attention; guidance energies are this project's penetration and contact
terms instead of SceneDiffuser's collision and contact ones.
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn

from baselines.common import Baseline, GraspCodec, ObjectEncoder, hand_losses, mlp, timestep_embedding
from baselines.recipe import BaselineRecipe
from dgtr.learning.config import MethodConfig
from dgtr.grasp import GraspBatch

__all__ = ["Denoiser", "SceneDiffuserRecipe", "SceneDiffuserMethod", "make_scheduler", "ddpm_sample"]


def make_scheduler(timesteps: int):
    """``diffusers``' DDPM scheduler of this method (see the module doc)."""
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

    return DDPMScheduler(num_train_timesteps=timesteps, beta_schedule="squaredcos_cap_v2",
                         prediction_type="epsilon", clip_sample=True, clip_sample_range=1.0)


@dataclasses.dataclass(frozen=True)
class SceneDiffuserConfig:
    encoder: str = "cpu"
    width: int = 256
    layers: int = 3
    heads: int = 4
    timesteps: int = 100


@dataclasses.dataclass(frozen=True)
class SceneDiffuserLoss:
    eps: float = 1.0


class Denoiser(nn.Module):
    """``forward(x_t (B, K, D), t (B, K), memory (B, M, W)) -> eps (B, K, D)``: each of the
    ``K`` noisy samples of an object is one token attending to that object's ``M`` features."""

    def __init__(self, dim: int, width: int, layers: int, heads: int):
        super().__init__()
        self.width = width
        self.inp = nn.Linear(dim, width)
        self.time = mlp([width, width, width])
        self.attn = nn.ModuleList(nn.MultiheadAttention(width, heads, batch_first=True) for _ in range(layers))
        self.norm1 = nn.ModuleList(nn.LayerNorm(width) for _ in range(layers))
        self.ff = nn.ModuleList(mlp([width, 2 * width, width]) for _ in range(layers))
        self.norm2 = nn.ModuleList(nn.LayerNorm(width) for _ in range(layers))
        self.out = nn.Linear(width, dim)

    def forward(self, x: torch.Tensor, t: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        B, K, D = x.shape
        h = self.inp(x) + self.time(timestep_embedding(t.flatten(), self.width)).view(B, K, -1)  # (B, K, W)
        for attn, n1, ff, n2 in zip(self.attn, self.norm1, self.ff, self.norm2):
            h = h + attn(n1(h), memory, memory, need_weights=False)[0]
            h = h + ff(n2(h))
        return self.out(h)


class SceneDiffuserModel(nn.Module):
    def __init__(self, config: SceneDiffuserConfig = SceneDiffuserConfig()):
        super().__init__()
        self.config = config
        self.encoder = ObjectEncoder(config.encoder, config.width)
        self.pos = mlp([3, 64, config.width])
        self.denoiser = Denoiser(GraspCodec.dim, config.width, config.layers, config.heads)

    def memory(self, points: torch.Tensor) -> torch.Tensor:
        xyz, feats, _ = self.encoder(points)
        return feats + self.pos(xyz)

    def forward(self, x_t, t, memory):
        return self.denoiser(x_t, t, memory)


class SceneDiffuserRecipe(BaselineRecipe):
    ModelConfig, LossConfig = SceneDiffuserConfig, SceneDiffuserLoss
    train_defaults = dict(steps=600, batch_size=8, grasps_per_object=8)

    def build(self, model_config) -> SceneDiffuserModel:
        return SceneDiffuserModel(model_config)

    def batch_losses(self, model, batch, config: MethodConfig, hand, generator):
        sched = _scheduler(config.model.timesteps)
        x0 = GraspCodec.encode(batch["translation"], batch["rotation"], batch["joints"]).clamp(-1, 1)  # (B, K, 31)
        B, K, _ = x0.shape
        t = torch.randint(config.model.timesteps, (B, K), generator=generator)
        eps = torch.randn(x0.shape, generator=generator)
        x_t = sched.add_noise(x0.flatten(0, 1), eps.flatten(0, 1), t.flatten()).view_as(x0)
        mse = (model(x_t, t, model.memory(batch["points"])) - eps).square().mean()
        return dict(loss=config.loss.eps * mse, eps_mse=mse)


_SCHEDULERS: dict[int, object] = {}


def _scheduler(timesteps: int):
    if timesteps not in _SCHEDULERS:
        _SCHEDULERS[timesteps] = make_scheduler(timesteps)
    return _SCHEDULERS[timesteps]


def ddpm_sample(eps_fn, shape, timesteps: int, generator=None, guide=None) -> torch.Tensor:
    """Ancestral DDPM sampling with ``diffusers``' scheduler: ``eps_fn(x_t, t (int)) -> eps``
    of ``shape``; ``guide(x0_pred) -> a step to add`` (physics guidance) or ``None``."""
    sched = _scheduler(timesteps)
    sched.set_timesteps(timesteps)
    x = torch.randn(shape, generator=generator)
    for t in sched.timesteps:
        out = sched.step(eps_fn(x, int(t)), t, x, generator=generator)
        x = out.prev_sample
        if guide is not None and int(t) > 0:
            x = x + guide(out.pred_original_sample)
    return x


class SceneDiffuserMethod(Baseline):
    """SceneDiffuser (see the module doc). Options: ``checkpoint``, ``device``, ``n_grasps``,
    ``guidance`` (default 0.0: plain DDPM sampling)."""

    recipe = SceneDiffuserRecipe()

    def __init__(self, *, checkpoint=None, device: str = "cpu", n_grasps: int = 16, guidance: float = 0.0) -> None:
        super().__init__(checkpoint=checkpoint, device=device, n_grasps=n_grasps)
        self.guidance = float(guidance)
        self.hand = None
        if self.guidance:
            from dgtr.hand.model import HandModel

            self.hand = HandModel(n_surface_points=256).to(device=self.device)

    def sample(self, clouds, scales, observations, generator):
        B, n = len(clouds), self.n_grasps
        memory = self.model.memory(clouds)
        scale = torch.tensor(scales, dtype=torch.float32).repeat_interleave(n)
        pts = clouds.repeat_interleave(n, dim=0)

        def eps_fn(x, t):
            return self.model(x.view(B, n, -1), torch.full((B, n), t), memory).flatten(0, 1)

        def guide(x0):
            with torch.enable_grad():
                x0 = x0.detach().requires_grad_(True)
                t, R, q = GraspCodec.decode_parts(x0, clamp=False)
                h = hand_losses(self.hand, GraspBatch(t, R, q, scale), pts, which=("penetration", "distance"))
                (g,) = torch.autograd.grad((100 * h["penetration"] + h["distance"]).sum(), x0)
            g = g / g.norm(dim=-1, keepdim=True).clamp_min(1.0)
            return -self.guidance * 0.01 * g

        x = ddpm_sample(eps_fn, (B * n, GraspCodec.dim), self.model.config.timesteps, generator,
                        guide if self.guidance else None)
        return [GraspCodec.decode(x[b * n:(b + 1) * n], s) for b, s in enumerate(scales)]
