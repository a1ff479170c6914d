"""One grasp on a compiled :class:`~sim_eval.physics.scene.HoldScene`: settle, then six loads.

    out = hold_directions(scene, start_joints=q0, target_joints=q1,
                          R_palm_obj=R, t_palm_obj=t)          # dict of (6,) arrays

Phases (all state lives in ``scene.data``; nothing is recompiled):

1. Reset; hand joints at ``start_joints``, object at ``T_palm_obj``, actuator targets
   ``target_joints`` (or a ramp, see ``ramp``); ``settle_steps`` steps with no load.
   The object's settled pose is the reference every direction is measured against
   (``protocol.reference_pose = "start"``: its pose before the settle, DexGraspBench's).
2. For each of the six object-frame directions: restore the settled state (one
   ``mj_setState``), apply ``load_per_kg * mass`` along the direction (rotated into the
   palm frame) at the object's centre of mass, step ``hold_steps``.
3. Only with ``margin``: per direction, more holds like phase 2 from the same settled
   state at ``k`` times the load, ``k`` chosen by :class:`~sim_eval.physics.margin.MarginSearch`
   (one loop, :func:`_load_direction`, runs every hold and every probe).

Failure reasons per direction: ``"slipped"`` (moved or rotated beyond the protocol's
limits), ``"lost_contact"`` (no hand-object contact at the end, or for
``lost_contact_time`` with ``early_exit``), ``"unstable"`` (non-finite state or a MuJoCo
warning: bad qacc / contact or constraint buffer full), ``"budget"`` (the grasp ran out of
``max_steps_per_grasp`` steps or ``max_seconds_per_grasp`` s of wall clock), ``""`` when held.

The budget covers the whole grasp (settle and all six directions) and is checked before
each chunk of steps. A grasp that runs out of it is not judged at all: all six directions
fail with ``"budget"`` (NaN displacement and rotation), even those already decided, so a
result never mixes judged and unjudged directions. :class:`~sim_eval.physics.protocol.Protocol`
refuses a protocol whose planned steps exceed the step budget, so in practice the step
budget is a backstop and the wall clock (an overloaded machine, a pathological scene) is
what can run out; with the default budgets a normal grasp's result is unchanged.

:func:`hold_directions_reference` is the slow, obvious version (one ``mj_step`` at a
time, no early exit, no early success); the tests diff the two.
"""
from __future__ import annotations

import math
import time

import mujoco
import numpy as np

from sim_eval.physics.margin import MarginSearch
from sim_eval.physics.protocol import DIRECTIONS
from sim_eval.physics.scene import HoldScene

__all__ = ["hold_directions", "hold_directions_reference", "rotation_angle_deg", "REASONS"]

#: Every failure reason a result can carry ("" = held).
REASONS = ("", "penetration", "slipped", "lost_contact", "unstable", "invalid_input", "budget")

_BAD_WARNINGS = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                                       mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_CONTACTFULL,
                                       mujoco.mjtWarning.mjWARN_CNSTRFULL))
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def rotation_angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle (deg) of the rotation between unit quaternions ``q_a (4,)`` and ``q_b (4,)`` (wxyz)."""
    c = abs(float(np.dot(q_a, q_b))) / max(float(np.linalg.norm(q_a) * np.linalg.norm(q_b)), 1e-12)
    return math.degrees(2.0 * math.acos(min(1.0, c)))


class _OutOfBudget(Exception):
    """Raised inside one grasp's simulation when its :class:`_Budget` is spent."""


class _Budget:
    """One grasp's steps and wall-clock seconds (``max_steps_per_grasp``, ``max_seconds_per_grasp``)."""

    def __init__(self, protocol, *, factor: int = 1) -> None:
        self.steps_left = factor * protocol.max_steps_per_grasp
        self.deadline = time.perf_counter() + factor * protocol.max_seconds_per_grasp

    def step(self, m: mujoco.MjModel, d: mujoco.MjData, n: int) -> None:
        """``mj_step`` ``n`` times, or raise :class:`_OutOfBudget` (stepping nothing) if
        that would exceed the steps left or the wall clock is already past the deadline."""
        if n > self.steps_left or time.perf_counter() > self.deadline:
            raise _OutOfBudget
        self.steps_left -= n
        mujoco.mj_step(m, d, nstep=n)


def _warning_count(d: mujoco.MjData) -> int:
    return int(sum(d.warning[w].number for w in _BAD_WARNINGS))


