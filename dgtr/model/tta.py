"""AB-TTA: refine predicted grasps at test time from the object's point cloud alone.

DGTR's adversarial-balanced test-time adaptation (the paper's name: a penetration term
that pushes the hand out of the object balanced against a distance term that pulls it
back on) optimises the coarse grasps the network predicts in the hand's parameter
space (palm rotation, joint angles and, moderated, the palm translation) to remove
penetration while keeping the hand on the object. It sees the object only through the
observed point cloud: no mesh, no simulator.

    refined = ab_tta(hand, grasps, points)                  # points: (B, P, 3), one cloud per grasp
    result = run_ab_tta(hand, grasps, points, TTAConfig(steps=50))   # + per-step loss history

The loss, per grasp (summed over grasps, so every grasp's gradient is its own)::

    L = alpha_pen L_pen + alpha_dist L_tta-dist + alpha_spen L_spen

- ``L_pen``: object points inside the hand, ``sum_p relu(sd_hand(p))`` in metres (the
  project's one kernel, :func:`dgtr.hand.penetration.penetration_energy`).
- ``L_tta-dist``: ``sum_k m_k d_k`` over the hand's keypoints ``k`` (:attr:`TTAConfig.keypoints`,
  default the 140 contact candidates), ``d_k`` the distance to the nearest cloud point
  (:func:`nearest_cloud_distance`) and ``m_k`` the selection mask
  (:attr:`TTAConfig.distance`): *vanilla* ``m_k = [d_k < tau]`` now; *generalised*
  ``m_k = [d_k^coarse < tau] or [d_k < tau]``, so a keypoint that touched the object in
  the coarse grasp keeps being pulled back when the penetration term pushes it away.
- ``L_spen``: the hand's self-penetration (:meth:`HandModel.self_penetration_energy`).

What the paper fixes (as this project reads it, and this module takes as given): the three terms and their
weights ``alpha = (5, 3, 5)``; the generalised distance over keypoints near the object
in the coarse *or* the current grasp; translation moderation (the palm translation moves
less than the rotation and joints, or not at all), which this project offers but does not
use by default: validation rejected it ("Translation moderation" below). What it leaves open, and what is
chosen here (every one is a :class:`TTAConfig` field, and a ``tta_<field>`` option of
``bench run``'s ``dgtr``):

- **Keypoints**: the 140 contact candidates (palmar surface points of the finger and
  thumb links). They lie on the hand's surface, so ``d_k -> 0`` means touching; the
  self-penetration keypoints lie on the capsule axes, a radius (~1 cm) inside the
  surface, so pulling them onto the cloud would drive the fingers into the object.
- **Distance form**: unsigned Euclidean distance to the nearest cloud point, summed over
  the selected keypoints (``dist_reduction="sum"``; like ``L_pen``, metres summed over
  points, so the alphas weigh like against like). A keypoint inside the object is also
  "near" and is pulled to the surface, i.e. out. Chosen on validation (below): the mean
  (``dist_reduction="mean"``) keeps the hand penetration-free but opens it, success_all
  0.6 against 31.2 (raw starts) and 1.9 against 94.4 (pushed ground truth).
- **L_pen's depth is linear** (``pen_exponent = 1``). The squared depth (the training
  loss's, :mod:`dgtr.model.criterion`) has gradient ``2 depth``, ~100x weaker at mm
  depths than the distance term's unit gradient; on validation it sinks the hands in
  (eta_np 4.4 from 25.0 on raw starts, 0.0 from 14.4 on pushed ones). (Both choices were
  first measured on pushed mini:test ground truth; those numbers are superseded.)
- **tau = 1 cm**: the judge's contact threshold (:data:`sim_eval.metrics.q1.CONTACT_THRESHOLD`),
  about twice the spacing of a 4,096-point cloud of a DexGraspNet-sized object.
- **Optimiser**: Adam, ``steps = 200``, constant per-parameter learning rates
  ``lr_joints = 5e-3`` rad, ``lr_rotation = 1e-3`` rad, ``lr_translation = 1e-3`` m: Adam
  moves each coordinate by at most about its lr per step, so 100 steps can flex a joint
  ~0.5 rad (a fingertip ~1-2 cm: enough to undo a 5-8 mm push) and turn the palm ~0.1 rad.
- **How each step is computed** (the same terms and gradients as the whole cloud, to
  float rounding; tests): on the CPU, the nearest cloud point of a keypoint from a k-d
  tree of the cloud (``nearest_tree``, :class:`~dgtr.model.tta_cloud.CloudTree`);
  elsewhere, or with ``nearest_tree=False``, from its 32 kept candidates
  (``nearest_candidates``, :class:`~dgtr.model.tta_cloud.CloudNeighbours`); and
  ``L_pen`` from the (cloud point, primitive) pairs within 5 mm of being inside
  (``pen_margin``, :class:`~dgtr.model.tta_cloud.InsidePairs`). ``nearest_tree=False,
  nearest_candidates=0, pen_margin=0`` is the whole cloud every step (the old computation).

Chosen on validation: the shipped weights on the 10 validation objects of ``mini:train``
(``dgtr/model/weights/dgtr_mini/split.json``'s ``val``), from two starts -- the raw
predictions (160 grasps) and the first 16 ground-truth grasps of each object pushed 7 mm
into it (160) -- judged by the ``dexgraspnet`` protocol (``bash scripts/tta_validation.sh
OUT``; the table: ``results/README.md``, "AB-TTA, faster", and ``results/tta_val/``).
success_any / success_all / eta_np, raw then pushed: none 12.5 / 7.5 / 25.0, 14.4 / 13.1
/ 14.4; **200 constant steps 42.5 / 35.6 / 60.6, 96.9 / 95.6 / 98.8**; 100 cosine steps
at twice the lrs 38.8 / 32.5 / 58.8, 97.5 / 95.0 / 99.4; 50 cosine steps at 4x 38.8 /
31.2 / 58.8, 97.5 / 94.4 / 98.8; at 2x 36.2 / 30.0 / 56.9; 30 at 6x 34.4 / 28.8 / 57.5.
Fewer steps tie on the pushed starts but lose 4-8 points of success on the raw ones, so
the 200 steps stay; ``lr_schedule="cosine"``, ``steps=50``, ``lr_joints=2e-2``,
``lr_rotation=4e-3`` is the fast option (about a quarter of the time). tau = 1 cm was
chosen earlier on the same objects (the DMT checkpoint, ``results/dgtr_mini_val*``):
tau 2 cm tied on success and was worse on eta_np; the vanilla distance was below the
generalised one.
- **Rotation**: an axis-angle delta ``omega (B, 3)`` in the palm frame, ``R = R_coarse
  Exp(omega)``, starting at 0: always a proper rotation, no re-normalisation, and the
  step size is an angle.
- **Translation moderation**: with ``moderate_translation=True`` (the paper's AB-TTA),
  ``beta_t`` scales the translation's *step*. Read as a gradient scale it would do
  nothing under Adam (a constant gradient scale cancels in ``m / sqrt(v)``), so it
  scales the translation's learning rate, ``beta_t * lr_translation``, which for SGD is
  the same as scaling the gradient; ``beta_t = 0`` freezes the translation exactly. The
  default, ``moderate_translation=False``, gives the translation the full step
  (``beta_t`` ignored): on 51 validation objects the shipped network's grasps refined
  without moderation held more often (success_any 41.5 against 36.0 with the frozen
  translation; paired over objects +5.5 points, 95% interval [2.2, 8.6]; better on 28
  objects, worse on 10) and penetrated less (0.36 against 0.45 cm):
  ``results/tta_moderation/``. ``tta_moderate_translation=true`` restores the paper's.
- Joints are clamped into their limits after every step (:func:`dgtr.hand.joints.clamp_joints`).

Invalid grasps (:meth:`GraspBatch.valid_mask` false) come back unchanged. The work runs
on the hand's device and dtype; the grasps and points must be on that device. Each step
costs a signed distance per kept (cloud point, primitive) pair and a k-d tree query per
keypoint (or a candidate search, off the CPU), linear in grasps and steps; a grasp's pairs
are chosen again only when its primitives have moved too far. Old against new default, one
object's 16 grasps: ``tests/benchmarks/test_perf_dgtr_tta.py`` (group ``ab-tta-old-vs-new``),
``python scripts/tta_validation.py speed 2`` (seconds per object on 2 threads), and two
source trees side by side: ``scripts/tta_speed_trees.py``.

Shapes: ``B`` grasps, ``P`` cloud points, ``K`` keypoints.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import torch

from dgtr.geometry.rotations import axis_angle_to_matrix
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import clamp_joints
from dgtr.hand.penetration import penetration_energy
from dgtr.model.tta_cloud import PAD_DISTANCE, CloudNeighbours, CloudTree, InsidePairs, nearest_cloud_distance

__all__ = ["TTAConfig", "TTAResult", "ab_tta", "run_ab_tta", "tta_loss_terms", "stack_clouds",
           "nearest_cloud_distance", "LOSS_TERMS", "PAD_DISTANCE"]

#: the named loss terms; :meth:`TTAConfig.weights` weighs exactly these
LOSS_TERMS = ("pen", "dist", "spen")
_OPTIMISERS = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD}
#: step ``i`` of ``n`` -> the factor on every learning rate
_SCHEDULES = {"constant": lambda i, n: 1.0, "cosine": lambda i, n: 0.5 * (1.0 + math.cos(math.pi * i / max(1, n)))}


@dataclasses.dataclass(frozen=True)
class TTAConfig:
    """Every number of AB-TTA (see the module doc for why each default)."""

    alpha_pen: float = 5.0  # the paper's alpha_1
    alpha_dist: float = 3.0  # alpha_2
    alpha_spen: float = 5.0  # alpha_3
    tau: float = 0.01  # m: a keypoint this close to the cloud is "in contact"
    steps: int = 200  # chosen on validation (module doc; 50 with lr_schedule="cosine" and 4x the lrs: the fast option)
    optimiser: str = "adam"  # "adam" or "sgd"
    lr_joints: float = 5e-3  # rad
    lr_rotation: float = 1e-3  # rad (axis-angle delta)
    lr_translation: float = 1e-3  # m, before beta_t
    beta_t: float = 0.0  # translation step scale: 0 = frozen (translation moderation)
    moderate_translation: bool = False  # True: the paper's translation moderation (beta_t); chosen on validation (module doc)
    distance: str = "generalised"  # "generalised" or "vanilla"
    keypoints: str = "contact_candidates"  # or "penetration_keypoints"
    dist_reduction: str = "sum"  # over the selected keypoints: "sum" or "mean"
    pen_exponent: float = 1.0  # per-point power of the depth in L_pen (1: metres, like L_tta-dist)
    lr_schedule: str = "constant"  # "constant" or "cosine" (each lr times (1 + cos(pi i / steps)) / 2 at step i)
    nearest_candidates: int = 32  # cloud points kept per keypoint (CloudNeighbours); 0: search the whole cloud each step
    nearest_tree: bool = True  # on the CPU, a k-d tree per cloud (CloudTree) instead of CloudNeighbours; the same terms
    pen_margin: float = 0.005  # m: L_pen from the (point, primitive) pairs this near being inside (InsidePairs); 0: every step anew
    chunk: int = 128  # grasps optimised together (results do not depend on it; raise it on a GPU)

    def __post_init__(self) -> None:
        if self.distance not in ("generalised", "vanilla"):
            raise ValueError(f"distance: expected 'generalised' or 'vanilla', got {self.distance!r}")
        if self.keypoints not in ("contact_candidates", "penetration_keypoints"):
            raise ValueError(f"keypoints: expected 'contact_candidates' or 'penetration_keypoints', "
                             f"got {self.keypoints!r}")
        if self.dist_reduction not in ("sum", "mean"):
            raise ValueError(f"dist_reduction: expected 'sum' or 'mean', got {self.dist_reduction!r}")
        if self.lr_schedule not in _SCHEDULES:
            raise ValueError(f"lr_schedule: expected one of {sorted(_SCHEDULES)}, got {self.lr_schedule!r}")
        if self.nearest_candidates < 0:
            raise ValueError(f"nearest_candidates: expected >= 0, got {self.nearest_candidates!r}")
        if self.optimiser not in _OPTIMISERS:
            raise ValueError(f"optimiser: expected one of {sorted(_OPTIMISERS)}, got {self.optimiser!r}")
        if self.steps < 0 or self.chunk < 1:
            raise ValueError(f"steps >= 0 and chunk >= 1 expected, got steps={self.steps}, chunk={self.chunk}")
        if not self.pen_exponent > 0:
            raise ValueError(f"pen_exponent: expected > 0, got {self.pen_exponent!r}")
        for name in ("tau", "pen_margin", "lr_joints", "lr_rotation", "lr_translation", "beta_t"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected a number >= 0, got {getattr(self, name)!r}")

    def weights(self) -> dict[str, float]:
        """``{term: alpha}`` for :data:`LOSS_TERMS`."""
        return {"pen": self.alpha_pen, "dist": self.alpha_dist, "spen": self.alpha_spen}

    @property
    def translation_lr(self) -> float:
        """The translation's effective learning rate (0 = frozen)."""
        return self.lr_translation * (self.beta_t if self.moderate_translation else 1.0)


