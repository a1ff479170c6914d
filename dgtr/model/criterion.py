"""DGTR's set criterion: losses on matched (prediction, target) pairs, every decoder layer.

Each loss is a ``loss_<name>(outputs, targets, indices, n_matched)`` method returning
``{"loss_<name>": scalar}`` *unweighted*, dispatched from one map (:data:`LOSS_NAMES`);
the weights live in one dict, which must name every loss exactly once (0 disables a
loss: it is not computed and its key is absent). ``indices`` are the matcher's per-item
``(pred_idx, tgt_idx)`` pairs; ``n_matched`` is the number of pairs in the batch (at
least 1), DETR's ``num_boxes``: every loss is a sum over pairs divided by it, i.e. a
mean over the matched pairs of the batch.

Losses (``M`` matched pairs, concatenated over the batch; one hand-model call each):

- ``translation``: smooth-L1 (``beta = smooth_l1_beta``) on the *normalised*
  translation ``t / (2 range) + 0.5`` (the matcher's units: 1 = 0.44 m), summed over
  the 3 axes.
- ``joints``: smooth-L1 on the joints normalised to ``[0, 1]`` over their limits,
  summed over the 22 joints.
- ``rotation``: ``1 - |<quat, quat_gt>|`` (:func:`~dgtr.model.matcher.rotation_distance`),
  quaternions from the rotation matrices.
- ``chamfer``: symmetric chamfer distance between the predicted and the ground-truth
  hand's ``n_surface_points`` surface points (:meth:`HandModel.surface_points`):
  ``C (mean_i min_j |p_i - g_j|^2 + mean_j min_i |p_i - g_j|^2)``, square metres, with
  ``C = chamfer_points`` (:data:`CHAMFER_POINTS`, 1,024): the paper code's sum over 1,024
  points per direction, whatever number of points is sampled (a plain mean would weigh
  this term 1/1,000 of the paper's: at initialisation 0.008 against the joints' 55).
- ``self_penetration``: :meth:`HandModel.self_penetration_energy`, metres.
- ``object_penetration``: ``sum_p relu(sd_hand(p)) ** penetration_exponent`` over the
  item's object points ``targets[b]["points"]`` (object frame, at scale), via the
  project's one kernel :func:`dgtr.hand.penetration.penetration_energy`; the default
  exponent 2 is the squared depth (square metres), summed over points and scaled to
  ``penetration_points`` (:data:`PENETRATION_POINTS`, 4,096, the paper's cloud) by
  ``penetration_points / P``: a 1,024-point cloud weighs as the paper's 4,096.
  What each term contributes at the start of training (the paper's weights, the mini
  configuration): ``results/README.md``, "Loss terms at initialisation".
- ``distance`` (SMPT's hand-object distance): each of the hand's 140 contact
  candidates (:meth:`HandModel.contact_candidates`) whose nearest object point is
  closer than ``contact_threshold`` (default 2 cm) is pulled to it: the mean over *all*
  candidates of ``d * [d < threshold]`` (far ones count 0), metres.

The three hand losses act on the matched predictions only (unmatched queries get no
gradient, as in DETR). Nearest neighbours (chamfer, distance) are found by a
gradient-free, chunked pass (:func:`_nearest`) and the distances recomputed exactly to the
found neighbour, which gives the exact value and gradient of the minimum without
keeping ``M x 1024 x 1024`` distances for the backward pass.

:meth:`SetCriterion.forward` applies the same losses and weights to the final layer and
to every ``aux_outputs`` layer (DETR's auxiliary losses), with key suffixes ``_aux0``,
``_aux1``, ... (decoder layer 0 first).
"""
from __future__ import annotations

import difflib
import math
from functools import cached_property

import torch
import torch.nn.functional as F
from torch import nn

from dgtr.geometry.rotations import matrix_to_quaternion
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import normalize_joints
from dgtr.hand.penetration import penetration_energy
from dgtr.model.config import LossWeights
from dgtr.model.matcher import TRANSLATION_RANGE, check_outputs, normalize_translation, rotation_distance

__all__ = ["SetCriterion", "LOSS_NAMES", "STAGE_WEIGHTS", "CONTACT_THRESHOLD", "CHAMFER_POINTS", "PENETRATION_POINTS"]

