"""Q1, Pen and diversity on constructed cases with known answers."""
import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from dgtr.grasp import GraspBatch
from dgtr.hand.joints import JOINT_LOWER, JOINT_UPPER
from sim_eval.metrics import diversity as D
from sim_eval.metrics.penetration import eta_np, eta_tb, penetration_cm, penetration_points
from sim_eval.metrics.q1 import _cone_edges, q1, q1_from_contacts, q1_full_hull

from conftest import random_joints, random_rotations


def _tetra():
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float) / math.sqrt(3) * 0.05
    return v, v / np.linalg.norm(v, axis=1, keepdims=True)


def _wrenches(points, normals):
    f = _cone_edges(normals, 1.0, 8).reshape(-1, 3)
    p = np.repeat(points, 8, axis=0)
    return np.concatenate([f, 10 * np.cross(p, f)], 1)


def test_two_opposing_contacts_have_zero_q1():
    p = np.array([[0.05, 0, 0], [-0.05, 0, 0]])
    assert q1_from_contacts(p, p / 0.05) == 0.0  # no torque about the contact axis


def test_tetrahedral_contacts_match_the_support_function():
    """Q1 = min over unit wrench directions d of max_i w_i . d (origin inside the hull).
    Minimise that independently (random starts + Nelder-Mead on the 6-sphere)."""
    p, n = _tetra()
    value = q1_from_contacts(p, n)
    assert 0 < value < 1
    w = _wrenches(p, n)

    def support(x):
        d = x / np.linalg.norm(x)
        return max(0.0, (w @ d).max())

    rng = np.random.default_rng(0)
    starts = rng.normal(size=(20000, 6))
    h = (w @ (starts / np.linalg.norm(starts, axis=1, keepdims=True)).T).max(0)
    assert h.min() >= value - 1e-9  # no direction has less support than Q1
    best = min(minimize(support, starts[i], method="Nelder-Mead",
                        options=dict(xatol=1e-10, fatol=1e-12, maxiter=20000)).fun
               for i in np.argsort(h)[:20])
    assert value <= best <= value * (1 + 3e-3)  # the optimiser approaches the minimum from above


def test_q1_degenerate_and_capped():
    p, n = _tetra()
    assert q1_from_contacts(p[:1], n[:1]) == 0.0  # one contact: flat hull
    assert q1_from_contacts(np.zeros((0, 3)), np.zeros((0, 3))) == 0.0
    # a 6-contact octahedral grasp of a large friction cone set never exceeds the cap
    v = np.concatenate([np.eye(3), -np.eye(3)]) * 0.05
    assert 0 < q1_from_contacts(v, v / 0.05) <= 1.0
    # pushing a set of contacts further from the centre raises the torque lever: Q1 changes
    assert q1_from_contacts(p * 2, n) != pytest.approx(q1_from_contacts(p, n))


def _random_contact_sets(n: int, seed: int = 0):
    """Contact sets a hand could make and some it could not: 1-17 contacts on a sphere of
    random radius with normals tilted off the radial direction, some sets flattened onto a
    plane or a line (degenerate hulls), some with every normal on one side (origin outside)."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        m = int(rng.integers(1, 18))
        d = rng.normal(size=(m, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        kind = i % 4
        if kind == 1:
            d[:, 2] = 0.0  # a ring: coplanar contacts
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        elif kind == 2:
            d[:, 0] = np.abs(d[:, 0]) + 0.5  # all on one side
            d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = d * rng.uniform(0.02, 0.12)
        n_ = d + (0.0 if kind == 3 else 0.4) * rng.normal(size=(m, 3))
        yield p, n_ / np.linalg.norm(n_, axis=1, keepdims=True)


def test_q1_by_cutting_planes_equals_the_full_hull():
    """The cutting-plane Q1 (an incremental hull of a growing subset, module doc) is the
    definition's number: every facet of the whole hull. Zeros and degenerate sets included."""
    values = []
    for p, n in _random_contact_sets(200):
        fast, full = q1_from_contacts(p, n), q1_full_hull(p, n)
        assert fast == pytest.approx(full, abs=1e-9), (len(p), fast, full)
        values.append(full)
    values = np.array(values)
    assert (values == 0).sum() > 25 and (values > 0).sum() > 50  # both branches exercised


