"""Metric benchmarks (pytest-benchmark); measure with ``--benchmark-enable``.

Q1 per grasp splits into finding the contacts (batched torch, exact object distance)
and the 6-D convex hull (qhull, one grasp at a time): the whole hull (the definition,
``q1_full_hull``) or cutting planes on an incremental one (``q1_from_contacts``, the judge's).
"""
import numpy as np
import pytest

from sim_eval.metrics.q1 import grasp_contacts, q1_from_contacts, q1_full_hull



@pytest.fixture(scope="module")
def mug(shared_sample):
    from dgtr.data.dexgraspnet import DexGraspNetDataset

    ds = DexGraspNetDataset(shared_sample)
    code = "core-mug-8570d9a8d24cb0acbebd3c0c0c70fb03"
    return ds.load_object(code), ds.grasps(code)[:32]


@pytest.mark.benchmark(group="q1")
def test_q1_contacts_32_grasps(benchmark, mug, hand32):
    obj, g = mug
    P, N, V = benchmark.pedantic(grasp_contacts, args=(hand32, obj, g), rounds=3, iterations=1)
    assert V.sum(1).min() >= 4


@pytest.mark.benchmark(group="q1")
@pytest.mark.parametrize("hull", ["full", "cutting-planes"])
def test_q1_hull_32_grasps(benchmark, mug, hand32, hull):
    obj, g = mug
    P, N, V = grasp_contacts(hand32, obj, g)
    fn = q1_full_hull if hull == "full" else q1_from_contacts

    def hulls():
        return [fn(P[b][V[b]], N[b][V[b]]) for b in range(len(P))]

    q = benchmark.pedantic(hulls, rounds=3, iterations=1)
    assert np.mean(np.array(q) > 0) > 0.9


@pytest.fixture(scope="module")
def mug_gate(shared_sample, hand64):
    """The judge's gate inputs: 64 mug grasps in float64, its 4,096 penetration points."""
    import torch

    from dgtr.data.dexgraspnet import DexGraspNetDataset
    from dgtr.hand.penetration import penetration_points

    ds = DexGraspNetDataset(shared_sample)
    code = "core-mug-8570d9a8d24cb0acbebd3c0c0c70fb03"
    obj = ds.load_object(code)
    return ds.grasps(code, dtype=torch.float64)[:64], penetration_points(obj)


@pytest.mark.benchmark(group="penetration-gate")
@pytest.mark.parametrize("clamped", [False, True], ids=["full", "culled"])
def test_penetration_gate_64_grasps(benchmark, mug_gate, hand64, clamped):
    """The gate's kernel, every (point, primitive) pair vs only those inside a
    primitive's bounding sphere (``object_penetration(clamped=True)``, the judge's)."""
    from dgtr.hand.penetration import object_penetration

    g, pts = mug_gate
    pen = benchmark.pedantic(object_penetration, args=(hand64, g, pts), kwargs=dict(clamped=clamped),
                             rounds=3, iterations=1)
    assert pen.shape == (64,) and (pen > 0).any()
