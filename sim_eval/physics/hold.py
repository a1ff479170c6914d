"""The six-direction hold test as a stateless batch function.

    result = six_direction_test(obj, grasps, protocol="dexgraspnet")
    result.success_all.mean(), result.summary()

Pipeline, per call:

1. Input checks per grasp: non-finite values, a non-rotation or a scale outside
   ``[MIN_SCALE, MAX_SCALE]`` (:meth:`GraspBatch.valid_mask`) make that
   grasp fail with reason ``"invalid_input"`` (never an exception for one bad grasp).
   Joints are clamped into the MJCF limits for simulation only under
   ``protocol.joint_limits == "mjcf"`` (about half of DexGraspNet's grasps are outside
   them; DexGraspNet did not clamp; ``"simulated"`` leaves the limits to MuJoCo).
2. Penetration gate (torch, batched): Pen's kernel and point set
   (:func:`dgtr.hand.penetration.object_penetration` on
   :func:`dgtr.hand.penetration.penetration_points`, ``protocol.penetration_points``
   of them; ``clamped``: only point-primitive pairs within a primitive's bounding
   sphere are evaluated), so the gate and Pen are one number, ``HoldResult.penetration_m``; and the
   other side, the hand's own surface points inside the object
   (:func:`dgtr.hand.penetration.hand_in_object_depth`, ``HoldResult.hand_depth_m``),
   which catches a hand buried inside the object (Pen 0). Either deeper than
   ``protocol.penetration_gate`` -> ``"penetration"``, no simulation.
3. Actuator targets (torch, batched): DexGraspNet's squeeze or DexGraspBench's ramp
   (:mod:`sim_eval.physics.squeeze`).
4. Simulation (:mod:`sim_eval.physics.simulate`), grouped by scale so each (object,
   scale) compiles once (:class:`SceneCache`); in-process, or in a process pool
   (:class:`sim_eval.physics.pool.HoldTestPool`, which builds on this module).
5. On request (``margin=True``), each simulated grasp's stability margin per direction
   (:mod:`sim_eval.physics.margin`), searched from the same settled state as its hold test.

State is explicit: the float64 hands live in a :class:`JudgeHands` and compiled scenes
in a :class:`SceneCache`, both owned by the caller (pass them to reuse them across
calls); the penetration points are cached by the :class:`ObjectModel` they belong to
(the pool computes them in the parent, once per object, and ships them in the pickle).
"""
from __future__ import annotations

import dataclasses
import hashlib
import time
from typing import Any, Iterable

import numpy as np
import torch

from dgtr.grasp import GraspBatch, group_by_scale, scale_key
from dgtr.hand.joints import clamp_joints
from dgtr.hand.model import HandModel
from dgtr.hand.penetration import HAND_DEPTH_POINTS, hand_in_object_depth, object_penetration, penetration_points
from sim_eval.physics.margin import MarginSearch
from sim_eval.physics.protocol import DIRECTION_NAMES, Protocol, get_protocol
from sim_eval.physics.scene import HoldScene, build_scene
from sim_eval.physics.simulate import hold_directions
from sim_eval.physics.squeeze import pregrasp_squeeze_joints, squeeze_targets

__all__ = ["HoldResult", "SceneCache", "JudgeHands", "PreparedGrasps", "prepare_grasps", "simulate_prepared",
           "six_direction_test", "resolve_protocol", "resolve_margin", "object_key"]