@dataclasses.dataclass(frozen=True)
class TTAResult:
    """``grasps``: the refined batch (invalid grasps unchanged). ``history``: per term of
    :data:`LOSS_TERMS` plus ``"total"`` and ``"n_selected"`` (keypoints in the distance
    term), a ``(steps + 1, B)`` tensor: row ``i`` after ``i`` updates, NaN for invalid
    grasps; empty unless asked for."""

    grasps: GraspBatch
    history: dict[str, torch.Tensor]


def stack_clouds(points: torch.Tensor | Sequence[torch.Tensor], n: int) -> torch.Tensor:
    """One cloud per grasp as ``(n, P, 3)``.

    ``points``: ``(n, P, 3)`` (returned as is), ``(P, 3)`` (one cloud for all, an expanded
    view), or a sequence of ``n`` tensors ``(P_b, 3)``, padded to the largest ``P_b`` with
    a point :data:`PAD_DISTANCE` away (it never counts as inside or nearest).
    """
    if isinstance(points, torch.Tensor):
        if points.ndim == 2 and points.shape[-1] == 3:
            return points[None].expand(n, -1, -1)
        if points.ndim == 3 and points.shape[0] == n and points.shape[-1] == 3:
            return points
        raise ValueError(f"points: expected shape ({n}, P, 3) or (P, 3), got {tuple(points.shape)}")
    clouds = list(points)
    if len(clouds) != n or any(c.ndim != 2 or c.shape[-1] != 3 or len(c) == 0 for c in clouds):
        raise ValueError(f"points: expected {n} clouds of shape (P_b, 3), P_b > 0, got "
                         f"{[tuple(c.shape) for c in clouds][:4]}{'...' if len(clouds) > 4 else ''} "
                         f"({len(clouds)} clouds)")
    if n == 0:
        return torch.zeros(0, 1, 3)
    P = max(len(c) for c in clouds)
    pad = lambda c: torch.cat([c, c.new_full((P - len(c), 3), PAD_DISTANCE)])  # noqa: E731
    return torch.stack([pad(c) for c in clouds])


