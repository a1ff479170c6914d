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
