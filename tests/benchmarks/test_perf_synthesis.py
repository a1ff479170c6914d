"""Synthesis benchmarks (pytest-benchmark): one optimiser step of 64 hands on a convex
and on a coacd object. Where the time goes: ``bench perf synth``."""
import pytest
import torch

from dgtr.objects.model import ObjectModel
from dgtr.objects.sources import convex_pieces, load_source
from dgtr.synthesis.optimizer import SynthesisConfig, initialize_grasps, synthesize


@pytest.mark.benchmark(group="synthesis")
@pytest.mark.parametrize("source", ["procedural:box:0", "procedural:lshape:0"])
def test_optimizer_steps_64_hands(benchmark, hand32, source):
    obj = ObjectModel(convex_pieces(load_source(source), name=source, max_convex_hull=32), dtype=torch.float32)
    cfg = SynthesisConfig(n_steps=5)
    init = initialize_grasps(obj, 64, 0.1, config=cfg, generator=torch.Generator().manual_seed(0),
                             dtype=torch.float32)

    def run():
        return synthesize(hand32, obj, init, config=cfg, generator=torch.Generator().manual_seed(0))

    grasps, terms, curve = benchmark(run)
    assert curve.shape == (6, 64) and torch.isfinite(terms["total"]).all()


@pytest.fixture(scope="module")
def mid_synthesis(hand32):
    """64 hands 100 steps into synthesis on a 32-piece mug: hands touching the object."""
    obj = ObjectModel(convex_pieces(load_source("procedural:mug:0"), name="mug", max_convex_hull=32),
                      dtype=torch.float32)
    gen = torch.Generator().manual_seed(0)
    cfg = SynthesisConfig(n_steps=100)
    init = initialize_grasps(obj, 64, 0.1, config=cfg, generator=gen, dtype=torch.float32)
    grasps, _, _ = synthesize(hand32, obj, init, config=cfg, generator=gen)
    pts, _ = obj.surface_points(cfg.n_object_points, oversample=4)
    return obj, grasps, pts[None] * grasps.scale[:, None, None]


@pytest.mark.benchmark(group="synthesis-kernels")
@pytest.mark.parametrize("kernel", ["culled", "reference"])
def test_e_pen_forward_backward(benchmark, hand32, mid_synthesis, kernel):
    """E_pen, value and gradient: the bounding-sphere cull against every point x every
    primitive (read the ratio off the table)."""
    from dgtr.hand.penetration import penetration_energy

    _, grasps, P = mid_synthesis
    T0 = hand32.link_poses(grasps).detach()

    def run():
        T = T0.clone().requires_grad_(True)
        e = penetration_energy(hand32, T, P, culled=kernel == "culled")
        e.sum().backward()
        return e.detach(), T.grad

    e, grad = benchmark(run)
    assert (e > 0).any() and torch.isfinite(grad).all()


@pytest.mark.benchmark(group="synthesis-kernels")
@pytest.mark.parametrize("kernel", ["sparse", "dense"])
def test_e_hpen_forward_backward(benchmark, hand32, mid_synthesis, kernel):
    """E_hpen, value and gradient: points inside only, one plane each (``sparse``, the
    energy) against every hand point through ``piece_depth`` with autograd (``dense``)."""
    from dgtr.synthesis.energy import hand_in_object_energy

    obj, grasps, _ = mid_synthesis
    T0 = hand32.link_poses(grasps).detach()
    s = grasps.scale

    def run():
        T = T0.clone().requires_grad_(True)
        if kernel == "sparse":
            e = hand_in_object_energy(hand32, obj, T, s)
        else:
            e = obj.piece_depth(hand32.surface_points(T), s[:, None]).sum(-1)
        e.sum().backward()
        return e.detach(), T.grad

    e, grad = benchmark(run)
    assert (e > 0).any() and torch.isfinite(grad).all()