def _keypoints(hand, T_obj_link: torch.Tensor, which: str) -> torch.Tensor:
    if which == "contact_candidates":
        return hand.contact_candidates(T_obj_link)  # (B, 140, 3)
    return hand.penetration_keypoints(T_obj_link)  # (B, K, 3)


def tta_loss_terms(hand, grasps: GraspBatch, points: torch.Tensor, config: TTAConfig,
                   coarse_near: torch.Tensor | None = None, neighbours: CloudNeighbours | CloudTree | None = None,
                   inside: InsidePairs | None = None) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """The AB-TTA terms of ``B`` grasps.

    Args:
        hand: :class:`~dgtr.hand.model.HandModel`.
        grasps: ``B`` valid grasps (differentiable).
        points: ``(B, P, 3)`` one cloud per grasp, object frame at the grasp's scale.
        config: :class:`TTAConfig` (``tau``, ``distance``, ``keypoints``, the alphas).
        coarse_near: ``(B, K)`` bool, keypoints within ``tau`` in the coarse grasp (the
            generalised distance); ``None`` = vanilla.
        neighbours: a :class:`~dgtr.model.tta_cloud.CloudNeighbours` or
            :class:`~dgtr.model.tta_cloud.CloudTree` of ``points`` with ``far = tau`` (the
            same terms and gradients); ``None``: every keypoint against the whole cloud.
        inside: an :class:`~dgtr.model.tta_cloud.InsidePairs` of ``points``: ``L_pen``
            from the (point, primitive) pairs it keeps (the same term); ``None``: the whole
            cloud against every primitive's bounding sphere.

    Returns:
        ``({"pen", "dist", "spen", "total"}: each (B,), near (B, K) bool)``: ``near`` is the
        current ``d_k < tau``; ``total`` the weighted sum.
    """
    T = hand.link_poses(grasps)  # (B, L, 4, 4)
    keypoints = _keypoints(hand, T, config.keypoints)  # (B, K, 3)
    d = (nearest_cloud_distance(keypoints, points) if neighbours is None  # (B, K)
         else neighbours.distance(keypoints, always=coarse_near))
    near = d.detach() < config.tau
    selected = near if coarse_near is None else near | coarse_near
    terms = {
        "pen": (penetration_energy(hand, T, points, exponent=config.pen_exponent) if inside is None
                else inside.energy(T, exponent=config.pen_exponent)),
        "dist": (d * selected).sum(-1),
        "spen": hand.self_penetration_energy(T),
    }
    if config.dist_reduction == "mean":
        terms["dist"] = terms["dist"] / selected.sum(-1).clamp_min(1)
    weights = config.weights()
    if set(weights) != set(terms):
        raise KeyError(f"loss terms {sorted(terms)} and weights {sorted(weights)} differ")
    terms["total"] = sum(weights[name] * terms[name] for name in LOSS_TERMS)
    return terms, near


