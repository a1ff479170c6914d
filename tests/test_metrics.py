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


#: one GraspTTA grasp of Table 1 (mini:test proc-box-101, scale 0.1, grasp 10): its 16
#: contacts, on which qhull without facet merging ("Q0") stops with a precision error
#: (QH6115) while its default options build the hull
_QHULL_Q0_FAILS_POINTS = np.array([
    [-0.03832005336880684, 0.06832509487867355, -0.02874063514173031],
    [-0.07465214282274246, 0.012088836170732975, -0.01924125663936138],
    [-0.07166151702404022, 0.01215309090912342, -0.02008579485118389],
    [-0.05637108162045479, -0.0026217580307275057, 0.008506556041538715],
    [-0.05186812952160835, 0.005581513978540897, -0.02577131986618042],
    [-0.06038656458258629, -0.0037965045776218176, -0.0234918724745512],
    [-0.0437878780066967, -0.01770782843232155, -0.0032718018628656864],
    [-0.04227009788155556, -0.012647136114537716, -0.028734607622027397],
    [-0.03704354912042618, -0.030388209968805313, -0.027451613917946815],
    [-0.039884116500616074, -0.027852719649672508, -0.028176212683320045],
    [-0.015595108270645142, -0.027512138709425926, -0.03647924214601517],
    [-0.0232077669352293, -0.0362606942653656, -0.03444721922278404],
    [-0.021988291293382645, -0.04598810896277428, -0.034925367683172226],
    [-0.025676771998405457, 0.08232654631137848, -0.00428024074062705],
    [-0.024601440876722336, 0.08359906822443008, 0.014298590831458569],
    [-0.03411105275154114, 0.06065100431442261, 0.050985198467969894],
])
_QHULL_Q0_FAILS_NORMALS = np.array([
    [-0.27200573682785034, 0.013199584558606148, -0.9622050523757935],
    [-0.27200430631637573, 0.013193708844482899, -0.9622055292129517],
    [-0.27200645208358765, 0.013198122382164001, -0.9622048735618591],
    [-0.6802142262458801, -0.7099089622497559, 0.18258684873580933],
    [-0.27200502157211304, 0.013198373839259148, -0.9622052907943726],
    [-0.2720041275024414, 0.013195797801017761, -0.9622055888175964],
    [-0.6802273988723755, -0.7099044919013977, 0.18255478143692017],
    [-0.2720046043395996, 0.013200200162827969, -0.9622053503990173],
    [-0.680239737033844, -0.7098976969718933, 0.1825353503227234],
    [-0.6802219748497009, -0.7099077701568604, 0.18256226181983948],
    [-0.2720041573047638, 0.013198244385421276, -0.9622055888175964],
    [-0.2719999849796295, 0.013187524862587452, -0.9622069001197815],
    [-0.27198314666748047, 0.013207029551267624, -0.9622113108634949],
    [0.6802279353141785, 0.7099040746688843, -0.1825546771287918],
    [-0.680661141872406, 0.70417720079422, 0.2020764946937561],
    [0.2720034122467041, -0.01319853588938713, 0.962205708026886],
])


def test_the_whole_hull_survives_a_qhull_precision_error():
    """A precision error is not a flat set: the definition retries with qhull's merging
    options instead of scoring 0 (it scored 0 before, and the cutting planes 0.222)."""
    p, n = _QHULL_Q0_FAILS_POINTS, _QHULL_Q0_FAILS_NORMALS
    full = q1_full_hull(p, n)
    assert full == pytest.approx(0.2221240744, abs=1e-8)
    assert q1_from_contacts(p, n) == pytest.approx(full, abs=1e-9)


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
