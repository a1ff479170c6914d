"""DexGraspNet's optimiser: RMS-scaled gradient steps + Metropolis accept/reject, and its
initialisation (palm on an inflated convex hull, facing the object).

Per step ``k`` (all hands at once):

1. propose ``x' = x - s_k * g / (sqrt(v) + 1e-6)`` where ``g`` is the energy gradient and
   ``v`` its running mean square (``v <- mu v + (1 - mu) g^2``, ``mu = 0.98``), with
   ``s_k = step_size * step_decay ** (k // step_decay_every)``; contact indices are resampled, each with
   probability ``switch_probability`` (0.5);
2. accept each hand's proposal with probability ``min(1, exp((E - E') / T_k))``,
   ``T_k = temperature * temperature_decay ** (k // temperature_decay_every)``; rejected hands keep their pose, contacts
   and energy.

DexGraspNet's constants: step 0.005, temperature 18, 6,000 steps, decays every 50 and
30 steps. The CPU defaults run 600 steps with the decays every 10 and 6 steps: the
first half of DexGraspNet's schedule, compressed 5x. With DexGraspNet's intervals
over 600 steps the final step would still be 0.54 x 0.005. Yield and throughput
against the step count: ``bench perf steps`` (``dgtr/synthesis/README.md``).

The hands come out with their joints clamped into the MJCF limits
(:func:`~dgtr.hand.joints.clamp_joints`) and their energy terms taken there: the steps
may leave the limits (``E_joints`` penalises, it does not forbid), the hand cannot.

Initialisation: points are drawn on the object's convex hull inflated by
``init_margin``; the palm faces the hull's inward normal there, its grasp centre
(:data:`GRASP_CENTRE_PALM`, read off DexGraspNet's validated grasps: the object centre
sits about 7 cm in front of and 13 cm up from the palm frame) on the normal line, with
a random roll about the normal and ``jitter`` radians of tilt; joints are a truncated
normal around ``lower + RELAXED_FRACTION * (upper - lower)``.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from dgtr.geometry.rotations import axis_angle_to_matrix
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import clamp_joints, joint_limits
from dgtr.synthesis.energy import WEIGHTS, HandPose, grasp_energy

__all__ = ["SynthesisConfig", "initialize_grasps", "synthesize", "GRASP_CENTRE_PALM", "RELAXED_FRACTION"]

GRASP_CENTRE_PALM = (0.01, -0.04, 0.10)  # m, palm frame: where the object should be
# a relaxed, slightly closed hand: fraction of each joint's range from its lower limit
RELAXED_FRACTION = 0.25


@dataclasses.dataclass(frozen=True)
class SynthesisConfig:
    """Every knob of one synthesis run (written into the dataset manifest)."""

    n_steps: int = 600
    step_size: float = 0.005
    step_decay: float = 0.95
    step_decay_every: int = 10  # DexGraspNet: 50 (over 6,000 steps)
    temperature: float = 18.0
    temperature_decay: float = 0.95
    temperature_decay_every: int = 6  # DexGraspNet: 30
    mu: float = 0.98
    switch_probability: float = 0.5
    n_contacts: int = 4
    n_object_points: int = 1024
    init_margin: float = 0.02  # m, hull inflation at scale
    init_distance: tuple[float, float] = (0.0, 0.02)  # m, extra distance beyond the inflated hull
    jitter: float = 0.1  # rad
    joint_sigma: float = 0.1  # of each joint's range
    weights: tuple[tuple[str, float], ...] = tuple(WEIGHTS.items())

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["weights"] = dict(self.weights)
        return d


def initialize_grasps(obj, n: int, scale: float, *, config: SynthesisConfig, generator: torch.Generator,
                      dtype=torch.float64) -> GraspBatch:
    """``n`` initial hands around ``obj`` at ``scale`` (see module doc)."""
    hull = obj.mesh.convex_hull
    faces = torch.multinomial(torch.tensor(hull.area_faces), n, replacement=True, generator=generator)
    tri = torch.tensor(hull.triangles, dtype=dtype)[faces]  # (n, 3, 3)
    uv = torch.rand(n, 2, generator=generator, dtype=dtype)
    flip = uv.sum(1, keepdim=True) > 1
    uv = torch.where(flip, 1 - uv, uv)
    p = tri[:, 0] + uv[:, :1] * (tri[:, 1] - tri[:, 0]) + uv[:, 1:] * (tri[:, 2] - tri[:, 0])
    normal = torch.tensor(np.array(hull.face_normals), dtype=dtype)[faces]  # outward (n, 3)
    lo_d, hi_d = config.init_distance
    dist = config.init_margin + lo_d + (hi_d - lo_d) * torch.rand(n, 1, generator=generator, dtype=dtype)
    target = p * scale + normal * dist  # where the grasp centre goes, object frame
    # palm's front (-y) along -normal; roll about the normal at random; tilt by jitter
    R = _frame_with_y(normal)  # local +y along the outward normal => -y faces the object
    roll = axis_angle_to_matrix(normal * (2 * math.pi * torch.rand(n, 1, generator=generator, dtype=dtype)))
    tilt_axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=generator, dtype=dtype), dim=1)
    tilt = axis_angle_to_matrix(tilt_axis * config.jitter * torch.rand(n, 1, generator=generator, dtype=dtype))
    R = tilt @ roll @ R
    c = torch.tensor(GRASP_CENTRE_PALM, dtype=dtype)
    t = target - (R @ c)
    lo, hi = joint_limits(dtype=dtype)
    mean = lo + RELAXED_FRACTION * (hi - lo)
    q = mean + config.joint_sigma * (hi - lo) * torch.randn(n, 22, generator=generator, dtype=dtype)
    q = clamp_joints(q)  # truncated to the limits
    return GraspBatch(t, R, q, torch.full((n,), float(scale), dtype=dtype))


def _frame_with_y(y: torch.Tensor) -> torch.Tensor:
    """``(n, 3)`` unit vectors -> rotations ``(n, 3, 3)`` whose second column is ``y``."""
    helper = torch.where(y[:, 2:].abs() < 0.9, torch.tensor([0.0, 0, 1], dtype=y.dtype),
                         torch.tensor([1.0, 0, 0], dtype=y.dtype))
    x = torch.nn.functional.normalize(torch.cross(y, helper, dim=1), dim=1)
    z = torch.cross(x, y, dim=1)
    return torch.stack([x, y, z], dim=-1)


def synthesize(hand, obj, init: GraspBatch, *, config: SynthesisConfig, generator: torch.Generator,
               object_points: torch.Tensor | None = None, callback=None) -> tuple[GraspBatch, dict, np.ndarray]:
    """Optimise ``init`` hands; returns ``(grasps, final energy terms, energy curve (n_steps+1, B))``.

    The returned grasps' joints are clamped into :func:`~dgtr.hand.joints.joint_limits`
    (the last step's may lie outside; ``curve`` is the optimisation's, unclamped) and
    the terms are evaluated at those grasps.

    ``callback(step, energy (B,))`` is called every step (progress bars, checkpoints).
    Runs where ``hand`` lives (CPU or CUDA); random draws come from the CPU ``generator``
    and are moved there, so a seed gives the same draws on either device.
    """
    if object_points is None:
        object_points, _ = obj.surface_points(config.n_object_points, oversample=4)
    weights = dict(config.weights)
    B = len(init)
    dev = hand.device
    x = HandPose.pack(init.to(device=dev, dtype=hand.dtype)).detach()
    scale = init.scale.to(device=dev, dtype=hand.dtype)
    object_points = object_points.to(device=dev)
    contact = torch.randint(140, (B, config.n_contacts), generator=generator).to(dev)

    def evaluate(x, contact):
        xr = x.detach().requires_grad_(True)
        terms = grasp_energy(hand, obj, HandPose(xr, scale).grasps(), contact, object_points, weights=weights)
        (grad,) = torch.autograd.grad(terms["total"].sum(), xr)
        return {k: v.detach() for k, v in terms.items()}, grad

    terms, grad = evaluate(x, contact)
    v = torch.zeros_like(x)
    curve = [terms["total"].cpu().numpy().copy()]
    for k in range(config.n_steps):
        s = config.step_size * config.step_decay ** (k // config.step_decay_every)
        T = config.temperature * config.temperature_decay ** (k // config.temperature_decay_every)
        v = config.mu * v + (1 - config.mu) * grad * grad
        x_new = x - s * grad / (torch.sqrt(v) + 1e-6)
        switch = (torch.rand(B, config.n_contacts, generator=generator) < config.switch_probability).to(dev)
        contact_new = torch.where(switch, torch.randint(140, contact.shape, generator=generator).to(dev), contact)
        terms_new, grad_new = evaluate(x_new, contact_new)
        accept_p = torch.exp(((terms["total"] - terms_new["total"]) / T).clamp(max=0.0))
        accept = torch.rand(B, generator=generator, dtype=accept_p.dtype).to(dev) < accept_p
        x = torch.where(accept[:, None], x_new, x)
        contact = torch.where(accept[:, None], contact_new, contact)
        grad = torch.where(accept[:, None], grad_new, grad)
        terms = {key: torch.where(accept, terms_new[key], terms[key]) for key in terms}
        curve.append(terms["total"].cpu().numpy().copy())
        if callback is not None:
            callback(k, terms["total"])
    # the optimiser's joints may leave the limits (E_joints only penalises that): the hands
    # are emitted clamped into them, with every term at that pose, so the grasp judged
    # and stored is a pose the MJCF hand can take
    final = HandPose(torch.cat([x[:, :9], clamp_joints(x[:, 9:])], dim=1), scale)
    with torch.no_grad():
        terms = grasp_energy(hand, obj, final.grasps(), contact, object_points, weights=weights)
    return final.grasps(), terms, np.stack(curve)