@dataclasses.dataclass
class HoldResult:
    """Per-grasp, per-direction outcome; directions in ``DIRECTION_NAMES`` order.

    Attributes (``B`` grasps):
        held: (B, 6) bool. displacement: (B, 6) m, rotation_deg: (B, 6) deg, of the
            object from its settled pose (NaN where not simulated).
        reason: (B, 6) str, ``""`` where held, else one of ``REASONS``.
        grasp_reason: (B,) str, ``""`` if held in all six, else the first direction's reason.
        success_any: (B,) bool, held in >= 1 direction. success_all: (B,) held in all six.
        penetration_m: (B,) m >= 0, the start pose's deepest penetration of object
            points into the hand, 0 when none is inside -- Pen (NaN if invalid).
        hand_depth_m: (B,) m, the deepest hand surface point inside the object (NaN if
            invalid).
        protocol: the protocol as a dict. seconds: wall-clock of the whole call.
        q1: (B,) Q1 of each grasp, when the caller asked for it
            (:meth:`~sim_eval.physics.pool.HoldTestPool.run` with ``q1=True``), else None.
        margin_g: (B, 6) stability margin per direction in multiples of the protocol's
            load (:mod:`sim_eval.physics.margin`), when asked for (``margin=``), else None:
            0 where not simulated (invalid, gated) or not held at the search's tolerance,
            NaN where a budget ran out.
    """

    held: np.ndarray
    displacement: np.ndarray
    rotation_deg: np.ndarray
    reason: np.ndarray
    penetration_m: np.ndarray
    hand_depth_m: np.ndarray
    protocol: dict
    seconds: float = 0.0
    q1: np.ndarray | None = None
    margin_g: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.held)

    @property
    def success_all(self) -> np.ndarray:
        return self.held.all(axis=1)

    @property
    def success_any(self) -> np.ndarray:
        return self.held.any(axis=1)

    @property
    def grasp_reason(self) -> np.ndarray:
        out = np.full(len(self), "", dtype=object)
        for b in range(len(self)):
            bad = [r for r in self.reason[b] if r]
            out[b] = bad[0] if bad else ""
        return out

    def summary(self) -> dict[str, Any]:
        """Counts and rates (JSON-ready); rates are ``nan`` for an empty result."""
        n = len(self)
        reasons: dict[str, int] = {}
        for r in self.grasp_reason:
            if r:
                reasons[r] = reasons.get(r, 0) + 1
        rate = (lambda x: float(x.mean())) if n else (lambda x: float("nan"))
        return dict(n=n, success_all=rate(self.success_all), success_any=rate(self.success_any),
                    per_direction={k: rate(self.held[:, i]) for i, k in enumerate(DIRECTION_NAMES)},
                    failure_reasons=reasons, seconds=self.seconds)

    @staticmethod
    def empty(B: int, protocol: Protocol) -> "HoldResult":
        return HoldResult(held=np.zeros((B, 6), bool), displacement=np.full((B, 6), np.nan),
                          rotation_deg=np.full((B, 6), np.nan),
                          reason=np.full((B, 6), "", dtype=object),
                          penetration_m=np.full(B, np.nan), hand_depth_m=np.full(B, np.nan),
                          protocol=protocol.to_dict())

    @staticmethod
    def from_prepared(prep: "PreparedGrasps", protocol: Protocol) -> "HoldResult":
        """The result before simulation: the gate's penetration and reasons filled in,
        every direction not held (simulation fills the rest)."""
        result = HoldResult.empty(len(prep.valid), protocol)
        result.penetration_m[:] = prep.penetration_m
        result.hand_depth_m[:] = prep.hand_depth_m
        result.reason[:] = prep.reason[:, None]
        return result

    @staticmethod
    def cat(results: Iterable["HoldResult"]) -> "HoldResult":
        rs = list(results)
        if not rs:
            raise ValueError("results: expected at least one HoldResult")
        return HoldResult(*(np.concatenate([getattr(r, f) for r in rs])
                            for f in ("held", "displacement", "rotation_deg", "reason", "penetration_m",
                                      "hand_depth_m")),
                          protocol=rs[0].protocol, seconds=sum(r.seconds for r in rs),
                          q1=None if any(r.q1 is None for r in rs) else np.concatenate([r.q1 for r in rs]),
                          margin_g=(None if any(r.margin_g is None for r in rs)
                                    else np.concatenate([r.margin_g for r in rs])))


def resolve_protocol(protocol: Protocol | str | None) -> Protocol:
    if protocol is None:
        return get_protocol("dexgraspnet")
    if isinstance(protocol, str):
        return get_protocol(protocol)
    if not isinstance(protocol, Protocol):
        raise TypeError(f"protocol: expected a Protocol, a preset name or None, got {type(protocol).__name__}")
    return protocol


def resolve_margin(margin: MarginSearch | bool | None) -> MarginSearch | None:
    """``True`` -> the default :class:`MarginSearch`, ``False``/``None`` -> ``None``."""
    if margin is None or margin is False:
        return None
    if margin is True:
        return MarginSearch()
    if not isinstance(margin, MarginSearch):
        raise TypeError(f"margin: expected a bool or a MarginSearch, got {type(margin).__name__}")
    return margin


def object_key(obj) -> str:
    """A fingerprint of an object's pieces (name + hash of the vertices)."""
    h = hashlib.sha1()
    for p in obj.pieces:
        h.update(np.ascontiguousarray(p.vertices, np.float64).tobytes())
        h.update(np.ascontiguousarray(p.faces, np.int64).tobytes())
    return f"{obj.name}:{h.hexdigest()[:16]}"


