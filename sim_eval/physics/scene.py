"""The MuJoCo hold-test scene: palm-rooted ShadowHand plus one free object, via ``MjSpec``.

Frames. The hand stays fixed with its palm at the world origin (world = palm frame), and
the object is placed at the inverse of the grasp pose, ``T_palm_obj = inv(T_obj_palm)``.
Why: the hand's pose is then the same for every grasp, so one compiled model serves all
grasps of an (object, scale); a grasp only sets the object's free-joint ``qpos`` and the
22 hand joints. Load directions are given in the object frame and rotated into the palm
frame with the grasp's ``R_palm_obj``. This is DexGraspNet's Isaac test too (hand root
fixed at the grasp pose, object free), seen from the palm.

Load. Gravity is off in the model (``opt.gravity = 0``): the hand's gravity is meant to be
compensated anyway, and the object's weight is applied as a force ``m * g`` at its
centre of mass through ``xfrc_applied``. That is exactly gravity on the object with a
gravity-compensated hand, and lets a force-based protocol (DexGraspBench) use the same
path.

Every change made to the palm-rooted hand (:func:`dgtr.hand.mjcf.palm_rooted_xml`), and why:

1. Position actuators: ``kp`` and ``kv`` from the protocol (the MJCF's ``kp = 1`` cannot
   hold anything); torque limits = the MJCF's ``forcerange`` x ``force_limit_scale``, or
   one ``force_limit`` for all; joint damping, armature and dry friction the MJCF's unless
   the protocol names its own.
2. Contact: every collision geom (hand and object) gets the protocol's friction,
   ``condim``, ``solref``, ``solimp`` and ``margin = gap = 0`` (see
   :mod:`~sim_eval.physics.protocol`); options: timestep, integrator, cone, impratio,
   solver, no-slip iterations, and MuJoCo 4's multi-contact CCD off unless asked for.
3. Collision filter by bits: hand geoms ``contype = 1``, object geoms ``contype = 2,
   conaffinity = 1``; hand geoms get ``conaffinity = 2`` (hand-object only) or ``3``
   (also hand-hand, ``hand_self_collision``). Hand-hand contacts between *adjacent*
   links -- a link and its nearest ancestor that has collision geometry, e.g. the palm
   and a proximal phalanx across the geometry-less knuckle body, or the thumb's
   proximal and middle links across ``thhub`` -- are excluded (``<exclude>``, 16
   pairs), since their capsules overlap at the joints by construction.
4. Gravity compensation on every hand body (irrelevant at ``gravity = 0``, kept so the
   scene stays correct if someone turns gravity on).

The object: one free body, one convex mesh geom per decomposition piece at the grasp
scale, mass from ``object_density`` or a fixed ``object_mass`` (density = mass / summed
piece volume). Overlapping pieces count their overlap twice in MuJoCo's inertia; the
error is small for coacd pieces and the same in every protocol.
"""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from dgtr.hand.joints import JOINT_NAMES, NUM_JOINTS
from dgtr.hand.mjcf import palm_rooted_xml
from sim_eval.physics import menagerie_hand
from sim_eval.physics.protocol import Protocol

__all__ = ["HoldScene", "build_scene", "adjacent_link_pairs"]

OBJECT_BODY = "object"
_HAND_CONTYPE, _OBJ_CONTYPE = 1, 2