def _touching(scene: HoldScene) -> bool:
    d = scene.data
    if d.ncon == 0:
        return False
    geom = d.contact.geom  # (ncon, 2)
    is_obj = scene.is_object_geom
    a, b = is_obj[geom[:, 0]], is_obj[geom[:, 1]]
    return bool(np.any(a != b))


def _finite(d: mujoco.MjData) -> bool:
    return bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())


def reset_scene(scene: HoldScene, start_joints, ctrl, R_palm_obj, t_palm_obj) -> None:
    m, d = scene.model, scene.data
    mujoco.mj_resetData(m, d)
    d.qpos[scene.hand_qpos_adr] = scene.hand_qpos(start_joints)
    a = scene.object_qpos_adr
    d.qpos[a:a + 3] = t_palm_obj
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R_palm_obj, dtype=np.float64).reshape(-1))
    d.qpos[a + 3:a + 7] = quat
    d.ctrl[:] = scene.ctrl(ctrl)
    mujoco.mj_forward(m, d)


def _ramp_ctrl(ramp: np.ndarray, t: float, close_time: float) -> np.ndarray:
    """``ramp (K, 22)`` waypoints, linear over ``close_time`` s, then held at the last."""
    if close_time <= 0 or t >= close_time:
        return ramp[-1]
    x = t / close_time * (len(ramp) - 1)
    i = min(int(x), len(ramp) - 2)
    w = x - i
    return (1 - w) * ramp[i] + w * ramp[i + 1]


#: m: the lever arm that turns angular speeds into the speeds ``settle_rest_speed`` bounds.
_REST_LEVER = 0.1


def _at_rest(scene: HoldScene, speed: float) -> bool:
    """Whether the object and the hand move slower than ``speed`` m/s (see
    ``Protocol.settle_rest_speed``)."""
    v, dof = scene.data.qvel, scene.object_dof_adr
    return bool(np.linalg.norm(v[dof:dof + 3]) < speed
                and np.linalg.norm(v[dof + 3:dof + 6]) * _REST_LEVER < speed
                and max(np.abs(v[:dof]).max(initial=0.0), np.abs(v[dof + 6:]).max(initial=0.0)) * _REST_LEVER < speed)


def _settle(scene: HoldScene, *, start_joints, target_joints, ramp, R_palm_obj, t_palm_obj,
            chunk: int, budget: _Budget, on_chunk=None,
            early: bool = True) -> tuple[str, tuple[np.ndarray, np.ndarray]]:
    """Phase 1; returns ``""``, ``"unstable"`` (the simulation diverged) or ``"penetration"``
    (``contact_gate``: a contact deeper than it at the start), and the object's pose
    ``(pos (3,), quat (4,))`` before it (``reference_pose = "start"``). ``early``: may end
    at rest (``settle_rest_speed``; never in the reference loop)."""
    p = scene.protocol
    m, d = scene.model, scene.data
    first = ramp[0] if ramp is not None else target_joints
    reset_scene(scene, start_joints, first, R_palm_obj, t_palm_obj)
    start = _pose(scene)
    if p.contact_gate is not None and d.ncon and float(d.contact.dist[:d.ncon].min()) < -p.contact_gate:
        return "penetration", start  # every contact involves the hand (the object touches nothing else)
    w0 = _warning_count(d)
    done, at_rest = 0, 0
    speed = p.settle_rest_speed if early else 0.0
    while done < p.settle_steps:
        n = min(chunk, p.settle_steps - done)
        if ramp is not None:
            if d.time < p.close_time:  # the targets follow the ramp step by step, whatever the chunk
                n = 1
            d.ctrl[:] = scene.ctrl(_ramp_ctrl(ramp, d.time, p.close_time))
        budget.step(m, d, n)
        done += n
        if on_chunk is not None:
            on_chunk(-1)
        if not _finite(d) or _warning_count(d) != w0:
            return "unstable", start
        if speed > 0.0 and d.time >= p.close_time:
            at_rest = at_rest + n if _at_rest(scene, speed) else 0
            if at_rest >= p.rest_steps:
                break
    if ramp is not None:  # the loads are held at the closing's last targets, however it ended
        d.ctrl[:] = scene.ctrl(ramp[-1])
    return "", start


def _pose(scene: HoldScene) -> tuple[np.ndarray, np.ndarray]:
    a = scene.object_qpos_adr
    q = scene.data.qpos
    return q[a:a + 3].copy(), q[a + 3:a + 7].copy()