def test_q1_by_cutting_planes_equals_the_full_hull_on_the_shared_grasps(shared_sample):
    """Issue 27's check: equal to qhull's whole hull on every shared DexGraspNet grasp to 1e-6."""
    from dgtr.data.dexgraspnet import DexGraspNetDataset
    from dgtr.hand.model import HandModel
    from sim_eval.metrics.q1 import grasp_contacts

    ds, hand, worst, n = DexGraspNetDataset(shared_sample), HandModel(), 0.0, 0
    for code in ds.codes:
        P, N, V = grasp_contacts(hand, ds.load_object(code), ds.grasps(code, dtype=torch.float64))
        for b in range(len(P)):
            worst = max(worst, abs(q1_from_contacts(P[b][V[b]], N[b][V[b]]) - q1_full_hull(P[b][V[b]], N[b][V[b]])))
            n += 1
    assert n > 1000 and worst < 1e-6, (n, worst)


def test_penetration_matches_brute_force(hand64):
    from dgtr.objects.model import ObjectModel
    import trimesh

    obj = ObjectModel([trimesh.creation.box(extents=[1.0, 0.6, 0.4])], dtype=torch.float64)
    g = GraspBatch(torch.tensor([[0.0, 0.02, 0.0], [0.0, 0.3, 0.0]], dtype=torch.float64),
                   random_rotations(2, seed=1), random_joints(2, seed=1), torch.full((2,), 0.1, dtype=torch.float64))
    pts = penetration_points(obj, 512)
    pen = penetration_cm(hand64, obj, g, n_points=512)
    # slow reference: every point against every primitive, one grasp at a time
    T = hand64.link_poses(g)
    for b in range(2):
        sd = torch.stack([hand64.primitive_signed_distance(T[b:b + 1], (pts * 0.1)[None])[0, i] for i in range(512)])
        ref = max(0.0, sd.max().item()) * 100
        assert pen[b] == pytest.approx(ref, abs=1e-9)
    assert pen[0] > 0 and pen[1] == 0.0  # the first hand is jammed into the box, the second is far
    assert eta_np(np.array([0.1, 0.6, 0.49])) == pytest.approx(200 / 3)
    assert eta_tb(np.array([0.0, 0.2])) == 50.0


def test_clamped_penetration_is_the_full_kernel_clamped(hand64):
    """The judge's culled form (only pairs inside a primitive's bounding sphere) gives
    the full kernel's numbers clamped at 0, to rounding, on hands in, near and far from
    a box; the per-link form refuses it."""
    from dgtr.hand.penetration import object_penetration
    from dgtr.objects.model import ObjectModel
    import trimesh

    obj = ObjectModel([trimesh.creation.box(extents=[1.0, 0.6, 0.4])], dtype=torch.float64)
    t = torch.zeros(12, 3, dtype=torch.float64)
    t[:, 1] = torch.linspace(-0.05, 0.35, 12)
    g = GraspBatch(t, random_rotations(12, seed=3), random_joints(12, seed=3), torch.full((12,), 0.1, dtype=torch.float64))
    pts = penetration_points(obj, 1024)
    full = object_penetration(hand64, g, pts, chunk=5)
    culled = object_penetration(hand64, g, pts, clamped=True, chunk=5)
    assert (full > 0).any() and (full < 0).any()  # some hands inside, some clear of it
    torch.testing.assert_close(culled, full.clamp_min(0), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="per_link"):
        object_penetration(hand64, g, pts, clamped=True, per_link=True)