def _optimise(hand, grasps: GraspBatch, points: torch.Tensor, config: TTAConfig,
              history: dict[str, list[torch.Tensor]] | None) -> GraspBatch:
    """Run AB-TTA on ``B`` valid grasps (hand's dtype); appends ``(B,)`` rows to ``history``."""
    R_coarse = grasps.rotation.detach()
    joints = grasps.joints.detach().clone().requires_grad_(True)
    omega = torch.zeros_like(grasps.translation, requires_grad=True)  # (B, 3) axis-angle, palm frame
    lr_t = config.translation_lr
    translation = grasps.translation.detach().clone().requires_grad_(lr_t > 0)
    groups = [{"params": [joints], "lr": config.lr_joints}, {"params": [omega], "lr": config.lr_rotation}]
    if lr_t > 0:
        groups.append({"params": [translation], "lr": lr_t})
    opt = _OPTIMISERS[config.optimiser](groups)
    current = lambda: GraspBatch(translation, R_coarse @ axis_angle_to_matrix(omega),  # noqa: E731
                                 joints, grasps.scale)
    coarse_near = None
    if config.distance == "generalised":
        with torch.no_grad():
            T = hand.link_poses(grasps)
            coarse_near = nearest_cloud_distance(_keypoints(hand, T, config.keypoints), points) < config.tau
    if config.nearest_tree and points.device.type == "cpu":
        neighbours = CloudTree(points, far=config.tau)
    elif config.nearest_candidates:
        neighbours = CloudNeighbours(points, candidates=config.nearest_candidates, far=config.tau)
    else:
        neighbours = None
    inside = InsidePairs(hand, points, margin=config.pen_margin) if config.pen_margin else None
    schedule = _SCHEDULES[config.lr_schedule]
    base_lr = [group["lr"] for group in opt.param_groups]

    def record(terms: dict[str, torch.Tensor], near: torch.Tensor) -> None:
        if history is not None:
            for name, value in terms.items():
                history[name].append(value.detach())
            history["n_selected"].append((near if coarse_near is None else near | coarse_near).sum(-1).to(
                terms["total"].dtype))

    for i in range(config.steps):
        opt.zero_grad(set_to_none=True)
        terms, near = tta_loss_terms(hand, current(), points, config, coarse_near, neighbours, inside)
        record(terms, near)
        terms["total"].sum().backward()
        for group, lr in zip(opt.param_groups, base_lr):
            group["lr"] = lr * schedule(i, config.steps)
        opt.step()
        with torch.no_grad():
            joints.copy_(clamp_joints(joints))
    with torch.no_grad():
        out = current()
        if history is not None:
            record(*tta_loss_terms(hand, out, points, config, coarse_near, neighbours, inside))
    return GraspBatch(out.translation.detach(), out.rotation.detach(), out.joints.detach(), grasps.scale)


