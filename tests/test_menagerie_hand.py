"""DexGraspBench's hand and rules in the judge (issue 27): the Menagerie ShadowHand, the
joint map, and the protocol fields that reproduce DexGraspBench's evaluator. CPU, seconds.

The Menagerie hand is fetched by ``scripts/setup.sh`` (``bench assets fetch``); tests that simulate it skip when it is absent,
except in CI (``DGTR_CI=1``), where they fail.
"""
from __future__ import annotations

import dataclasses
import os

import mujoco
import numpy as np
import pytest
import torch

from dgtr.errors import UsageError
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import JOINT_NAMES
from dgtr.hand.model import _compiled_model
from sim_eval.physics import menagerie_hand
from sim_eval.physics.hold import SceneCache, prepare_grasps, six_direction_test
from sim_eval.physics.protocol import get_protocol
from sim_eval.physics.scene import build_scene
from sim_eval.physics.simulate import hold_directions


def _have_menagerie() -> bool:
    try:
        menagerie_hand.menagerie_xml()
        return True
    except UsageError:
        return False


#: skips where the hand is not fetched, except in CI (DGTR_CI=1: scripts/setup.sh fetches it)
needs_menagerie = pytest.mark.skipif(not _have_menagerie() and os.environ.get("DGTR_CI") != "1",
                                     reason="Menagerie's ShadowHand is not fetched "
                                     "(bench assets fetch)")


@pytest.fixture
def hand(judge_hands):
    return judge_hands


@pytest.fixture
def box(box6):
    return box6


def _grasp(translation, joints=None) -> GraspBatch:
    t = torch.as_tensor(translation, dtype=torch.float64).reshape(1, 3)
    q = torch.zeros(1, 22, dtype=torch.float64) if joints is None else joints.reshape(1, 22)
    return GraspBatch(t, torch.eye(3, dtype=torch.float64)[None], q, torch.ones(1, dtype=torch.float64))


# ---------------------------------------------------------------- the hand and the map
@needs_menagerie
def test_joint_map_puts_every_finger_body_where_dexgraspnet_does():
    """Both hands at the same DexGraspNet joints: each Menagerie body sits where
    DexGraspNet's namesake does, in the palm frame. A wrong permutation or sign moves a
    finger by centimetres; the two hands' own link lengths differ by 1.8 mm (little
    finger, whose metacarpal is placed differently) and 0.4 mm (thumb)."""
    dgn = _compiled_model()
    dd = mujoco.MjData(dgn)
    men = mujoco.MjModel.from_xml_string(menagerie_hand.menagerie_xml())
    md = mujoco.MjData(men)
    perm, sign = menagerie_hand.joint_map()
    assert sorted(perm.tolist()) == list(range(22))
    lo, hi = dgn.jnt_range[:, 0], dgn.jnt_range[:, 1]
    rng = np.random.default_rng(0)
    worst: dict[str, float] = {}
    for _ in range(50):
        q = rng.uniform(lo, hi)
        dd.qpos[:] = q
        mujoco.mj_kinematics(dgn, dd)
        for k, name in enumerate(menagerie_hand.MENAGERIE_JOINTS):
            md.qpos[men.joint(name).qposadr[0]] = sign[k] * q[perm[k]]
        mujoco.mj_kinematics(men, md)
        for b in range(1, dgn.nbody):
            name = dgn.body(b).name.replace("robot0:", "rh_")
            if name.endswith("metacarpal"):
                continue  # placed differently on the two hands (28 mm apart at rest)
            c = men.body(name).id
            worst[name] = max(worst.get(name, 0.0), float(np.linalg.norm(dd.xpos[b] - md.xpos[c])))
    for name, err in worst.items():
        limit = 2e-3 if name.startswith("rh_lf") else 5e-4 if name.startswith("rh_th") else 1e-5
        assert err < limit, (name, err)


