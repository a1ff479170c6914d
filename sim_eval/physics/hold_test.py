"""The six-direction hold test as a stateless batch function.

    result = six_direction_test(obj, grasps, protocol="dexgraspnet")
    result.success_all.mean(), result.summary()

Pipeline, per call:

1. Input checks per grasp: non-finite values, a non-rotation or a scale <= 0 make that
   grasp fail with reason ``"invalid_input"`` (never an exception for one bad grasp).
   Joints are clamped into the MJCF limits for simulation unless
   ``protocol.joint_limits == "none"`` (about half of DexGraspNet's grasps are outside
   them; DexGraspNet did not clamp).
2. Penetration gate (torch, batched): ``max`` over ``penetration_points`` object surface
   points of the hand's signed distance; deeper than ``protocol.penetration_gate`` ->
   ``"penetration"``, no simulation.
3. Actuator targets (torch, batched): DexGraspNet's squeeze or DexGraspBench's ramp
   (:mod:`sim_eval.physics.squeeze`).
4. Simulation (:mod:`sim_eval.physics.simulate`), grouped by scale so each (object,
   scale) compiles once (:class:`SceneCache`); in-process, or in a process pool
   (:class:`sim_eval.physics.pool.HoldTestPool`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import time
import weakref
from typing import Any, Iterable

import numpy as np
import torch

from dgtr.grasp import GraspBatch
from dgtr.hand.model import HandModel
from sim_eval.physics.protocol import DIRECTION_NAMES, Protocol, get_protocol
from sim_eval.physics.scene import HoldScene, build_scene
from sim_eval.physics.simulate import hold_directions
from sim_eval.physics.squeeze import clamp_joints, pregrasp_squeeze_joints, squeeze_targets

__all__ = ["HoldResult", "SceneCache", "PreparedGrasps", "prepare_grasps", "simulate_prepared",
           "six_direction_test", "resolve_protocol", "object_key"]

_SCALE_DECIMALS = 6  # grasps whose scales agree to 1e-6 share a compiled scene


@dataclasses.dataclass
class HoldResult:
    """Per-grasp, per-direction outcome; directions in ``DIRECTION_NAMES`` order.

    Attributes (``B`` grasps):
        held: (B, 6) bool. displacement: (B, 6) m, rotation_deg: (B, 6) deg, of the
            object from its settled pose (NaN where not simulated).
        reason: (B, 6) str, ``""`` where held, else one of ``REASONS``.
        grasp_reason: (B,) str, ``""`` if held in all six, else the first direction's reason.
        success_any: (B,) bool, held in >= 1 direction. success_all: (B,) held in all six.
        penetration_m: (B,) m, the start pose's deepest penetration (NaN if invalid).
        protocol: the protocol as a dict. seconds: wall-clock of the whole call.
    """

    held: np.ndarray
    displacement: np.ndarray
    rotation_deg: np.ndarray
    reason: np.ndarray
    penetration_m: np.ndarray
    protocol: dict
    seconds: float = 0.0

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
                          penetration_m=np.full(B, np.nan), protocol=protocol.to_dict())

    @staticmethod
    def cat(results: Iterable["HoldResult"]) -> "HoldResult":
        rs = list(results)
        if not rs:
            raise ValueError("results: expected at least one HoldResult")
        return HoldResult(*(np.concatenate([getattr(r, f) for r in rs])
                            for f in ("held", "displacement", "rotation_deg", "reason", "penetration_m")),
                          protocol=rs[0].protocol, seconds=sum(r.seconds for r in rs))


def resolve_protocol(protocol: Protocol | str | None) -> Protocol:
    if protocol is None:
        return get_protocol("dexgraspnet")
    if isinstance(protocol, str):
        return get_protocol(protocol)
    if not isinstance(protocol, Protocol):
        raise TypeError(f"protocol: expected a Protocol, a preset name or None, got {type(protocol).__name__}")
    return protocol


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
        k = (key, round(float(scale), _SCALE_DECIMALS), tuple(sorted(protocol.to_dict().items(), key=str)).__repr__())
        scene = self._scenes.get(k)
        if scene is None:
            scene = build_scene(pieces_at_scale(scale), scale=scale, protocol=protocol)
            self._scenes[k] = scene
            self.compiles += 1
        return scene


@dataclasses.dataclass
class PreparedGrasps:
    """What the simulator needs per grasp (numpy, float64), ``B`` grasps:

    valid: (B,) bool; reason: (B,) str (``"invalid_input"`` / ``"penetration"`` / ``""``);
    penetration_m: (B,); start: (B, 22); target: (B, 22); ramp: (B, K, 22) or None;
    R_palm_obj: (B, 3, 3); t_palm_obj: (B, 3); scale: (B,).
    """

    valid: np.ndarray
    reason: np.ndarray
    penetration_m: np.ndarray
    start: np.ndarray
    target: np.ndarray
    ramp: np.ndarray | None
    R_palm_obj: np.ndarray
    t_palm_obj: np.ndarray
    scale: np.ndarray

    @property
    def to_simulate(self) -> np.ndarray:
        return self.valid & (self.reason == "")


def _valid_mask(grasps: GraspBatch) -> torch.Tensor:
    ok = grasps.finite_mask().cpu()
    R = torch.nan_to_num(grasps.rotation.double().cpu())
    ortho = (R.transpose(1, 2) @ R - torch.eye(3, dtype=R.dtype)).abs().amax(dim=(1, 2))
    ok &= (ortho < 1e-3) & (torch.linalg.det(R) > 0) & (torch.nan_to_num(grasps.scale.cpu()) > 0)
    return ok


_GATE_POINTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()  # obj -> {n: (n, 3)}


def _gate_points(obj, n: int) -> torch.Tensor:
    """``(n, 3)`` float64 surface points of ``obj`` at scale 1, cached per object.

    ``oversample=1``: the gate needs coverage, not blue noise, and farthest-point
    sampling from the default 8x oversampled set costs seconds to minutes per object.
    """
    per = _GATE_POINTS.setdefault(obj, {})
    if n not in per:
        per[n] = obj.surface_points(n, scale=1.0, oversample=1)[0].to(torch.float64)
    return per[n]


_SQUEEZE_HANDS: dict[int, HandModel] = {}  # n_surface_points -> float64 hand


def _squeeze_hand(hand64: HandModel, n_points: int) -> HandModel:
    """``hand64`` if it has ``n_points`` surface points, else a cached float64 hand that does."""
    if hand64.n_surface_points == n_points:
        return hand64
    if n_points not in _SQUEEZE_HANDS:
        _SQUEEZE_HANDS[n_points] = HandModel(n_surface_points=n_points, dtype=torch.float64)
    return _SQUEEZE_HANDS[n_points]


def prepare_grasps(obj, grasps: GraspBatch, *, protocol: Protocol, hand: HandModel,
                   chunk: int = 64) -> PreparedGrasps:
    """Input checks, penetration gate and actuator targets (steps 1-3 of the module doc)."""
    B = len(grasps)
    valid = _valid_mask(grasps)
    g = grasps.to(device=hand.device, dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64)
    limited = protocol.joint_limits == "mjcf"
    joints = torch.where(valid[:, None], g.joints, 0.0)
    safe = GraspBatch(torch.where(valid[:, None], g.translation, 0.0),
                      torch.where(valid[:, None, None], g.rotation, eye),
                      clamp_joints(joints) if limited else joints,
                      torch.where(valid, g.scale, 1.0))
    reason = np.where(valid.numpy(), "", "invalid_input").astype(object)
    pen = np.full(B, np.nan)
    hand64 = hand if hand.dtype == torch.float64 else HandModel().to(dtype=torch.float64)
    hand_sq = _squeeze_hand(hand64, protocol.squeeze_points)
    p_unit = _gate_points(obj, protocol.penetration_points)  # (P, 3), always reported
    with torch.no_grad():
        for s in range(0, B, chunk):
            part = safe[s:s + chunk]
            T = hand64.link_poses(part)
            pts = p_unit[None] * part.scale[:, None, None]  # (b, P, 3)
            pen[s:s + chunk] = hand64.signed_distance(T, pts).amax(dim=1).numpy()
    pen[~valid.numpy()] = np.nan
    if protocol.penetration_gate is not None:
        reason[(reason == "") & (pen > protocol.penetration_gate)] = "penetration"
    ramp = None
    if protocol.closing == "squeeze_gradient":
        start, target = safe.joints, safe.joints.clone()
        todo = torch.as_tensor(np.flatnonzero(reason == ""))  # gated grasps need no targets
        for s in range(0, len(todo), chunk):
            idx = todo[s:s + chunk]
            part = safe[idx]
            target[idx] = squeeze_targets(hand_sq, obj, part, threshold=protocol.squeeze_threshold,
                                          distance=protocol.squeeze_distance, step=protocol.squeeze_step, clamp=limited)
    else:
        start, target = pregrasp_squeeze_joints(safe.joints, pregrasp_factor=protocol.pregrasp_factor,
                                                squeeze_factor=protocol.squeeze_factor)
        ramp = torch.stack([start, safe.joints, target], dim=1).numpy()  # (B, 3, 22)
    R_palm_obj = safe.rotation.transpose(1, 2)
    t_palm_obj = -(R_palm_obj @ safe.translation[..., None])[..., 0]
    return PreparedGrasps(valid=valid.numpy(), reason=reason, penetration_m=pen,
                          start=start.detach().numpy(), target=target.detach().numpy(), ramp=ramp,
                          R_palm_obj=R_palm_obj.numpy(), t_palm_obj=t_palm_obj.numpy(),
                          scale=safe.scale.numpy())


def simulate_prepared(scene: HoldScene, prep: PreparedGrasps, index: np.ndarray, *,
                      reference: bool = False) -> dict[str, np.ndarray]:
    """Run :func:`hold_directions` for grasps ``index (n,)`` of ``prep`` on ``scene``;
    returns stacked ``held (n, 6)``, ``displacement``, ``rotation_deg``, ``reason``."""
    rows = [hold_directions(scene, start_joints=prep.start[b], target_joints=prep.target[b],
                            R_palm_obj=prep.R_palm_obj[b], t_palm_obj=prep.t_palm_obj[b],
                            ramp=None if prep.ramp is None else prep.ramp[b], reference=reference)
            for b in index]
    if not rows:
        return dict(held=np.zeros((0, 6), bool), displacement=np.zeros((0, 6)),
                    rotation_deg=np.zeros((0, 6)), reason=np.zeros((0, 6), dtype=object))
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def scale_groups(scale: np.ndarray, index: np.ndarray) -> dict[float, np.ndarray]:
    """``index (n,)`` grouped by ``scale[index]`` rounded to 1e-6: {scale: indices}."""
    out: dict[float, list[int]] = {}
    for b in index:
        out.setdefault(round(float(scale[b]), _SCALE_DECIMALS), []).append(int(b))
    return {s: np.array(v) for s, v in out.items()}


def six_direction_test(obj, grasps: GraspBatch, *, protocol: Protocol | str | None = None,
                       hand: HandModel | None = None, scenes: SceneCache | None = None,
                       workers: int = 1, reference: bool = False) -> HoldResult:
    """The hold test for ``grasps`` of one object (see the module doc).

    Args:
        obj: :class:`~dgtr.objects.model.ObjectModel`; ``grasps.scale`` scales it.
        grasps: ``B`` grasps (any values: bad ones fail with a reason, they never raise).
        protocol: a :class:`Protocol`, a preset name, or ``None`` (``"dexgraspnet"``).
        hand: a :class:`HandModel` to reuse (built once per call otherwise).
        scenes: a :class:`SceneCache` to reuse across calls (in-process runs only).
        workers: ``1`` runs in this process; ``> 1`` (or ``0`` = all cores) uses a
            temporary :class:`~sim_eval.physics.pool.HoldTestPool` -- keep a pool open
            yourself to amortise its start-up over many objects.
        reference: the slow reference simulation loop (tests).

    Returns:
        :class:`HoldResult` with ``B`` rows.
    """
    if not isinstance(grasps, GraspBatch):
        raise TypeError(f"grasps: expected a GraspBatch, got {type(grasps).__name__}")
    if workers != 1:
        from sim_eval.physics.pool import HoldTestPool

        with HoldTestPool(workers=workers or None) as pool:
            return pool.run(obj, grasps, protocol=protocol, hand=hand, reference=reference)
    t0 = time.perf_counter()
    protocol = resolve_protocol(protocol)
    hand = hand or HandModel(dtype=torch.float64)
    prep = prepare_grasps(obj, grasps, protocol=protocol, hand=hand)
    result = HoldResult.empty(len(grasps), protocol)
    result.penetration_m[:] = prep.penetration_m
    result.reason[:] = prep.reason[:, None]
    scenes = scenes if scenes is not None else SceneCache()
    key = object_key(obj)
    for scale, idx in scale_groups(prep.scale, np.flatnonzero(prep.to_simulate)).items():
        scene = scenes.get(key, obj.scaled_pieces, scale=scale, protocol=protocol)
        out = simulate_prepared(scene, prep, idx, reference=reference)
        for k, v in out.items():
            getattr(result, k)[idx] = v
    result.seconds = time.perf_counter() - t0
    return result