LOSS_NAMES = ("translation", "joints", "rotation", "chamfer", "self_penetration", "object_penetration", "distance")
#: metres: contact candidates nearer the object than this are pulled onto it
CONTACT_THRESHOLD = 0.02
#: the chamfer loss is the paper code's: a sum over 1,024 hand points per direction (from
#: fewer points: their mean times 1,024)
CHAMFER_POINTS = 1024
#: the object-penetration loss is a sum over 4,096 object points (the paper's cloud; from
#: a smaller cloud: its sum times 4,096 / P)
PENETRATION_POINTS = 4096
#: DSMT's three stages: dynamic matching (DMT), static matching warm-up (SMW), static
#: matching with the penetration and distance losses (SMPT); the paper's weights, from
#: the one place they are defined (:class:`~dgtr.model.config.LossWeights`)
STAGE_WEIGHTS = {stage: LossWeights().for_stage(stage) for stage in ("dmt", "smw", "smpt")}
#: elements of one gradient-free distance block (nearest neighbours or the hand's SDF
#: pass), 32 MB in float32 (larger blocks are no faster on CPU)
_CHUNK_ELEMENTS = 2 ** 23
#: metres: where padding points go when items' clouds differ in size (never near a hand)
_FAR = 1e3

Indices = list[tuple[torch.Tensor, torch.Tensor]]