def _empty(reason: str) -> dict[str, np.ndarray]:
    return dict(held=np.zeros(6, bool), displacement=np.full(6, np.nan),
                rotation_deg=np.full(6, np.nan), reason=np.array([reason] * 6, dtype=object))


def hold_directions(scene: HoldScene, *, start_joints: np.ndarray, target_joints: np.ndarray,
                    R_palm_obj: np.ndarray, t_palm_obj: np.ndarray,
                    ramp: np.ndarray | None = None, reference: bool = False,
                    margin: MarginSearch | None = None, on_chunk=None) -> dict[str, np.ndarray]:
    """Settle one grasp and test the six directions (see the module doc).

    Args:
        scene: compiled for this object and scale.
        start_joints: (22,) rad, the hand's initial joints.
        target_joints: (22,) rad, actuator targets after settling.
        R_palm_obj: (3, 3), t_palm_obj: (3,) -- the object's pose in the palm frame.
        ramp: optional (K, 22) actuator-target waypoints, interpolated over
            ``protocol.close_time`` (DexGraspBench closing); the last row should equal
            ``target_joints``.
        reference: the slow reference loop (one step at a time, no early exit or success);
            it keeps to the same budget.
        margin: also search each direction's stability margin
            (:mod:`sim_eval.physics.margin`) from the same settled state, on a budget of its
            own (``margin.max_probes`` times the grasp's).
        on_chunk: optional ``on_chunk(phase)``, called after every chunk of steps of the
            settle and the six k = 1 holds (not the margin's probes) with ``phase`` -1 while
            settling, else the direction's index; it may read ``scene.data`` and must not
            change it (``bench render --rollout`` records frames).

    Returns:
        dict with ``held (6,) bool``, ``displacement (6,)`` m, ``rotation_deg (6,)``,
        ``reason (6,)`` object array of str (``""`` when held), in
        :data:`~sim_eval.physics.protocol.DIRECTIONS` order; with ``margin``, also
        ``margin_g (6,)``: 0 where the settle was unstable, NaN where a budget ran out.
    """
    budget = _Budget(scene.protocol)
    try:
        out = _hold(scene, start_joints=start_joints, target_joints=target_joints, R_palm_obj=R_palm_obj,
                    t_palm_obj=t_palm_obj, ramp=ramp, reference=reference, budget=budget, margin=margin,
                    on_chunk=on_chunk)
    except _OutOfBudget:
        out = _empty("budget")
    finally:
        scene.data.xfrc_applied[:] = 0.0
    if margin is not None and "margin_g" not in out:  # never simulated under load: not judged, or no grasp
        out["margin_g"] = np.full(6, np.nan if out["reason"][0] == "budget" else 0.0)
    return out


def _hold(scene: HoldScene, *, start_joints, target_joints, R_palm_obj, t_palm_obj, ramp, reference: bool,
          budget: _Budget, margin: MarginSearch | None, on_chunk=None) -> dict[str, np.ndarray]:
    """:func:`hold_directions`' body; raises :class:`_OutOfBudget` when ``budget`` is spent."""
    p = scene.protocol
    m, d = scene.model, scene.data
    chunk = 1 if reference else p.check_every
    failed, start = _settle(scene, start_joints=start_joints, target_joints=target_joints, ramp=ramp,
                            R_palm_obj=R_palm_obj, t_palm_obj=t_palm_obj, chunk=chunk, budget=budget,
                            on_chunk=on_chunk, early=not reference)
    if failed:
        return _empty(failed)
    pos0, quat0 = start if p.reference_pose == "start" else _pose(scene)
    state = np.empty(mujoco.mj_stateSize(m, _STATE))
    mujoco.mj_getState(m, d, state, _STATE)
    force = p.load_per_kg * scene.object_mass
    out = _empty("")
    for k, dir_obj in enumerate(DIRECTIONS):
        force_palm = force * (np.asarray(R_palm_obj) @ np.asarray(dir_obj))  # (3,) N
        reason, out["displacement"][k], out["rotation_deg"][k] = _load_direction(
            scene, state=state, force_palm=force_palm, pos0=pos0, quat0=quat0, chunk=chunk, reference=reference,
            budget=budget, on_chunk=None if on_chunk is None else (lambda k=k: on_chunk(k)))
        out["reason"][k] = reason
        out["held"][k] = reason == ""
    if margin is not None:
        out["margin_g"] = _margins(scene, margin=margin, held=out["held"], state=state, force=force,
                                   R_palm_obj=R_palm_obj, pos0=pos0, quat0=quat0, chunk=chunk, reference=reference)
    return out


