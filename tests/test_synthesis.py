"""DexGraspNet energy terms on hand-worked cases; the optimiser lowers energy, deterministically."""
import numpy as np
import pytest
import torch
import trimesh

from dgtr.objects.mesh import normalize_dexgraspnet
from dgtr.objects.model import ObjectModel
from dgtr.synthesis.energy import DEXGRASPNET_WEIGHTS, WEIGHTS, HandPose, force_closure_energy, grasp_energy
from dgtr.synthesis.optimizer import GRASP_CENTRE_PALM, SynthesisConfig, initialize_grasps, synthesize


@pytest.fixture(scope="module")
def box():
    m, _, _ = normalize_dexgraspnet(trimesh.creation.box(extents=[1.0, 0.6, 0.4]))
    return ObjectModel([m.convex_hull], dtype=torch.float64)


def test_force_closure_energy_hand_worked():
    x = torch.tensor([[[0.05, 0, 0], [-0.05, 0, 0]]], dtype=torch.float64)
    n = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0]]], dtype=torch.float64)
    assert force_closure_energy(x, n).item() == pytest.approx(0.0)  # antipodal: balanced
    same = torch.tensor([[[1.0, 0, 0], [1.0, 0, 0]]], dtype=torch.float64)
    assert force_closure_energy(x, same).item() == pytest.approx(4.0)  # |2 n|^2, no torque
    # offset pair: forces cancel, torques do not: |x1 x n1 + x2 x n2|^2
    x2 = torch.tensor([[[0.05, 0.01, 0], [-0.05, -0.01, 0]]], dtype=torch.float64)
    tau = np.cross([0.05, 0.01, 0], [1, 0, 0]) + np.cross([-0.05, -0.01, 0], [-1, 0, 0])
    assert force_closure_energy(x2, n).item() == pytest.approx(float((tau ** 2).sum()))


def test_energy_terms(hand64, box):
    cfg = SynthesisConfig()
    g = initialize_grasps(box, 6, 0.1, config=cfg, generator=torch.Generator().manual_seed(0))
    contact = torch.zeros(6, 4, dtype=torch.long)
    pts, _ = box.surface_points(256)
    terms = grasp_energy(hand64, box, g, contact, pts)
    assert set(terms) == set(WEIGHTS) | {"total"} and all(v.shape == (6,) for v in terms.values())
    total = sum(WEIGHTS[k] * terms[k] for k in WEIGHTS)
    assert torch.allclose(terms["total"], total)
    # E_dis is the object distance of the chosen candidates: all four are candidate 0 here
    x = hand64.contact_candidates(hand64.link_poses(g))[:, 0]
    assert torch.allclose(terms["E_dis"], 4 * box.signed_distance(x, 0.1).abs())
    assert (terms["E_pen"] == 0).sum() >= 4  # initial hands are (mostly) outside the object
    with pytest.raises(KeyError, match="weights"):
        grasp_energy(hand64, box, g, contact, pts, weights={"E_fc": 1.0})


def test_initial_hands_face_the_object(box):
    cfg = SynthesisConfig()
    g = initialize_grasps(box, 64, 0.1, config=cfg, generator=torch.Generator().manual_seed(1))
    centre = (g.rotation @ torch.tensor(GRASP_CENTRE_PALM, dtype=torch.float64)) + g.translation
    d = -box.signed_distance(centre, 0.1)
    assert (d > 0.015).all() and (d < 0.05).all()  # grasp centre just outside the object
    palm_front = -g.rotation[:, :, 1]  # the palm faces its local -y
    to_obj = torch.nn.functional.normalize(-centre, dim=1)
    assert (torch.einsum("bi,bi->b", palm_front, to_obj) > 0.3).all()
    assert g.validate() is g  # joints within limits, proper rotations


def test_optimizer_lowers_energy_and_is_deterministic(hand64, box):
    cfg = SynthesisConfig(n_steps=40, n_object_points=128)

    def run(seed):
        gen = torch.Generator().manual_seed(seed)
        init = initialize_grasps(box, 8, 0.1, config=cfg, generator=gen)
        return synthesize(hand64, box, init, config=cfg, generator=gen)

    out, terms, curve = run(0)
    assert curve.shape == (41, 8)
    assert np.median(curve[-1]) < 0.7 * np.median(curve[0])
    assert (curve[1:] <= curve[:-1] + 1e-9).mean() > 0.5  # mostly downhill (Metropolis may go up)
    out2, _, curve2 = run(0)
    assert np.array_equal(curve, curve2) and torch.equal(out.joints, out2.joints)
    assert not np.array_equal(curve, run(1)[2])


def test_hand_pose_packing_round_trip(box):
    g = initialize_grasps(box, 4, 0.1, config=SynthesisConfig(), generator=torch.Generator().manual_seed(2))
    back = HandPose(HandPose.pack(g), g.scale).grasps()
    assert torch.allclose(back.rotation, g.rotation) and torch.allclose(back.joints, g.joints)
    with pytest.raises(ValueError, match=r"x: expected shape \(B, 31\)"):
        HandPose(torch.zeros(2, 30), torch.ones(2))


