"""GraspBatch: DexGraspNet qpos round trips, joint normalisation, validation errors."""
import dataclasses

import numpy as np
import pytest
import torch

from dgtr.grasp import GraspBatch, GraspValidationError
from dgtr.hand.joints import JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, denormalize_joints, normalize_joints

from conftest import random_joints, random_rotations


def _batch(n=16, seed=0):
    return GraspBatch(torch.randn(n, 3, dtype=torch.float64) * 0.1, random_rotations(n, seed=seed),
                      random_joints(n, seed=seed), torch.full((n,), 0.08, dtype=torch.float64))


def test_qpos_round_trip():
    g = _batch()
    qpos = g.to_qpos()
    assert len(qpos) == 16 and len(qpos[0]) == 28
    assert set(qpos[0]) == set(JOINT_NAMES) | {"WRJTx", "WRJTy", "WRJTz", "WRJRx", "WRJRy", "WRJRz"}
    back = GraspBatch.from_qpos(qpos, g.scale.tolist(), dtype=torch.float64)
    for f in dataclasses.fields(GraspBatch):
        assert torch.allclose(getattr(back, f.name), getattr(g, f.name), atol=1e-9), f.name


def test_qpos_values_land_in_the_right_slots():
    q = {k: 0.0 for k in JOINT_NAMES}
    q.update(WRJTx=0.1, WRJTy=-0.2, WRJTz=0.3, WRJRx=0.0, WRJRy=0.0, WRJRz=np.pi / 2, **{"robot0:THJ0": -0.5})
    g = GraspBatch.from_qpos([q], 0.1, dtype=torch.float64)
    assert g.translation.tolist() == [[0.1, -0.2, 0.3]]
    assert torch.allclose(g.rotation[0], torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64), atol=1e-12)
    assert g.joints[0, JOINT_NAMES.index("robot0:THJ0")] == -0.5 and g.joints[0, -1] == -0.5


def test_missing_qpos_key_is_named():
    q = {k: 0.0 for k in JOINT_NAMES}
    with pytest.raises(GraspValidationError, match="WRJTx"):
        GraspBatch.from_qpos([q], 0.1)


def test_joint_normalisation_round_trip():
    q = random_joints(64)
    u = normalize_joints(q)
    assert (u >= 0).all() and (u <= 1).all()
    assert torch.allclose(denormalize_joints(u), q, atol=1e-12)
    lo = torch.tensor(JOINT_LOWER, dtype=torch.float64)
    assert torch.allclose(normalize_joints(lo), torch.zeros(22, dtype=torch.float64))


def test_joint_limits_match_the_mjcf(hand64):
    m = hand64.mj_model
    assert tuple(m.joint(i).name for i in range(m.njnt)) == JOINT_NAMES
    assert np.allclose(m.jnt_range[:, 0], JOINT_LOWER) and np.allclose(m.jnt_range[:, 1], JOINT_UPPER)


@pytest.mark.parametrize("field,value,match", [
    ("translation", torch.zeros(4, 2), r"translation: expected shape \(B, 3\)"),
    ("rotation", torch.zeros(4, 3), r"rotation: expected shape \(4, 3, 3\)"),
    ("joints", torch.zeros(4, 21), r"joints: expected shape \(4, 22\)"),
    ("scale", torch.zeros(3), r"scale: expected shape \(4,\)"),
])
def test_wrong_shapes_raise(field, value, match):
    kw = dict(translation=torch.zeros(4, 3), rotation=torch.eye(3).expand(4, 3, 3), joints=torch.zeros(4, 22),
              scale=torch.ones(4))
    kw[field] = value
    with pytest.raises(GraspValidationError, match=match):
        GraspBatch(**kw)


def test_non_finite_and_bad_rotation_raise():
    g = _batch(8)
    t = g.translation.clone(); t[3, 1] = float("nan")
    with pytest.raises(GraspValidationError, match=r"translation: non-finite.*\[3\]"):
        dataclasses.replace(g, translation=t).validate()
    q = g.joints.clone(); q[5, 0] = float("inf")
    with pytest.raises(GraspValidationError, match=r"joints: non-finite.*\[5\]"):
        dataclasses.replace(g, joints=q).validate()
    R = g.rotation.clone(); R[2] *= 2
    with pytest.raises(GraspValidationError, match=r"rotation: not a proper rotation.*\[2\]"):
        dataclasses.replace(g, rotation=R).validate()


def test_joint_limits_reported_and_clamped_only_when_asked():
    g = _batch(4)
    q = g.joints.clone(); q[1, JOINT_NAMES.index("robot0:FFJ2")] = 2.0
    bad = dataclasses.replace(g, joints=q)
    with pytest.raises(GraspValidationError, match=r"robot0:FFJ2 = 2.0000.*clamp=True"):
        bad.validate()
    assert bad.joint_violation()[1].max().item() == pytest.approx(2.0 - 1.571)
    fixed = bad.validate(clamp=True)
    assert fixed.joints[1, JOINT_NAMES.index("robot0:FFJ2")] == pytest.approx(1.571)
    assert torch.equal(bad.joints, q)  # the original is untouched


def test_quaternion_constructor_and_indexing():
    g = _batch(6)
    g2 = GraspBatch.from_quaternion(g.translation, g.quaternion, g.joints, 0.08)
    assert torch.allclose(g2.rotation, g.rotation, atol=1e-9)
    assert len(g[2:4]) == 2 and len(g[0]) == 1
    assert len(GraspBatch.cat([g, g[1:3]])) == 8


def test_valid_mask_agrees_with_validate():
    from dgtr.grasp import GraspValidationError

    B = 5
    g = GraspBatch(torch.zeros(B, 3), torch.eye(3).repeat(B, 1, 1), torch.zeros(B, 22), torch.full((B,), 0.1))
    t, R, s = g.translation.clone(), g.rotation.clone(), g.scale.clone()
    t[1, 0] = float("nan")
    R[2] = torch.diag(torch.tensor([1.0, 1.0, -1.0]))  # a reflection
    R[3] *= 1.01  # not orthonormal
    s[4] = -0.1
    bad = GraspBatch(t, R, g.joints, s)
    assert bad.valid_mask().tolist() == [True, False, False, False, False]
    for i in range(B):
        one = bad[i]
        if one.valid_mask().item():
            one.validate()
        else:
            with pytest.raises(GraspValidationError):
                one.validate()


def test_group_by_scale_matches_a_loop():
    from dgtr.grasp import group_by_scale, scale_key

    rng = np.random.default_rng(0)
    for trial in range(100):
        s = rng.choice([0.06, 0.08, 0.1, 0.1 + 1e-9, 0.12, 0.15000001], size=rng.integers(0, 30))
        index = None if trial % 2 else rng.permutation(len(s))[: len(s) // 2]
        ref: dict[float, list[int]] = {}
        for b in (range(len(s)) if index is None else index):
            ref.setdefault(scale_key(s[b]), []).append(int(b))
        got = group_by_scale(s, index)
        assert list(got) == sorted(ref) and all(got[k].tolist() == ref[k] for k in ref)