def _load_direction(scene: HoldScene, *, state: np.ndarray, force_palm: np.ndarray, pos0: np.ndarray,
                    quat0: np.ndarray, chunk: int, reference: bool, budget: _Budget,
                    on_chunk=None) -> tuple[str, float, float]:
    """One direction of phase 2: restore the settled ``state``, apply ``force_palm (3,)`` N
    (palm frame) at the object's centre of mass, step the hold. Returns ``(reason,
    displacement m, rotation deg)``; reason ``""`` when held, NaNs when unstable.
    ``on_chunk()``: called after every chunk of steps."""
    p = scene.protocol
    m, d = scene.model, scene.data
    lost_steps = max(1, round(p.lost_contact_time / p.timestep))
    max_rot_rad = math.radians(p.max_rotation_deg)
    dof = scene.object_dof_adr
    mujoco.mj_setState(m, d, state, _STATE)
    d.xfrc_applied[:] = 0.0
    d.xfrc_applied[scene.object_body, :3] = force_palm
    w0 = _warning_count(d)
    done, untouched, at_rest = 0, 0, 0
    reason = None
    while done < p.hold_steps:
        n = min(chunk, p.hold_steps - done)
        budget.step(m, d, n)
        done += n
        if on_chunk is not None:
            on_chunk()
        if not _finite(d) or _warning_count(d) != w0:
            reason = "unstable"
            break
        if reference:
            continue
        pos, quat = _pose(scene)
        disp, rot = float(np.linalg.norm(pos - pos0)), rotation_angle_deg(quat, quat0)
        moved = disp > p.max_displacement or rot > p.max_rotation_deg
        touching = _touching(scene)
        untouched = 0 if touching else untouched + n
        if p.early_exit and moved:
            reason = "slipped"
            break
        if p.early_exit and p.require_contact and untouched >= lost_steps:
            reason = "lost_contact"
            break
        v, left = d.qvel, (p.hold_steps - done) * p.timestep
        projected_ok = (disp + left * np.linalg.norm(v[dof:dof + 3])
                        < p.early_success_margin * p.max_displacement
                        and math.radians(rot) + left * np.linalg.norm(v[dof + 3:dof + 6])
                        < p.early_success_margin * max_rot_rad)
        at_rest = at_rest + n if (projected_ok and touching) else 0
        if p.early_success and at_rest >= p.rest_steps:
            break
    pos, quat = _pose(scene)
    disp, rot = float(np.linalg.norm(pos - pos0)), rotation_angle_deg(quat, quat0)
    if reason is None:
        if disp > p.max_displacement or rot > p.max_rotation_deg:
            reason = "slipped"
        elif p.require_contact and not _touching(scene):
            reason = "lost_contact"
        else:
            reason = ""
    if reason == "unstable":
        disp = rot = math.nan
    return reason, disp, rot


def _margins(scene: HoldScene, *, margin: MarginSearch, held: np.ndarray, state: np.ndarray, force: float,
             R_palm_obj: np.ndarray, pos0: np.ndarray, quat0: np.ndarray, chunk: int,
             reference: bool) -> np.ndarray:
    """The stability margin per direction, ``(6,)`` in multiples of the protocol's load
    (:mod:`sim_eval.physics.margin`): each probe is :func:`_load_direction` at ``k`` times the
    load from the same settled ``state``; ``held (6,)`` is the k = 1 probe already run.
    NaN in all six when the probes' own budget runs out."""
    budget = _Budget(scene.protocol, factor=margin.max_probes)
    R = np.asarray(R_palm_obj)
    try:
        return np.array([margin.search(
            lambda k, d=np.asarray(dir_obj): _load_direction(
                scene, state=state, force_palm=k * force * (R @ d), pos0=pos0, quat0=quat0, chunk=chunk,
                reference=reference, budget=budget)[0] == "",
            held_at_1=bool(held[i])) for i, dir_obj in enumerate(DIRECTIONS)])
    except _OutOfBudget:
        return np.full(6, np.nan)


def hold_directions_reference(scene: HoldScene, **kw) -> dict[str, np.ndarray]:
    """The slow, obvious loop: same arguments as :func:`hold_directions`."""
    return hold_directions(scene, reference=True, **kw)