def run_ab_tta(hand, grasps: GraspBatch, points: torch.Tensor | Sequence[torch.Tensor],
               config: TTAConfig = TTAConfig(), *, history: bool = False) -> TTAResult:
    """AB-TTA over a batch of grasps of any number of objects at once (see the module doc).

    Args:
        hand: :class:`~dgtr.hand.model.HandModel`; the work runs in its device and dtype.
        grasps: ``B`` coarse grasps, on the hand's device.
        points: the object cloud of each grasp, object frame *at the grasp's scale*:
            ``(B, P, 3)`` (expanded views are fine), ``(P, 3)`` for one cloud shared by
            every grasp, or ``B`` tensors ``(P_b, 3)`` (:func:`stack_clouds`).
        config: :class:`TTAConfig`.
        history: also return the per-step loss terms (one extra evaluation at the end).

    Returns:
        :class:`TTAResult`; its grasps are in ``grasps``' dtype, invalid ones unchanged.
    """
    B = len(grasps)
    clouds = stack_clouds(points, B)
    device = grasps.translation.device
    if B == 0:
        return TTAResult(grasps, {name: torch.zeros(config.steps + 1, 0, dtype=hand.dtype, device=device)
                                  for name in (*LOSS_TERMS, "total", "n_selected")} if history else {})
    if device != hand.device or clouds.device != hand.device:
        raise ValueError(f"grasps ({device}) and points ({clouds.device}) must be on the hand's device "
                         f"({hand.device}); move them, or the hand with hand.to(device)")
    valid = grasps.valid_mask()  # (B,)
    idx = valid.nonzero().flatten()
    if not torch.isfinite(clouds[idx]).all():
        raise ValueError("points: non-finite values in the cloud of a valid grasp")
    rows: dict[str, list[torch.Tensor]] = {}
    out = GraspBatch(grasps.translation.clone(), grasps.rotation.clone(), grasps.joints.clone(), grasps.scale.clone())
    for part in idx.split(config.chunk):
        chunk_history = {name: [] for name in (*LOSS_TERMS, "total", "n_selected")} if history else None
        refined = _optimise(hand, grasps[part].to(dtype=hand.dtype), clouds[part].to(hand.dtype), config,
                            chunk_history)
        for name in ("translation", "rotation", "joints"):
            getattr(out, name)[part] = getattr(refined, name).to(getattr(out, name).dtype)
        if chunk_history is not None:
            for name, values in chunk_history.items():
                rows.setdefault(name, []).append((part, torch.stack(values)))  # (steps + 1, b)
    table = {}
    if history:
        for name in (*LOSS_TERMS, "total", "n_selected"):
            full = torch.full((config.steps + 1, B), torch.nan, dtype=hand.dtype, device=device)
            for part, values in rows.get(name, []):
                full[:, part] = values
            table[name] = full
    return TTAResult(out, table)


def ab_tta(hand, grasps: GraspBatch, points: torch.Tensor | Sequence[torch.Tensor],
           config: TTAConfig = TTAConfig()) -> GraspBatch:
    """The refined grasps of :func:`run_ab_tta` (same arguments, no history)."""
    return run_ab_tta(hand, grasps, points, config).grasps