def test_ctrl_map_couples_each_fingers_distal_joints():
    C = menagerie_hand.ctrl_map()
    assert C.shape == (18, 22)
    assert (np.abs(C).sum(axis=0) == 1).all()  # every DexGraspNet joint drives exactly one actuator
    for f in ("FF", "MF", "RF", "LF"):  # DexGraspNet's J1 and J0 share one tendon actuator
        j1, j0 = JOINT_NAMES.index(f"robot0:{f}J1"), JOINT_NAMES.index(f"robot0:{f}J0")
        row = np.flatnonzero(C[:, j1])
        assert row.tolist() == np.flatnonzero(C[:, j0]).tolist() and C[row, j1] == C[row, j0] == 1
    flips = [JOINT_NAMES[i] for i in np.flatnonzero(C.sum(axis=0) < 0)]
    assert sorted(flips) == sorted(menagerie_hand.FLIPPED)


def test_a_missing_hand_says_how_to_fetch_it(tmp_path, monkeypatch):
    monkeypatch.setenv("DGTR_MENAGERIE_SHADOW_HAND", str(tmp_path))
    menagerie_hand.menagerie_xml.cache_clear()
    try:
        with pytest.raises(UsageError, match="bench assets fetch"):
            menagerie_hand.menagerie_xml()
    finally:
        monkeypatch.delenv("DGTR_MENAGERIE_SHADOW_HAND")
        menagerie_hand.menagerie_xml.cache_clear()


@needs_menagerie
def test_dexgraspbench_scene_is_its_hand_with_its_settings(box):
    p = get_protocol("dexgraspbench")
    scene = build_scene(box.scaled_pieces(1.0), scale=1.0, protocol=p)
    m = scene.model
    assert m.nu == 18 and m.ntendon == 4 and scene.ctrl_map.shape == (18, 22)
    # every collision geom of DexGraspBench's hand: 8 palm boxes, 4 knuckle cylinders (the MJX
    # copy had turned them off), 12 finger links, the little finger's metacarpal, 6 thumb geoms
    assert len(scene.hand_geoms) == 31
    assert {m.body(m.geom_bodyid[g]).name for g in scene.hand_geoms} >= {"rh_ffknuckle", "rh_lfknuckle"}
    assert np.allclose(m.actuator_gainprm[:, 0], 5.0) and np.allclose(m.actuator_forcerange, [-3.0, 3.0])
    assert not m.actuator_ctrllimited.any() and m.jnt_limited[:22].all()  # joint_limits = "simulated"
    hand, obj = scene.hand_geoms, scene.object_geoms
    assert np.allclose(m.geom_solref[hand], [0.005, 1.0]) and np.allclose(m.geom_solref[obj], [0.02, 1.0])
    assert np.allclose(m.dof_frictionloss[:22], 0.01) and np.allclose(m.dof_damping[:22], 0.05)
    assert scene.object_mass == pytest.approx(0.1, rel=1e-6)
    # the fixed palm's children are excluded as MuJoCo's parent filter would for a free hand:
    # at rest, no hand-hand contact at all
    d = scene.data
    mujoco.mj_resetData(m, d)
    d.qpos[scene.object_qpos_adr:scene.object_qpos_adr + 3] = [0.0, 0.0, 1.0]  # the object far away
    mujoco.mj_forward(m, d)
    assert d.ncon == 0


@needs_menagerie
def test_dexgraspbench_holds_validated_grasps_and_drops_them_with_the_palm_moved_away(shared_sample):
    """On DexGraspNet's banana (DexGraspBench's evaluator holds 47% of its grasps in all
    six directions): the Menagerie-hand judge holds some of 16, and none in all six once
    the palm is 5 cm back."""
    from bench.controls import palm_offset
    from dgtr.data.dexgraspnet import DexGraspNetDataset
    ds = DexGraspNetDataset(shared_sample)
    code = "ddg-gd_banana_poisson_002"
    obj = ds.load_object(code, dtype=torch.float64)
    g = ds.grasps(code, dtype=torch.float64)[:16]
    p = get_protocol("dexgraspbench")
    held = six_direction_test(obj, g, protocol=p)
    assert 2 <= held.success_all.sum() <= 14, held.success_all
    away = six_direction_test(obj, palm_offset(g), protocol=p)  # bench validate-judge's palm_away control
    assert not away.success_all.any()