def test_q1_zero_when_penetrating_or_far(hand64):
    from dgtr.objects.model import ObjectModel
    import trimesh

    obj = ObjectModel([trimesh.creation.icosphere()], dtype=torch.float64)
    g = GraspBatch(torch.tensor([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64),
                   random_rotations(2, seed=2), random_joints(2, seed=2), torch.full((2,), 0.08, dtype=torch.float64))
    q = q1(hand64, obj, g, penetration_m=np.array([0.02, 0.0]))
    assert q.tolist() == [0.0, 0.0]  # gated by penetration; no contact within 1 cm
    # the gate is what zeroes the first: a hand inside a sphere touches it all around
    assert q1(hand64, obj, g)[0] > 0


def _batch(t, R, q):
    n = len(t)
    return GraspBatch(torch.as_tensor(t, dtype=torch.float64), torch.as_tensor(R, dtype=torch.float64),
                      torch.as_tensor(q, dtype=torch.float64), torch.ones(n, dtype=torch.float64))


def test_diversity_identical_grasps_occupy_one_bin():
    t = np.tile([[0.1, 0.0, 0.0]], (50, 1))
    R = np.tile(np.eye(3), (50, 1, 1))
    q = np.tile(np.array(JOINT_LOWER) * 0.5 + np.array(JOINT_UPPER) * 0.5, (50, 1))
    m = D.diversity_metrics(_batch(t, R, q))
    assert m["delta_t"] == m["delta_r"] == m["delta_q"] == 100 / 16
    assert m["joint_std"] < 1e-12 and m["pca_diversity"] == 0.0


def test_diversity_spread_grasps_score_higher():
    n = 2000
    rng = np.random.default_rng(0)
    t = rng.normal(size=(n, 3))
    R = random_rotations(n, seed=5).numpy()
    q = random_joints(n, seed=5).numpy()
    m = D.diversity_metrics(_batch(t, R, q))
    assert m["delta_t"] == 100.0 and m["delta_q"] == 100.0
    assert m["delta_r"] == pytest.approx(100 * (16 + 8 + 16) / 48)  # ey spans only [-pi/2, pi/2]
    assert m["pca_diversity"] > 80 and m["joint_std"] > 0.1
    # half the directions -> about half the translation bins
    half = D.delta_t(np.abs(t) * np.array([1, 1, 1]))  # one octant only
    assert 100 / 16 < half < 50


def test_fibonacci_directions_and_binning_edges():
    d = D.fibonacci_sphere()
    assert d.shape == (16, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    # each direction is its own nearest bin
    assert D.delta_t(d) == 100.0
    # out-of-limit joints land in the end bins, not out of range
    q = np.tile(np.array(JOINT_UPPER) + 1.0, (3, 1))
    assert D.delta_q(q) == 100 / 16


def test_grasp_contacts_match_the_exhaustive_reference(hand64):
    """The pruned search picks the same contact per link as exact distances for every point."""
    from dgtr.objects.model import ObjectModel
    from sim_eval.metrics.q1 import grasp_contacts
    import trimesh

    obj = ObjectModel([trimesh.creation.box(extents=[1.0, 0.6, 0.4]),
                       trimesh.creation.icosphere(radius=0.35).apply_translation([0.5, 0, 0])], dtype=torch.float64)
    gen = torch.Generator().manual_seed(4)
    # hands around the object, some touching, some penetrating, some far
    t = torch.randn(12, 3, generator=gen, dtype=torch.float64) * 0.04
    g = GraspBatch(t, random_rotations(12, seed=4), random_joints(12, seed=4), torch.full((12,), 0.1, dtype=torch.float64))
    P, N, V = grasp_contacts(hand64, obj, g)
    T = hand64.link_poses(g)
    p = hand64.surface_points(T)
    sd = obj.signed_distance(p, 0.1)  # (B, 1024) exact, every point
    L = hand64.num_links
    for b in range(12):
        for l in range(L):
            m = hand64.surface_link == l
            best = sd[b, m].max()
            assert V[b, l] == bool(best > -0.01)
            if V[b, l]:
                i = torch.nonzero(m).flatten()[sd[b, m].argmax()]
                _, c, _ = obj.closest(p[b, i][None], 0.1)
                assert np.allclose(P[b, l], c[0].numpy(), atol=1e-9)
    assert V.sum() > 12  # the case is not vacuous
