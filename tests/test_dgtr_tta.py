"""AB-TTA (dgtr.model.tta) and DGTR*'s top-k (dgtr.model.selection), on the bundled mini
benchmark's first test object."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from dgtr.grasp import GraspBatch, proper_rotation_mask
from dgtr.hand.penetration import object_penetration
from dgtr.model.selection import grasp_scores, select_top_k
from dgtr.model.tta import TTAConfig, ab_tta, nearest_cloud_distance, run_ab_tta, stack_clouds

PUSH = 0.007  # m along the palm normal (the palm frame's -y)
CONTACT = 0.005  # m: a contact candidate this close to the mesh counts as touching


@pytest.fixture(scope="module")
def mini():
    from dgtr.data.specs import open_dataset

    ds = open_dataset("mini:test")
    out = []
    for code in ds.codes[:2]:
        obj = ds.load_object(code)
        grasps = ds.grasps(code)
        scale = float(grasps.scale[0])
        assert torch.allclose(grasps.scale, grasps.scale[0])
        out.append(dict(obj=obj, grasps=grasps, scale=scale,
                        cloud=obj.surface_points(4096, seed=0)[0] * scale))  # (4096, 3) at scale
    return out


def pushed(grasps: GraspBatch, depth: float = PUSH) -> GraspBatch:
    """The grasps moved ``depth`` along their palm normal, into the object."""
    return dataclasses.replace(grasps, translation=grasps.translation - depth * grasps.rotation[:, :, 1])


def mesh_contacts(hand, obj, grasps: GraspBatch, scale: float) -> torch.Tensor:
    """``(B,)`` contact candidates within :data:`CONTACT` of the mesh."""
    c = hand.contact_candidates(hand.link_poses(grasps))  # (B, 140, 3)
    return (obj.signed_distance(c, scale).abs() < CONTACT).sum(-1)


# ---------------------------------------------------------------------------------------------- AB-TTA
@pytest.mark.parametrize("moderate", [False, True], ids=["default", "moderated"])
def test_ab_tta_undoes_a_push_and_keeps_the_contacts(hand32, mini, moderate):
    m = mini[0]
    gt = m["grasps"][:3]
    start = pushed(gt)
    dense = m["obj"].surface_points(8192, seed=11, oversample=4)[0]  # normalised, not the cloud TTA sees
    result = run_ab_tta(hand32, start, m["cloud"], TTAConfig(moderate_translation=moderate), history=True)
    before = object_penetration(hand32, start, dense)
    after = object_penetration(hand32, result.grasps, dense)
    assert (before > 0.004).all(), before  # the push did penetrate
    assert (after < 0.5 * before).all() and (after < 0.003).all(), (before, after)
    kept = mesh_contacts(hand32, m["obj"], result.grasps, m["scale"])
    assert (kept >= 0.8 * mesh_contacts(hand32, m["obj"], gt, m["scale"])).all()
    h = result.history
    assert set(h) == {"pen", "dist", "spen", "total", "n_selected"}
    assert all(v.shape == (TTAConfig().steps + 1, 3) for v in h.values())
    # the cloud-based L_pen ends at 1-11% of its start, the translation free or frozen
    assert (h["total"][-1] < h["total"][0]).all() and (h["pen"][-1] < 0.2 * h["pen"][0]).all()


def test_translation_moderation(hand32, mini):
    m = mini[0]
    start = pushed(m["grasps"][:2])
    cfg = TTAConfig(steps=5, moderate_translation=True)
    frozen = ab_tta(hand32, start, m["cloud"], cfg)
    assert torch.equal(frozen.translation, start.translation)
    assert not torch.equal(frozen.joints, start.joints) and not torch.equal(frozen.rotation, start.rotation)
    for free in (dataclasses.replace(cfg, beta_t=1.0), dataclasses.replace(cfg, moderate_translation=False),
                 TTAConfig(steps=5)):  # the default: the full translation step
        moved = ab_tta(hand32, start, m["cloud"], free)
        assert (moved.translation - start.translation).norm(dim=-1).min() > 1e-4
    half = ab_tta(hand32, start, m["cloud"], dataclasses.replace(cfg, beta_t=0.1))
    full = ab_tta(hand32, start, m["cloud"], dataclasses.replace(cfg, beta_t=1.0))
    assert (half.translation - start.translation).norm() < 0.5 * (full.translation - start.translation).norm()


def test_joints_stay_in_limits_and_rotations_proper(hand32, mini):
    from dgtr.hand.joints import joint_limits

    m = mini[0]
    start = pushed(m["grasps"][:2], 0.01)
    lo, hi = joint_limits()
    start = dataclasses.replace(start, joints=torch.stack([lo, hi]))  # on the limits, fingers in the object
    out = ab_tta(hand32, start, m["cloud"], TTAConfig(steps=10, lr_joints=0.05, lr_rotation=0.05, beta_t=1.0))
    assert not torch.equal(out.joints, start.joints)
    assert (out.joint_violation() == 0).all()
    assert proper_rotation_mask(out.rotation).all() and out.valid_mask().all()
    assert torch.equal(out.scale, start.scale)


def test_invalid_grasps_come_back_unchanged(hand32, mini):
    m = mini[0]
    g = pushed(m["grasps"][:3])
    t, R = g.translation.clone(), g.rotation.clone()
    t[0, 1] = torch.nan
    R[2] = 2 * R[2]  # not a rotation
    start = GraspBatch(t, R, g.joints.clone(), g.scale.clone())
    out = ab_tta(hand32, start, m["cloud"], TTAConfig(steps=5, beta_t=1.0))
    for name in ("translation", "rotation", "joints", "scale"):
        a, b = getattr(out, name)[[0, 2]], getattr(start, name)[[0, 2]]
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)
    assert not torch.equal(out.joints[1], start.joints[1])
    hist = run_ab_tta(hand32, start, m["cloud"], TTAConfig(steps=2), history=True).history
    assert hist["total"][:, [0, 2]].isnan().all() and hist["total"][:, 1].isfinite().all()


def test_vanilla_and_generalised_distance_differ(hand32, mini):
    m = mini[0]
    start = pushed(m["grasps"][:2])
    cfg = TTAConfig(steps=30, tau=0.004)
    van = run_ab_tta(hand32, start, m["cloud"], dataclasses.replace(cfg, distance="vanilla"), history=True)
    gen = run_ab_tta(hand32, start, m["cloud"], cfg, history=True)
    cloud = m["cloud"][None].expand(2, -1, -1)

    def near(g: GraspBatch) -> torch.Tensor:
        return nearest_cloud_distance(hand32.contact_candidates(hand32.link_poses(g)), cloud) < cfg.tau

    left = near(start) & ~near(van.grasps)  # keypoints that started near and moved away
    assert left.sum(-1).min() > 0
    assert not torch.allclose(van.grasps.joints, gen.grasps.joints)
    coarse = near(start).sum(-1)
    assert (gen.history["n_selected"] >= coarse).all()  # the coarse contacts stay selected
    assert (van.history["n_selected"][0] == coarse).all()


def test_batched_equals_per_grasp(hand64, mini):
    # two objects, clouds of different sizes (padded), translation moving, float64
    a, b = mini
    grasps = GraspBatch.cat([pushed(a["grasps"][:2]), pushed(b["grasps"][:1])]).to(dtype=torch.float64)
    clouds = [a["cloud"].double(), a["cloud"].double(), b["cloud"][:3000].double()]
    cfg = TTAConfig(steps=8, beta_t=0.5)
    batched = ab_tta(hand64, grasps, clouds, cfg)
    chunked = ab_tta(hand64, grasps, clouds, dataclasses.replace(cfg, chunk=2))
    for i in range(3):
        one = ab_tta(hand64, grasps[i], clouds[i][None], cfg)
        for name in ("translation", "rotation", "joints"):
            torch.testing.assert_close(getattr(batched, name)[i:i + 1], getattr(one, name), rtol=0, atol=1e-10)
            torch.testing.assert_close(getattr(chunked, name)[i:i + 1], getattr(one, name), rtol=0, atol=1e-10)
    assert not torch.equal(batched.joints, grasps.joints)


def test_stack_clouds_and_config_errors():
    c = torch.zeros(5, 3)
    assert stack_clouds(c, 4).shape == (4, 5, 3)
    padded = stack_clouds([c, torch.ones(2, 3)], 2)
    assert padded.shape == (2, 5, 3) and (padded[1, 2:].norm(dim=-1) > 100).all()
    with pytest.raises(ValueError, match="points"):
        stack_clouds(torch.zeros(3, 5, 3), 4)
    with pytest.raises(ValueError, match="distance"):
        TTAConfig(distance="signed")
    with pytest.raises(ValueError, match="optimiser"):
        TTAConfig(optimiser="lbfgs")
    with pytest.raises(ValueError, match="beta_t"):
        TTAConfig(beta_t=-1.0)


def test_nearest_cloud_distance_matches_cdist():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(3, 7, 3, generator=g, dtype=torch.float64)
    p = torch.randn(3, 50, 3, generator=g, dtype=torch.float64)
    q.requires_grad_(True)
    d = nearest_cloud_distance(q, p)
    torch.testing.assert_close(d, torch.cdist(q, p).amin(-1))
    d.sum().backward()
    assert torch.isfinite(q.grad).all()


# ---------------------------------------------------------------------------------------------- DGTR*
def palm_centre(hand, grasps: GraspBatch) -> torch.Tensor:
    """``(B, 3)`` the centre of the palm box, object frame: deep inside the hand."""
    T_palm_geom = torch.as_tensor(hand.primitives.T_link_geom[0], dtype=hand.dtype)  # the palm box, link 0
    T_obj_geom = hand.link_poses(grasps)[:, 0] @ T_palm_geom
    return T_obj_geom[:, :3, 3]


def test_select_a_far_grasp_never_beats_a_touching_one(hand32, mini):
    m = mini[0]
    gt = m["grasps"][:2]
    far = dataclasses.replace(gt[:1], translation=gt.translation[:1] + 1.0)
    deep = pushed(gt[1:2], 0.012)
    grasps = GraspBatch.cat([far, deep, gt[:1]])
    s = grasp_scores(hand32, grasps, m["cloud"])
    assert s["contacts"][0] == 0 and (s["contacts"][1:] > 0).all() and s["penetration"][1] > 0.008
    assert select_top_k(hand32, grasps, m["cloud"], torch.tensor([0, 0, 0]), k=2).tolist() == [2, 1]
    assert select_top_k(hand32, grasps[:2], m["cloud"], torch.tensor([0, 0]), k=1).tolist() == [1]


def test_select_equal_contacts_less_penetration_wins(hand32, mini):
    m = mini[0]
    g = GraspBatch.cat([m["grasps"][:1]] * 2)
    inside = palm_centre(hand32, g[:1])  # one extra cloud point in the palm: deeper, same contacts
    clouds = [torch.cat([m["cloud"], inside]), m["cloud"]]
    s = grasp_scores(hand32, g, clouds)
    assert s["contacts"][0] == s["contacts"][1] and s["penetration"][0] > s["penetration"][1] + 0.005
    assert select_top_k(hand32, g, clouds, torch.tensor([5, 5]), k=1).tolist() == [1]


def test_select_per_group_k_matches_a_reference_loop(hand32, mini):
    a, b = mini
    grasps = GraspBatch.cat([a["grasps"][:5], pushed(a["grasps"][5:7]), b["grasps"][:2], b["grasps"][2:3]])
    t = grasps.translation.clone()
    t[3] = torch.nan  # invalid: never kept
    grasps = dataclasses.replace(grasps, translation=t)
    group = torch.tensor([3] * 7 + [9, 9] + [1])  # ids need not be contiguous
    clouds = torch.stack([a["cloud"]] * 7 + [b["cloud"]] * 3)
    for k in (0, 1, 4, 10):
        out = select_top_k(hand32, grasps, clouds, group, k=k).tolist()
        s = grasp_scores(hand32, grasps, clouds)
        ref = []
        for gid in sorted(set(group.tolist())):
            members = [i for i in range(len(grasps)) if group[i] == gid and grasps.valid_mask()[i]]
            members.sort(key=lambda i: (-float(s["score"][i]), float(s["penetration"][i]), i))
            ref += members[:k]
        assert out == ref, k
        assert 3 not in out
    assert len(select_top_k(hand32, grasps, clouds, group, k=4)) == 4 + 2 + 1  # fewer than k: all of them