# ---------------------------------------------------------------- the protocol fields
def test_hand_settings_reach_the_model(box):
    p = get_protocol("dexgraspnet", force_limit=3.0, joint_damping=0.05, joint_armature=0.0002,
                     joint_frictionloss=0.01, hand_solref=(0.005, 1.0), hand_solimp=(0.5, 0.99, 0.0001))
    m = build_scene(box.scaled_pieces(1.0), scale=1.0, protocol=p).model
    assert np.allclose(m.actuator_forcerange, [-3.0, 3.0])
    assert np.allclose(m.dof_damping[:22], 0.05) and np.allclose(m.dof_armature[:22], 0.0002)
    assert np.allclose(m.dof_frictionloss[:22], 0.01)
    default = build_scene(box.scaled_pieces(1.0), scale=1.0, protocol=get_protocol("dexgraspnet")).model
    assert not np.allclose(default.actuator_forcerange, 3.0)  # the MJCF's own limits
    assert np.allclose(default.dof_damping[:22], 0.1)


def test_simulated_joint_limits_clamp_nothing(box, hand):
    """``joint_limits = "simulated"``: the grasp and its pre-grasp/squeeze targets as
    given; ``"mjcf"`` clamps them into the limits."""
    q = torch.zeros(1, 22, dtype=torch.float64)
    q[0, JOINT_NAMES.index("robot0:FFJ2")] = 1.8  # beyond its 1.571 limit
    g = _grasp([0.0, 0.0, 0.5], q)
    base = dict(closing="pregrasp_squeeze", close_time=0.2)
    free = prepare_grasps(box, g, protocol=get_protocol("dexgraspnet", joint_limits="simulated", **base), hands=hand)
    clamped = prepare_grasps(box, g, protocol=get_protocol("dexgraspnet", joint_limits="mjcf", **base), hands=hand)
    i = JOINT_NAMES.index("robot0:FFJ2")
    assert free.start[0, i] == pytest.approx(0.9 * 1.8) and free.target[0, i] == pytest.approx(1.1 * 1.8)
    assert clamped.target[0, i] == pytest.approx(1.571, abs=1e-3)
    m = build_scene(box.scaled_pieces(1.0), scale=1.0,
                    protocol=get_protocol("dexgraspnet", joint_limits="simulated")).model
    assert m.jnt_limited[:22].all() and not m.actuator_ctrllimited.any()


def _hold_once(box, hand, protocol, grasp, ctrl: dict | None = None):
    """One grasp through :func:`hold_directions`; ``ctrl[phase]`` collects ``ctrl`` after
    every chunk of each phase (-1 the settle, 0-5 the directions)."""
    prep = prepare_grasps(box, grasp, protocol=protocol, hands=hand)
    scene = SceneCache().get("box", box.scaled_pieces, scale=1.0, protocol=protocol)

    def on_chunk(phase: int) -> None:
        if ctrl is not None:
            ctrl.setdefault(phase, []).append(scene.data.ctrl.copy())

    out = hold_directions(scene, start_joints=prep.start[0], target_joints=prep.target[0],
                          R_palm_obj=prep.R_palm_obj[0], t_palm_obj=prep.t_palm_obj[0],
                          ramp=None if prep.ramp is None else prep.ramp[0], on_chunk=on_chunk)
    return out, prep


def test_the_ramp_reaches_the_squeeze_whatever_the_check_interval(box, hand):
    """Regression: the closing's targets were updated once per ``check_every`` chunk, so
    with 0.2 s chunks a 0.8 s ramp ended at 1.05 x the joints, never at the squeeze's
    1.1 x. Now they follow the ramp at every step, and the loads are held at its last
    waypoint."""
    q = torch.zeros(1, 22, dtype=torch.float64)
    q[0, JOINT_NAMES.index("robot0:FFJ1")] = 1.0
    p = get_protocol("dexgraspnet", closing="pregrasp_squeeze", close_time=0.8, settle_time=0.8, timestep=0.004,
                     check_every=50, settle_rest_speed=0.0, penetration_gate=None, hold_time=0.2)
    seen: dict = {}
    _, prep = _hold_once(box, hand, p, _grasp([0.0, 0.0, 0.5], q), ctrl=seen)
    i = JOINT_NAMES.index("robot0:FFJ1")
    assert len(seen[-1]) == p.settle_steps  # one step at a time while the targets ramp
    assert seen[-1][-1][i] == pytest.approx(1.1, abs=1e-3)  # near the squeeze by the closing's end
    assert all(np.allclose(c[0], prep.target[0]) for k, c in seen.items() if k >= 0)  # held at the squeeze