class SceneCache:
    """Compiled scenes keyed by (object key, scale, protocol); ``compiles`` counts builds."""

    def __init__(self) -> None:
        self._scenes: dict[tuple, HoldScene] = {}
        self.compiles = 0

    def get(self, key: str, pieces_at_scale, *, scale: float, protocol: Protocol) -> HoldScene:
        """``pieces_at_scale``: a callable ``scale -> pieces``, called only on a miss."""
        k = (key, scale_key(scale), tuple(sorted(protocol.to_dict().items(), key=str)).__repr__())
        scene = self._scenes.get(k)
        if scene is None:
            scene = build_scene(pieces_at_scale(scale), scale=scale, protocol=protocol)
            self._scenes[k] = scene
            self.compiles += 1
        return scene

    def forget(self, key: str) -> None:
        """Drop every scene of the object ``key`` (all scales and protocols)."""
        for k in [k for k in self._scenes if k[0] == key]:
            del self._scenes[k]


@dataclasses.dataclass
class PreparedGrasps:
    """What the simulator needs per grasp (numpy, float64), ``B`` grasps:

    valid: (B,) bool; reason: (B,) str (``"invalid_input"`` / ``"penetration"`` / ``""``);
    penetration_m: (B,); hand_depth_m: (B,); start: (B, 22); target: (B, 22); ramp: (B, K, 22) or None;
    R_palm_obj: (B, 3, 3); t_palm_obj: (B, 3); scale: (B,).
    """

    valid: np.ndarray
    reason: np.ndarray
    penetration_m: np.ndarray
    hand_depth_m: np.ndarray
    start: np.ndarray
    target: np.ndarray
    ramp: np.ndarray | None
    R_palm_obj: np.ndarray
    t_palm_obj: np.ndarray
    scale: np.ndarray

    @property
    def to_simulate(self) -> np.ndarray:
        return self.valid & (self.reason == "")


class JudgeHands:
    """The float64 :class:`HandModel` s the hold test uses, one per surface-point count
    (the squeeze picks each link's point from ``protocol.squeeze_points``; the gate uses
    the collision primitives, the same in every one). Built on first use and kept by
    whoever owns this object -- no module-level cache.

    Args:
        hand: a float64 hand to start with (reused for its own point count).
    """

    def __init__(self, hand: HandModel | None = None) -> None:
        self._hands: dict[tuple[int, str], HandModel] = {}
        if hand is not None:
            if hand.dtype != torch.float64:
                raise ValueError(f"hand: the hold test needs a float64 HandModel, got {hand.dtype}")
            self._hands[hand.n_surface_points, hand.surface_sampling] = hand

    def for_points(self, n_points: int, sampling: str = "random") -> HandModel:
        """The hand with ``n_points`` surface points spread by ``sampling`` (``HandModel``'s
        ``surface_sampling``)."""
        key = (n_points, sampling)
        if key not in self._hands:
            self._hands[key] = HandModel(n_surface_points=n_points, surface_sampling=sampling, dtype=torch.float64)
        return self._hands[key]


def prepare_grasps(obj, grasps: GraspBatch, *, protocol: Protocol, hands: JudgeHands,
                   chunk: int = 64) -> PreparedGrasps:
    """Input checks, penetration gate and actuator targets (steps 1-3 of the module doc)."""
    B = len(grasps)
    valid = grasps.valid_mask().cpu()
    hand = hands.for_points(protocol.squeeze_points, protocol.squeeze_sampling)
    g = grasps.to(device=hand.device, dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64)
    limited = protocol.joint_limits == "mjcf"
    joints = torch.where(valid[:, None], g.joints, 0.0)
    safe = GraspBatch(torch.where(valid[:, None], g.translation, 0.0),
                      torch.where(valid[:, None, None], g.rotation, eye),
                      clamp_joints(joints) if limited else joints,
                      torch.where(valid, g.scale, 1.0))
    reason = np.where(valid.numpy(), "", "invalid_input").astype(object)
    # the gate's number is Pen's (always reported): one kernel, one point set
    pen = object_penetration(hand, safe, penetration_points(obj, protocol.penetration_points),
                             clamped=True, chunk=chunk).numpy().astype(np.float64)
    pen[~valid.numpy()] = np.nan
    depth = hand_in_object_depth(hands.for_points(HAND_DEPTH_POINTS), obj, safe,
                                 chunk=chunk).numpy().astype(np.float64)
    depth[~valid.numpy()] = np.nan
    if protocol.penetration_gate is not None:
        reason[(reason == "") & ((pen > protocol.penetration_gate) | (depth > protocol.penetration_gate))] = "penetration"
    ramp = None
    if protocol.closing in ("squeeze_gradient", "squeeze_start"):
        start, target = safe.joints, safe.joints.clone()
        todo = torch.as_tensor(np.flatnonzero(reason == ""))  # gated grasps need no targets
        for s in range(0, len(todo), chunk):
            idx = todo[s:s + chunk]
            part = safe[idx]
            target[idx] = squeeze_targets(hand, obj, part, threshold=protocol.squeeze_threshold,
                                          distance=protocol.squeeze_distance, step=protocol.squeeze_step, clamp=limited)
        if protocol.closing == "squeeze_start":  # DexGraspNet's script: the hand starts squeezed too
            start = target
        elif protocol.close_time > 0:  # the targets ramp from the grasp to the squeeze
            ramp = torch.stack([start, target], dim=1).numpy()  # (B, 2, 22)
    else:
        start, target = pregrasp_squeeze_joints(safe.joints, pregrasp_factor=protocol.pregrasp_factor,
                                                squeeze_factor=protocol.squeeze_factor, clamp=limited)
        ramp = torch.stack([start, safe.joints, target], dim=1).numpy()  # (B, 3, 22)
    R_palm_obj = safe.rotation.transpose(1, 2)
    t_palm_obj = -(R_palm_obj @ safe.translation[..., None])[..., 0]
    return PreparedGrasps(valid=valid.numpy(), reason=reason, penetration_m=pen, hand_depth_m=depth,
                          start=start.detach().numpy(), target=target.detach().numpy(), ramp=ramp,
                          R_palm_obj=R_palm_obj.numpy(), t_palm_obj=t_palm_obj.numpy(),
                          scale=safe.scale.numpy())