def test_pruned_penetration_energy_is_exact(hand64, box):
    from dgtr.hand.penetration import penetration_energy

    g = initialize_grasps(box, 6, 0.1, config=SynthesisConfig(), generator=torch.Generator().manual_seed(3))
    t = g.translation.clone()
    t[:3] *= 0.3  # pull three hands into the box
    x = HandPose.pack(type(g)(t, g.rotation, g.joints, g.scale)).requires_grad_(True)
    pts, _ = box.surface_points(256)
    scaled = pts[None] * 0.1

    def full(x):
        T = hand64.link_poses(HandPose(x, g.scale).grasps())
        return hand64.signed_distance(T, scaled.expand(6, -1, -1)).clamp_min(0).sum(-1)

    def pruned(x):
        T = hand64.link_poses(HandPose(x, g.scale).grasps())
        return penetration_energy(hand64, T, scaled.expand(6, -1, -1))

    a, b = full(x), pruned(x)
    assert torch.allclose(a, b) and (a[:3] > 0).any()
    ga, = torch.autograd.grad(a.sum(), x)
    gb, = torch.autograd.grad(b.sum(), x)
    assert torch.allclose(ga, gb)


def test_hand_in_object_energy_is_exact_sum_of_piece_depths(hand64, box):
    from dgtr.synthesis.energy import hand_in_object_energy

    g = initialize_grasps(box, 6, 0.1, config=SynthesisConfig(), generator=torch.Generator().manual_seed(3))
    x = HandPose.pack(g)
    x[:, :3] += (g.rotation @ torch.tensor([0.0, -0.03, 0.0], dtype=torch.float64))  # palm pushed into the box
    x.requires_grad_(True)
    gg = HandPose(x, g.scale).grasps()
    T = hand64.link_poses(gg)
    e = hand_in_object_energy(hand64, box, T, gg.scale)
    dense = box.piece_depth(hand64.surface_points(T), gg.scale[:, None]).sum(-1)  # every point, differentiable
    assert (dense > 0).sum() >= 3 and torch.allclose(e, dense)
    (ga,) = torch.autograd.grad(e.sum(), x, retain_graph=True)
    (gb,) = torch.autograd.grad(dense.sum(), x)
    assert torch.allclose(ga, gb)
    terms = grasp_energy(hand64, box, gg, torch.zeros(6, 4, dtype=torch.long), box.surface_points(64)[0])
    assert torch.allclose(terms["E_hpen"], dense)
    dex = grasp_energy(hand64, box, gg, torch.zeros(6, 4, dtype=torch.long), box.surface_points(64)[0],
                       weights=DEXGRASPNET_WEIGHTS)
    assert (dex["E_hpen"] == 0).all() and torch.allclose(dex["total"], terms["total"] - 100 * dense)


def test_hand_in_object_energy_exact_on_overlapping_pieces(hand64):
    """Two overlapping boxes (an L): the sparse energy (points inside, one plane each)
    equals piece_depth summed over every hand point, value and gradient."""
    import trimesh

    from dgtr.objects.model import ObjectModel
    from dgtr.synthesis.energy import hand_in_object_energy

    a = trimesh.creation.box(extents=[0.8, 0.4, 0.4])
    b = trimesh.creation.box(extents=[0.4, 0.4, 0.8])
    b.apply_translation([-0.2, 0, 0.2])
    obj = ObjectModel([a, b], dtype=torch.float64)
    g = initialize_grasps(obj, 8, 0.1, config=SynthesisConfig(), generator=torch.Generator().manual_seed(4))
    x = HandPose.pack(g)
    x[:, :3] += (g.rotation @ torch.tensor([0.0, -0.04, 0.0], dtype=torch.float64))
    x.requires_grad_(True)
    gg = HandPose(x, g.scale).grasps()
    T = hand64.link_poses(gg)
    e = hand_in_object_energy(hand64, obj, T, gg.scale)
    dense = obj.piece_depth(hand64.surface_points(T), gg.scale[:, None]).sum(-1)
    assert (e > 0).sum() >= 4 and torch.allclose(e, dense)
    (ga,) = torch.autograd.grad(e.sum(), x, retain_graph=True)
    (gb,) = torch.autograd.grad(dense.sum(), x)
    assert torch.allclose(ga, gb)


def test_synthesized_joints_are_inside_the_limits(hand64, box):
    """What synthesis emits is a pose the MJCF hand can take: joints clamped into the
    limits, energy terms at that pose (the steps themselves may leave the limits)."""
    import dataclasses

    from dgtr.hand.joints import joint_limits

    cfg = SynthesisConfig(n_steps=2, n_object_points=128)
    gen = torch.Generator().manual_seed(0)
    init = initialize_grasps(box, 4, 0.1, config=cfg, generator=gen)
    lo, hi = joint_limits(dtype=torch.float64)
    outside = init.joints.clone()
    outside[:2] = hi + 0.3  # two hands start beyond every upper limit
    outside[2:] = lo - 0.3
    init = dataclasses.replace(init, joints=outside)
    out, terms, _ = synthesize(hand64, box, init, config=cfg, generator=gen)
    assert out.joint_violation().max().item() == 0.0
    assert out.validate() is out
    assert (terms["E_joints"] == 0).all()
    assert (out.joints == hi).any() and (out.joints == lo).any()  # clamped, not moved inside