def test_reference_pose_start_counts_what_the_closing_moved(box, hand):
    """The same simulation measured from the settled pose and from the pose before the
    settle: a hand that pushes the box during the settle moves it by the same amount in
    every direction under ``"start"`` only."""
    common = dict(penetration_gate=None, early_exit=False, early_success=False, settle_rest_speed=0.0,
                  hold_time=0.05, load_per_kg=0.0, max_displacement=1.0, max_rotation_deg=180.0,
                  require_contact=False)
    grasp = _grasp([0.0, 0.0, -0.035])  # the palm inside the box: the settle pushes it out
    settled, _ = _hold_once(box, hand, get_protocol("dexgraspnet", reference_pose="settled", **common), grasp)
    start, _ = _hold_once(box, hand, get_protocol("dexgraspnet", reference_pose="start", **common), grasp)
    assert np.all(settled["displacement"] < 1e-4)  # no load: nothing moves after the settle
    assert np.all(start["displacement"] > 1e-3)  # the push out of the palm counts
    assert np.allclose(start["displacement"], start["displacement"][0], atol=1e-4)


@needs_menagerie
def test_contact_gate_fails_a_buried_hand_without_simulating_it(box):
    """DexGraspBench's rule: a hand-object contact deeper than 1 cm at the start fails
    ("penetration"), here with the point-based gate off."""
    p = get_protocol("dexgraspbench")
    assert p.penetration_gate is None and p.contact_gate == 0.01
    r = six_direction_test(box, _grasp([0.0, 0.0, 0.0]), protocol=p)  # the palm inside the box
    assert (r.reason == "penetration").all()
    shallow = six_direction_test(box, _grasp([0.0, 0.0, 0.5]), protocol=p)
    assert not (shallow.reason == "penetration").any()
    off = six_direction_test(box, _grasp([0.0, 0.0, 0.0]), protocol=dataclasses.replace(p, contact_gate=None))
    assert not (off.reason == "penetration").any()


@needs_menagerie
def test_dexgraspbench_agrees_with_dexgraspbenchs_own_verdicts(shared_sample):
    """The claim itself, on 80 of the 1,141 shared grasps (16 per object, evenly spaced):
    ``--protocol dexgraspbench`` against DexGraspBench's evaluator's own verdicts
    (``results/physics_validation/dexgraspbench/dexgraspbench_verdicts.csv``, made by
    ``scripts/dexgraspbench_side_by_side.py``; 96.9% agree on all 1,141; all 80 of these).
    The same rules on DexGraspNet's hand (``hand = "openai"``) agree on 65 of them, so the
    test sees the hand. A run's ``grasp_index`` is the grasp's place among its object's
    grasps sorted by scale."""
    import pandas as pd
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    from dgtr.data.dexgraspnet import DexGraspNetDataset
    verdicts = pd.read_csv(root / "results" / "physics_validation" / "dexgraspbench" / "dexgraspbench_verdicts.csv")
    ds = DexGraspNetDataset(shared_sample)
    p = get_protocol("dexgraspbench")
    agree, n = 0, 0
    for code in ds.codes:
        g = ds.grasps(code, dtype=torch.float64)
        order = np.argsort(g.scale.numpy(), kind="stable")
        pick = np.linspace(0, len(order) - 1, 16).round().astype(int)
        r = six_direction_test(ds.load_object(code, dtype=torch.float64), g[torch.as_tensor(order[pick])], protocol=p)
        theirs = verdicts[verdicts["object"] == code].set_index("grasp_index").loc[pick, "succ_flag"].to_numpy(bool)
        agree += int((r.success_all == theirs).sum())
        n += len(pick)
    assert agree >= 0.9 * n, f"{agree} of {n} agree"
