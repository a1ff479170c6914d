"""The judge with and without the stability margin, side by side (pytest-benchmark; group
``judge-margin``); measure with::

    python -m pytest tests/benchmarks/test_perf_margin.py --benchmark-enable \\
        --benchmark-columns=median,iqr,rounds --benchmark-group-by=group

Both time :func:`six_direction_test` on the same 6 shared DexGraspNet grasps (one
object, one process, scenes compiled beforehand, so each round is the input checks,
gate, squeeze and simulation; with ``margin=True`` also the probes). The ratio of the two
medians is the margin's cost; ``sim_eval/physics/README.md`` reports it.
"""
import pytest
import torch

from sim_eval.physics.hold import JudgeHands, SceneCache, six_direction_test

CODE = "ddg-gd_banana_poisson_002"


@pytest.fixture(scope="module")
def judged(shared_sample):
    from dgtr.data.dexgraspnet import DexGraspNetDataset

    ds = DexGraspNetDataset(shared_sample)
    obj = ds.load_object(CODE)
    g = ds.grasps(CODE, dtype=torch.float64).subsample(6)
    hands, scenes = JudgeHands(), SceneCache()
    six_direction_test(obj, g, hands=hands, scenes=scenes)  # compile every scale's scene
    return obj, g, hands, scenes


@pytest.mark.parametrize("margin", [False, True], ids=["judge", "judge+margin"])
@pytest.mark.benchmark(group="judge-margin")
def test_judge_6_grasps(benchmark, judged, margin):
    obj, g, hands, scenes = judged
    r = benchmark.pedantic(six_direction_test, args=(obj, g), rounds=3, iterations=1,
                           kwargs=dict(hands=hands, scenes=scenes, margin=margin))
    assert (r.margin_g is not None) == margin
    if margin:
        assert ((r.margin_g >= 1) == r.held).all() and r.margin_g.max() > 1