@dataclasses.dataclass
class HoldScene:
    """A compiled scene and its bookkeeping; reuse it for every grasp at its scale.

    Attributes:
        model, data: MuJoCo model and one data buffer (reset per grasp and direction).
        scale: the object's scale in this scene.
        object_body: body id of the object. object_mass: kg.
        hand_qpos_adr: (22,) qpos addresses of the hand joints, DexGraspNet order.
        object_qpos_adr: first qpos address of the object's free joint (pos 3, quat 4).
        object_dof_adr: first dof address of the free joint (lin 3, ang 3).
        hand_geoms: (G_h,) ids of the hand's collision geoms. object_geoms: (G_o,).
        protocol: the protocol the scene was built for.
        hand_joint_sign: (22,) +-1, the sense of each hand joint against DexGraspNet's
            (all +1 for DexGraspNet's hand). ctrl_map: ``(nu, 22)``, the actuator targets as
            a linear map of DexGraspNet's 22 target joints; ``None``: the identity
            (DexGraspNet's hand, one actuator per joint in its order).
        is_object_geom: (ngeom,) bool, derived once (the hold loop reads it every check).
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    scale: float
    object_body: int
    object_mass: float
    hand_qpos_adr: np.ndarray
    object_qpos_adr: int
    object_dof_adr: int
    hand_geoms: np.ndarray
    object_geoms: np.ndarray
    protocol: Protocol
    hand_joint_sign: np.ndarray | None = None
    ctrl_map: np.ndarray | None = None
    is_object_geom: np.ndarray = dataclasses.field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.is_object_geom = np.zeros(self.model.ngeom, bool)
        self.is_object_geom[self.object_geoms] = True
        if self.hand_joint_sign is None:
            self.hand_joint_sign = np.ones(NUM_JOINTS)

    def hand_qpos(self, joints: np.ndarray) -> np.ndarray:
        """``joints (22,)`` in DexGraspNet's order and sense -> the values for
        ``qpos[hand_qpos_adr]`` (the Menagerie hand turns four of them the other way)."""
        return self.hand_joint_sign * joints

    def ctrl(self, joints: np.ndarray) -> np.ndarray:
        """Target ``joints (22,)`` (DexGraspNet's) -> ``ctrl (nu,)``."""
        return joints if self.ctrl_map is None else self.ctrl_map @ joints


def adjacent_link_pairs(spec: mujoco.MjSpec) -> list[tuple[str, str]]:
    """Pairs (link, nearest ancestor with collision geometry) of the hand, by body name."""
    def has_geom(body) -> bool:
        return any(g.contype or g.conaffinity for g in body.geoms)

    pairs = []
    for body in spec.bodies:
        if body.name == "world" or not has_geom(body):
            continue
        parent = body.parent
        while parent is not None and parent.name != "world" and not has_geom(parent):
            parent = parent.parent
        if parent is not None and parent.name != "world":
            pairs.append((parent.name, body.name))
    return pairs


def _hand_spec(protocol: Protocol) -> mujoco.MjSpec:
    menagerie = protocol.hand == "menagerie"
    spec = mujoco.MjSpec.from_string(menagerie_hand.menagerie_xml() if menagerie else palm_rooted_xml())
    opt = spec.option
    opt.timestep = protocol.timestep
    opt.gravity = [0.0, 0.0, 0.0]
    opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{protocol.integrator.upper()}")
    opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{protocol.cone.upper()}")
    opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{protocol.solver.upper()}")
    opt.impratio = protocol.impratio
    opt.iterations = protocol.iterations
    opt.ls_iterations = protocol.ls_iterations
    opt.noslip_iterations = protocol.noslip_iterations
    if not protocol.multiccd:
        opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MULTICCD

    # before any geom's contype changes. Menagerie's hand brings DexGraspBench's excludes;
    # MuJoCo's parent-child filter skips a body welded to the world (the fixed palm), which
    # DexGraspBench's free-floating hand root does not have, so the palm's children are
    # excluded here.
    pairs = ([(b.parent.name, b.name) for b in spec.bodies if b.name != "world" and b.parent.name == "rh_palm"]
             if menagerie else adjacent_link_pairs(spec))
    hand_aff = _OBJ_CONTYPE | (_HAND_CONTYPE if protocol.hand_self_collision else 0)
    for body in spec.bodies:
        if body.name == "world":
            continue
        body.gravcomp = 1.0
        for g in body.geoms:
            if not (g.contype or g.conaffinity):
                continue
            g.contype, g.conaffinity = _HAND_CONTYPE, hand_aff
            _set_contact(g, protocol, solref=protocol.hand_solref, solimp=protocol.hand_solimp)
    for a, b in pairs:
        ex = spec.add_exclude()
        ex.bodyname1, ex.bodyname2 = a, b

    expected = len(menagerie_hand.ctrl_map()) if menagerie else NUM_JOINTS
    if len(spec.actuators) != expected:
        raise RuntimeError(f"palm-rooted hand: expected {expected} actuators, got {len(spec.actuators)}")
    for joint in spec.joints:
        if protocol.joint_limits == "none":
            joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        if protocol.joint_damping is not None:
            joint.damping = [protocol.joint_damping] + list(joint.damping)[1:]
        if protocol.joint_armature is not None:
            joint.armature = protocol.joint_armature
        if protocol.joint_frictionloss is not None:
            joint.frictionloss = protocol.joint_frictionloss
    for act in spec.actuators:
        if protocol.joint_limits in ("none", "simulated"):
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.gainprm[0] = protocol.kp
        act.biasprm[1] = -protocol.kp
        act.biasprm[2] = -protocol.kv
        if protocol.force_limit is not None:
            act.forcerange = [-protocol.force_limit, protocol.force_limit]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        elif protocol.force_limit_scale is None:
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        else:
            act.forcerange = np.asarray(act.forcerange) * protocol.force_limit_scale
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return spec


def _set_contact(geom, protocol: Protocol, *, solref=None, solimp=None) -> None:
    geom.friction = [protocol.friction, protocol.torsional_friction, 1e-4]
    geom.condim = protocol.condim
    geom.solref = list(protocol.solref if solref is None else solref)
    geom.solimp = list(protocol.solimp if solimp is None else solimp) + [0.5, 2.0]
    geom.margin = 0.0
    geom.gap = 0.0


def build_scene(pieces: list, *, scale: float, protocol: Protocol) -> HoldScene:
    """Compile the hold-test scene once for an object at ``scale``.

    Args:
        pieces: the object's convex pieces *at* ``scale`` (``ObjectModel.scaled_pieces``),
            each with ``vertices (V, 3)`` metres in the object frame and ``faces (F, 3)``.
        scale: recorded on the scene (the pieces are already scaled).
        protocol: contact, actuator and mass settings.
    """
    if not pieces:
        raise ValueError("pieces: expected at least one convex piece, got none")
    spec = _hand_spec(protocol)
    volumes = np.array([abs(float(p.volume)) for p in pieces])
    if protocol.object_mass is not None:
        density = protocol.object_mass / volumes.sum()
    else:
        density = protocol.object_density
    body = spec.worldbody.add_body()
    body.name = OBJECT_BODY
    body.add_freejoint()
    for i, piece in enumerate(pieces):
        v = np.asarray(piece.vertices, np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise ValueError(f"pieces[{i}].vertices: expected shape (V >= 4, 3), got {v.shape}")
        mesh = spec.add_mesh()
        mesh.name = f"object_piece{i}"
        mesh.uservert = v.reshape(-1).tolist()
        mesh.userface = np.asarray(piece.faces, np.int32).reshape(-1).tolist()
        g = body.add_geom()
        g.name = f"object:C_piece{i}"
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = mesh.name
        g.density = density
        g.contype, g.conaffinity = _OBJ_CONTYPE, _HAND_CONTYPE
        _set_contact(g, protocol)
    model = spec.compile()
    data = mujoco.MjData(model)

    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    jnt = int(model.body_jntadr[obj])
    if protocol.hand == "menagerie":
        names, joint_sign = menagerie_hand.in_dexgraspnet_order()
        ctrl = menagerie_hand.ctrl_map()
    else:
        names, joint_sign, ctrl = list(JOINT_NAMES), None, None
    hand_adr = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                         for n in names])
    geom_body = model.geom_bodyid
    collides = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    return HoldScene(
        model=model, data=data, scale=float(scale), object_body=obj,
        object_mass=float(model.body_subtreemass[obj]),
        hand_qpos_adr=hand_adr, object_qpos_adr=int(model.jnt_qposadr[jnt]),
        object_dof_adr=int(model.jnt_dofadr[jnt]),
        hand_geoms=np.flatnonzero(collides & (geom_body != obj)),
        object_geoms=np.flatnonzero(geom_body == obj), protocol=protocol,
        hand_joint_sign=joint_sign, ctrl_map=ctrl,
    )