def _chunks(n: int, per_item: int) -> list[slice]:
    step = max(1, _CHUNK_ELEMENTS // max(per_item, 1))
    return [slice(i, i + step) for i in range(0, n, step)]


def _nearest(x: torch.Tensor, y: torch.Tensor, *, both: bool = False):
    """``x (M, A, 3)``, ``y (M, C, 3)`` -> index ``(M, A)`` of each x's nearest y
    (and ``(M, C)`` of each y's nearest x with ``both``); gradient-free, chunked over M.

    ``argmin_c |x_a - y_c|^2 = argmin_c (|y_c|^2 - 2 x_a . y_c)``: one ``baddbmm`` per
    direction and no square root (about 1.5x faster than :func:`torch.cdist` on CPU), on points
    centred per pair so float32 keeps its precision."""
    xy, yx = [], []
    with torch.no_grad():
        centre = y.mean(1, keepdim=True)
        x, y = x.detach() - centre, y.detach() - centre
        x2, y2 = x.square().sum(-1), y.square().sum(-1)  # (M, A), (M, C)
        for s in _chunks(len(x), x.shape[1] * y.shape[1]):
            d = torch.baddbmm(y2[s, None, :], x[s], y[s].transpose(1, 2), alpha=-2)  # (m, A, C) = |y|^2 - 2 x.y
            xy.append(d.argmin(2))  # (m, A)
            if both:  # the same matrix: + |x|^2 makes it the full squared distance
                yx.append(d.add_(x2[s, :, None]).argmin(1))  # (m, C)
    return (torch.cat(xy), torch.cat(yx)) if both else torch.cat(xy)


def _take(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``points (M, C, 3)``, ``index (M, A)`` -> ``(M, A, 3)``."""
    return points.gather(1, index[..., None].expand(-1, -1, 3))


class _Matched:
    """One layer's matched pairs, concatenated over the batch (``M`` pairs); the hand
    quantities several losses share are computed once, on first use."""

    def __init__(self, hand, outputs: dict, targets: list[dict], indices: Indices):
        like = outputs["translation"]
        self.hand, self.targets = hand, targets
        self.batch = torch.cat([torch.full((len(i),), b, dtype=torch.int64) for b, (i, _) in enumerate(indices)]
                               ).to(like.device)  # (M,)
        pred = torch.cat([i for i, _ in indices]).to(like.device)  # (M,)
        self.n = len(pred)
        self.translation = outputs["translation"][self.batch, pred]  # (M, 3)
        self.rotation = outputs["rotation"][self.batch, pred]  # (M, 3, 3)
        self.joints = outputs["joints"][self.batch, pred]  # (M, 22)
        self.gt = {k: torch.cat([t[k][j.to(t[k].device)].to(like) for t, (_, j) in zip(targets, indices)])
                   for k in ("translation", "rotation", "joints")}
        # (M,): GraspBatch wants a scale, but the hand's geometry does not depend on it (the
        # object clouds are already at scale)
        self.scale = like.new_ones(self.n)
        self.zero = 0 * like.sum()  # a connected zero for an empty batch

    @cached_property
    def T_obj_link(self) -> torch.Tensor:
        """``(M, L, 4, 4)`` predicted hands, with gradients."""
        return self.hand.link_poses(GraspBatch(self.translation, self.rotation, self.joints, self.scale))

    @cached_property
    def surface_gt(self) -> torch.Tensor:
        """``(M, S, 3)`` ground-truth hands' surface points (no gradient)."""
        with torch.no_grad():
            g = GraspBatch(self.gt["translation"], self.gt["rotation"], self.gt["joints"], self.scale)
            return self.hand.surface_points(self.hand.link_poses(g))

    @cached_property
    def object_points(self) -> torch.Tensor:
        """``(M, P, 3)`` each pair's object cloud, in the hand's dtype (clouds of
        different sizes are padded with points :data:`_FAR` away)."""
        clouds = [t["points"].to(device=self.hand.device, dtype=self.hand.dtype) for t in self.targets]
        stacked = nn.utils.rnn.pad_sequence(clouds, batch_first=True, padding_value=_FAR)  # (B, P, 3)
        return stacked[self.batch.to(stacked.device)]


class SetCriterion(nn.Module):
    """DGTR's losses (module doc).

    Args:
        matcher: a :class:`~dgtr.model.matcher.HungarianMatcher` (dynamic matching).
        hand: a :class:`~dgtr.hand.model.HandModel` on the outputs' device (not moved
            by :meth:`to`: it is not a module).
        weights: one float per name in :data:`LOSS_NAMES` (:data:`STAGE_WEIGHTS` has
            DSMT's); a name that is not a loss, or a loss without a weight, raises.
        translation_range: metres; must equal the matcher's.
        contact_threshold: metres, for the distance loss.
        penetration_exponent: per-point power of the depth in the object-penetration loss.
        smooth_l1_beta: the translation and joint losses' smooth-L1 ``beta`` (normalised units).
    """

    def __init__(self, matcher, hand, weights: dict[str, float], *, translation_range: float = TRANSLATION_RANGE,
                 contact_threshold: float = CONTACT_THRESHOLD, penetration_exponent: float = 2.0,
                 smooth_l1_beta: float = 1.0, chamfer_points: int = CHAMFER_POINTS,
                 penetration_points: int = PENETRATION_POINTS):
        super().__init__()
        self.losses = {name: getattr(self, f"loss_{name}") for name in LOSS_NAMES}
        unknown = sorted(set(weights) - set(self.losses))
        if unknown:
            hints = {k: difflib.get_close_matches(k, LOSS_NAMES, n=1) for k in unknown}
            hint = "; ".join(f"{k!r}: did you mean {h[0]!r}?" for k, h in hints.items() if h)
            raise ValueError(f"weights: {unknown} are not losses{' (' + hint + ')' if hint else ''}; "
                             f"the losses are {list(LOSS_NAMES)}")
        missing = [n for n in LOSS_NAMES if n not in weights]
        if missing:
            raise ValueError(f"weights: no weight for the losses {missing}; give every loss a weight (0 disables it)")
        bad = {k: v for k, v in weights.items() if not _non_negative(v)}
        if bad:
            raise ValueError(f"weights: expected finite non-negative numbers, got {bad}")
        matcher_range = getattr(matcher, "translation_range", translation_range)
        if matcher_range != translation_range:
            raise ValueError(f"translation_range: {translation_range} differs from the matcher's {matcher_range}")
        if not contact_threshold > 0:
            raise ValueError(f"contact_threshold: expected a positive number of metres, got {contact_threshold}")
        self.matcher, self.hand = matcher, hand
        self.weights = {n: float(weights[n]) for n in LOSS_NAMES}
        self.translation_range, self.contact_threshold = translation_range, contact_threshold
        self.penetration_exponent, self.smooth_l1_beta = penetration_exponent, smooth_l1_beta
        if not (int(chamfer_points) >= 1 and int(penetration_points) >= 1):
            raise ValueError(f"chamfer_points {chamfer_points} and penetration_points {penetration_points}: "
                             "expected positive integers")
        self.chamfer_points, self.penetration_points = int(chamfer_points), int(penetration_points)
        self._memo: dict | None = None

    # ------------------------------------------------------------------ matched pairs
    def _matched(self, outputs: dict, targets: list[dict], indices: Indices) -> _Matched:
        """The pairs of one layer; shared by that layer's losses during :meth:`forward`."""
        if self._memo is None:
            return _Matched(self.hand, outputs, targets, indices)
        key = (id(outputs), id(targets), id(indices))
        if key not in self._memo:
            self._memo[key] = _Matched(self.hand, outputs, targets, indices)
        return self._memo[key]

    # ------------------------------------------------------------------ losses
    def loss_translation(self, outputs, targets, indices, n_matched):
        m, r = self._matched(outputs, targets, indices), self.translation_range
        loss = F.smooth_l1_loss(normalize_translation(m.translation, r), normalize_translation(m.gt["translation"], r),
                                reduction="sum", beta=self.smooth_l1_beta)
        return {"loss_translation": loss / n_matched}

    def loss_joints(self, outputs, targets, indices, n_matched):
        m = self._matched(outputs, targets, indices)
        loss = F.smooth_l1_loss(normalize_joints(m.joints), normalize_joints(m.gt["joints"]),
                                reduction="sum", beta=self.smooth_l1_beta)
        return {"loss_joints": loss / n_matched}

    def loss_rotation(self, outputs, targets, indices, n_matched):
        m = self._matched(outputs, targets, indices)
        d = rotation_distance(matrix_to_quaternion(m.rotation), matrix_to_quaternion(m.gt["rotation"]))  # (M,)
        return {"loss_rotation": d.sum() / n_matched}

    def loss_chamfer(self, outputs, targets, indices, n_matched):
        m = self._matched(outputs, targets, indices)
        if m.n == 0:
            return {"loss_chamfer": m.zero}
        p, g = self.hand.surface_points(m.T_obj_link), m.surface_gt  # (M, S, 3) each
        p_to_g, g_to_p = _nearest(p, g, both=True)  # (M, S) each
        d = (p - _take(g, p_to_g)).square().sum(-1).mean(-1) + (g - _take(p, g_to_p)).square().sum(-1).mean(-1)
        d = d * self.chamfer_points  # the sum over chamfer_points points per direction
        return {"loss_chamfer": d.sum().to(m.zero.dtype) / n_matched}

    def loss_self_penetration(self, outputs, targets, indices, n_matched):
        m = self._matched(outputs, targets, indices)
        if m.n == 0:
            return {"loss_self_penetration": m.zero}
        e = self.hand.self_penetration_energy(m.T_obj_link)  # (M,)
        return {"loss_self_penetration": e.sum().to(m.zero.dtype) / n_matched}

    def loss_object_penetration(self, outputs, targets, indices, n_matched):
        m = self._matched(outputs, targets, indices)
        if m.n == 0:
            return {"loss_object_penetration": m.zero}
        T, pts = m.T_obj_link, m.object_points  # (M, L, 4, 4), (M, P, 3)
        per_pair = pts.shape[1] * len(self.hand.geom_kind) * 3  # the SDF pass's (G, P, 3) block
        e = torch.cat([penetration_energy(self.hand, T[s], pts[s], exponent=self.penetration_exponent)
                       for s in _chunks(m.n, per_pair)])  # (M,)
        e = e * (self.penetration_points / pts.shape[1])  # as a sum over penetration_points points
        return {"loss_object_penetration": e.sum().to(m.zero.dtype) / n_matched}

    def loss_distance(self, outputs, targets, indices, n_matched):
        m = self._matched(outputs, targets, indices)
        if m.n == 0:
            return {"loss_distance": m.zero}
        c, pts = self.hand.contact_candidates(m.T_obj_link), m.object_points  # (M, K, 3), (M, P, 3)
        d = (c - _take(pts, _nearest(c, pts))).square().sum(-1).clamp_min(1e-12).sqrt()  # (M, K)
        close = d.detach() < self.contact_threshold
        return {"loss_distance": (d * close).mean(-1).sum().to(m.zero.dtype) / n_matched}

    # ------------------------------------------------------------------ forward
    def forward(self, outputs: dict, targets: list[dict], indices: Indices | None = None, *,
                aux_indices: list[Indices] | None = None) -> dict:
        """Weighted losses of every layer.

        Args:
            outputs: :mod:`dgtr.model`'s output dict (``aux_outputs`` optional).
            targets: one target dict per item.
            indices: ``None``: dynamic matching, the matcher runs on every layer. Given
                (static matching): the per-item ``(pred_idx, tgt_idx)`` pairs of the final
                layer, e.g. recorded from an earlier call's ``"indices"``; they are reused
                for every auxiliary layer unless ``aux_indices`` is given.
            aux_indices: one ``indices`` list per ``aux_outputs`` layer (only with ``indices``).

        Returns:
            ``loss_<name>`` (final layer) and ``loss_<name>_aux<l>`` (decoder layer ``l``),
            each weighted, for every loss with a non-zero weight; ``loss``: their sum;
            ``indices``: the final layer's pairs used; ``aux_indices``: the aux layers'.
        """
        aux = list(outputs.get("aux_outputs") or [])
        if aux_indices is not None:
            if indices is None:
                raise ValueError("aux_indices: given without indices; static matching gives the final layer's indices")
            if len(aux_indices) != len(aux):
                raise ValueError(f"aux_indices: expected {len(aux)} lists (one per aux_outputs layer), "
                                 f"got {len(aux_indices)}")
        layer_indices = [indices] + (list(aux_indices) if aux_indices is not None else [indices] * len(aux))
        active = [n for n in LOSS_NAMES if self.weights[n] != 0]
        out, used = {}, []
        self._memo = {}
        try:
            for layer, (layer_outputs, idx) in enumerate(zip([outputs] + aux, layer_indices)):
                suffix = "" if layer == 0 else f"_aux{layer - 1}"
                check_outputs(layer_outputs, targets)
                idx = self.matcher(layer_outputs, targets) if idx is None else _check_indices(idx, layer_outputs,
                                                                                               targets, suffix)
                n_matched = max(sum(len(i) for i, _ in idx), 1)
                for name in active:
                    for key, value in self.losses[name](layer_outputs, targets, idx, n_matched).items():
                        out[key + suffix] = self.weights[name] * value
                used.append(idx)
        finally:
            self._memo = None
        out["loss"] = sum(out.values()) if out else 0 * outputs["translation"].sum()
        out["indices"], out["aux_indices"] = used[0], used[1:]
        return out


def _non_negative(v) -> bool:
    try:
        return math.isfinite(float(v)) and float(v) >= 0 and not isinstance(v, bool)
    except (TypeError, ValueError):
        return False


def _check_indices(indices, outputs: dict, targets: list[dict], suffix: str) -> Indices:
    """Given (static) indices as int64 CPU tensors; a wrong length or range raises."""
    where = f"indices{' for layer ' + suffix[1:] if suffix else ''}"
    B, N = outputs["translation"].shape[:2]
    if len(indices) != B:
        raise ValueError(f"{where}: expected {B} (pred_idx, tgt_idx) pairs (one per item), got {len(indices)}")
    out = []
    for b, (i, j) in enumerate(indices):
        i, j = (torch.as_tensor(x, dtype=torch.int64).cpu().reshape(-1) for x in (i, j))
        G = targets[b]["translation"].shape[0]
        if len(i) != len(j) or len(i) > min(N, G):
            raise ValueError(f"{where}[{b}]: expected two equal-length index tensors of at most min(N, G_b) = "
                             f"{min(N, G)}, got {len(i)} and {len(j)}")
        if len(i) and (i.min() < 0 or i.max() >= N or j.min() < 0 or j.max() >= G):
            raise ValueError(f"{where}[{b}]: pred_idx must be in [0, {N}) and tgt_idx in [0, {G})")
        if len(i.unique()) != len(i) or len(j.unique()) != len(j):
            raise ValueError(f"{where}[{b}]: an index repeats; an assignment is one-to-one")
        out.append((i, j))
    return out