def simulate_prepared(scene: HoldScene, prep: PreparedGrasps, index: np.ndarray, *,
                      reference: bool = False, margin: MarginSearch | None = None) -> dict[str, np.ndarray]:
    """Run :func:`hold_directions` for grasps ``index (n,)`` of ``prep`` on ``scene``;
    returns stacked ``held (n, 6)``, ``displacement``, ``rotation_deg``, ``reason`` (and
    ``margin_g (n, 6)`` with ``margin``)."""
    rows = [hold_directions(scene, start_joints=prep.start[b], target_joints=prep.target[b],
                            R_palm_obj=prep.R_palm_obj[b], t_palm_obj=prep.t_palm_obj[b],
                            ramp=None if prep.ramp is None else prep.ramp[b], reference=reference, margin=margin)
            for b in index]
    if not rows:
        return dict(held=np.zeros((0, 6), bool), displacement=np.zeros((0, 6)),
                    rotation_deg=np.zeros((0, 6)), reason=np.zeros((0, 6), dtype=object),
                    **({} if margin is None else dict(margin_g=np.zeros((0, 6)))))
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def six_direction_test(obj, grasps: GraspBatch, *, protocol: Protocol | str | None = None,
                       hands: JudgeHands | None = None, scenes: SceneCache | None = None,
                       reference: bool = False, key: str | None = None,
                       margin: MarginSearch | bool = False) -> HoldResult:
    """The hold test for ``grasps`` of one object (see the module doc).

    Args:
        obj: :class:`~dgtr.objects.model.ObjectModel`; ``grasps.scale`` scales it.
        grasps: ``B`` grasps (any values: bad ones fail with a reason, they never raise).
        protocol: a :class:`Protocol`, a preset name, or ``None`` (``"dexgraspnet"``).
        hands: a :class:`JudgeHands` to reuse (built once per call otherwise).
        scenes: a :class:`SceneCache` to reuse across calls (in-process runs only).
            For several processes use :class:`~sim_eval.physics.pool.HoldTestPool`.
        reference: the slow reference simulation loop (tests).
        key: ``object_key(obj)``, if the caller has it (the scene cache's key).
        margin: also the stability margin (``result.margin_g``): ``True`` for the default
            :class:`~sim_eval.physics.margin.MarginSearch`, or one; ``False``: none.

    Returns:
        :class:`HoldResult` with ``B`` rows.
    """
    if not isinstance(grasps, GraspBatch):
        raise TypeError(f"grasps: expected a GraspBatch, got {type(grasps).__name__}")
    t0 = time.perf_counter()
    protocol = resolve_protocol(protocol)
    prep = prepare_grasps(obj, grasps, protocol=protocol, hands=hands or JudgeHands())
    result = HoldResult.from_prepared(prep, protocol)
    search = resolve_margin(margin)
    if search is not None:
        result.margin_g = np.zeros((len(grasps), 6))  # not simulated: held at no load
    scenes = scenes if scenes is not None else SceneCache()
    key = key or object_key(obj)
    for scale, idx in group_by_scale(prep.scale, np.flatnonzero(prep.to_simulate)).items():
        scene = scenes.get(key, obj.scaled_pieces, scale=scale, protocol=protocol)
        out = simulate_prepared(scene, prep, idx, reference=reference, margin=search)
        for k, v in out.items():
            getattr(result, k)[idx] = v
    result.seconds = time.perf_counter() - t0
    return result
