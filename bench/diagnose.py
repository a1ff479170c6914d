"""Does a method's output depend on the object? ``bench diagnose``.

Each figure is printed beside two references: the dataset's own ground truth (``gt``: a
seeded subset of ``k`` of each object's grasps, as if it were a method) and an
object-blind predictor (``blind``: the same ``k`` palms, drawn once from a reference
dataset's grasps, for every object).

- **palm ratio**: the mean distance from each predicted palm to the nearest ground-truth
  palm of its *own* object, over the same against *another* object's grasps (the mean
  over the other objects, one at a time, each a random subset of the own set's size, so
  that a nearest distance means the same against either; each object at its own scale,
  in its own frame). Every row is scored against the same sets: the object's grasps less
  the ground truth's own subset. An object-blind predictor scores 1.00; the
  ground truth's own subset (scored against the object's remaining grasps) is the
  floor this figure can reach, since the grasps surround each object.
- **swap test**: the predictions for object ``i`` scored on object ``i`` and, moved to
  object ``i + 1`` of the list (cyclically; the grasps' scale set to its scale), on that
  object: Pen, hand depth, η_np, and success (the six-direction hold test) with
  ``simulate``. For a method that sees the object the own figures are better than the
  swapped ones; for an object-blind one they are the same in the mean.
- **query spread** (methods whose ``k`` grasps per object come in a fixed query order,
  e.g. DGTR's raw queries): how far one query's palm moves across objects, against how
  far the ``k`` palms of one object spread (cm, mean distance to the centroid).
- **train/eval gap** (DGTR): the same clouds through the network in train mode (batch
  statistics, dropout) and in eval mode: mean palm distance (cm) and rotation angle (deg)
  between corresponding queries. Static matching recorded in one mode and used in the
  other inherits this gap.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import torch

from dgtr.grasp import GraspBatch

__all__ = ["ObjectCase", "load_cases", "reference_sets", "palm_ratio", "swap_test", "query_spread", "train_eval_gap", "output_gap",
           "blind_palms", "gt_subsets", "diagnose"]


@dataclasses.dataclass
class ObjectCase:
    """One object of the diagnosis: its model, its observation (at its smallest scale)
    and its ground-truth grasps at that scale."""

    code: str
    obj: object
    observation: object
    gt: GraspBatch


def load_cases(ds, codes: Sequence[str], *, seed: int = 0) -> list[ObjectCase]:
    """An :class:`ObjectCase` per code of the dataset ``ds``; objects without a valid
    grasp scale are skipped."""
    from bench.evaluate import observations
    from dgtr.grasp import group_by_scale

    out = []
    for code in codes:
        obj, grasps = ds.load_object(code), ds.grasps(code)
        obs = observations(code, obj, grasps.scale.numpy(), seed=seed)
        if not obs:
            continue
        keep = torch.as_tensor(group_by_scale(grasps.scale)[obs[0].scale])  # the grasps at its smallest scale
        out.append(ObjectCase(code, obj, obs[0], grasps[keep]))
    return out


def _nearest_mean(t: torch.Tensor, ref: torch.Tensor) -> float:
    """Mean over ``t (P, 3)`` of the distance to the nearest of ``ref (G, 3)`` (metres)."""
    if not len(t) or not len(ref):
        return float("nan")
    return float(torch.cdist(t.double(), ref.double()).min(dim=1).values.mean())


def reference_sets(cases: Sequence[ObjectCase], exclude: Sequence[torch.Tensor], *, seed: int = 0):
    """The palm ratio's references, the same for every row: ``own[i]``, case ``i``'s
    ground-truth palms less ``exclude[i]`` (the ground truth's own subset), and
    ``other[i][j]``, as many palms drawn (seeded) from case ``j``'s grasps -- sets of one
    size, so that a nearest distance means the same against either."""
    g = torch.Generator().manual_seed(seed + 1)
    own, other = [], []
    for i, c in enumerate(cases):
        mask = torch.ones(len(c.gt), dtype=torch.bool)
        mask[exclude[i]] = False
        own.append(c.gt.translation[mask])
        n = int(mask.sum())
        other.append({j: d.gt.translation[torch.randperm(len(d.gt), generator=g)[:n]]
                      for j, d in enumerate(cases) if j != i})
    return own, other


def palm_ratio(preds: Sequence[GraspBatch], refs) -> dict[str, float]:
    """``ratio``, ``own_cm``, ``other_cm`` (module doc) of ``preds`` (one batch per case)
    against :func:`reference_sets`' ``refs``."""
    own_ref, other_ref = refs
    own = np.array([_nearest_mean(p.translation, r) for p, r in zip(preds, own_ref)])
    other = np.array([np.mean([_nearest_mean(p.translation, r) for r in rs.values()]) for p, rs in zip(preds, other_ref)])
    ok = np.isfinite(own) & np.isfinite(other)  # a case with no grasp left for its own reference counts for neither
    if not ok.any():
        return dict(ratio=float("nan"), own_cm=float("nan"), other_cm=float("nan"))
    own_m, other_m = float(own[ok].mean()), float(other[ok].mean())
    return dict(ratio=own_m / other_m, own_cm=100 * own_m, other_cm=100 * other_m)


def _at_scale(g: GraspBatch, scale: float) -> GraspBatch:
    return GraspBatch(g.translation, g.rotation, g.joints, torch.full_like(g.scale, scale))


def _penetration(hands, obj, g: GraspBatch) -> tuple[np.ndarray, np.ndarray]:
    """``(Pen cm, hand depth cm)`` of ``g`` on ``obj`` (the judge's kernels), no simulation."""
    from dgtr.hand.penetration import hand_in_object_depth
    from sim_eval.metrics.penetration import pen_cm, penetration_cm

    pen_hand, depth_hand = hands
    g = g.to(dtype=torch.float64)
    with torch.no_grad():
        pen = penetration_cm(pen_hand, obj, g)
        depth = pen_cm(hand_in_object_depth(depth_hand, obj, g).double().cpu().numpy())
    return pen, depth


def swap_test(preds: Sequence[GraspBatch], cases: Sequence[ObjectCase], *, pool=None, protocol=None,
              hands=None) -> dict[str, dict[str, float]]:
    """``{"own": figures, "swapped": figures}`` with ``pen_cm``, ``hand_depth_cm``,
    ``eta_np`` and, with a ``pool`` (simulation, every job queued at once), ``success_any``
    (module doc)."""
    from sim_eval.metrics.penetration import eta_np, pen_cm

    hands = hands or _hands()
    out = {}
    for which, shift in (("own", 0), ("swapped", 1)):
        jobs = [(cases[(i + shift) % len(cases)], p) for i, p in enumerate(preds) if len(p)]
        jobs = [(c.obj, _at_scale(p, c.observation.scale)) for c, p in jobs]
        if pool is not None:
            results = list(pool.run_many(jobs, protocol=protocol))
            pens = [pen_cm(r.penetration_m) for r in results]
            depths = [pen_cm(r.hand_depth_m) for r in results]
        else:
            pens, depths = zip(*(_penetration(hands, obj, g) for obj, g in jobs))
        pen, depth = np.concatenate(pens), np.concatenate(depths)
        fig = dict(pen_cm=float(np.nanmean(pen)), hand_depth_cm=float(np.nanmean(depth)), eta_np=eta_np(pen, depth))
        if pool is not None:
            fig["success_any"] = float(100 * np.concatenate([r.success_any for r in results]).mean())
        out[which] = fig
    return out


def query_spread(preds: Sequence[GraspBatch]) -> dict[str, float] | None:
    """``across_cm`` (one query's palm across objects) and ``within_cm`` (one object's
    palms), mean distance to the centroid; ``None`` unless every object has the same
    number of grasps (a fixed query order)."""
    sizes = {len(p) for p in preds}
    if len(sizes) != 1 or 0 in sizes or len(preds) < 2:
        return None
    t = torch.stack([p.translation.double() for p in preds])  # (O, Q, 3)
    across = (t - t.mean(0, keepdim=True)).norm(dim=-1).mean()
    within = (t - t.mean(1, keepdim=True)).norm(dim=-1).mean()
    return dict(across_cm=100 * float(across), within_cm=100 * float(within))


def train_eval_gap(model: torch.nn.Module, clouds: torch.Tensor, *, seed: int = 0) -> dict[str, float] | None:
    """Mean palm distance (cm) and rotation angle (deg) between the train-mode and the
    eval-mode outputs of ``model`` on ``clouds (B, P, 3)``; ``None`` for a model whose
    output is not DGTR's dict (``translation``, ``rotation``). The model's mode is kept."""
    was = model.training
    try:
        with torch.no_grad():
            model.eval()
            a = model(clouds)
            if not (isinstance(a, dict) and "translation" in a and "rotation" in a):
                return None
            model.train()
            torch.manual_seed(seed)
            b = model(clouds)
    finally:
        model.train(was)
    palm_cm, rotation_deg = output_gap(a, b)
    return dict(palm_cm=palm_cm, rotation_deg=rotation_deg)


def output_gap(a: dict, b: dict) -> tuple[float, float]:
    """Mean palm distance (cm) and rotation angle (deg) between two DGTR outputs
    (``translation (B, N, 3)``, ``rotation (B, N, 3, 3)``), query by query."""
    d = (a["translation"] - b["translation"]).norm(dim=-1).mean()
    rel = a["rotation"].transpose(-1, -2) @ b["rotation"]
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return 100 * float(d), math.degrees(float(torch.arccos(cos).mean()))


def gt_subsets(cases: Sequence[ObjectCase], k: int, *, seed: int = 0) -> tuple[list[GraspBatch], list[torch.Tensor]]:
    """``k`` of each case's ground-truth grasps (seeded; all of them where it has fewer),
    and their indices."""
    g = torch.Generator().manual_seed(seed)
    idx = [torch.randperm(len(c.gt), generator=g)[:k] for c in cases]
    return [c.gt[i] for c, i in zip(cases, idx)], idx


def blind_palms(reference, k: int, *, seed: int = 0) -> GraspBatch:
    """``k`` grasps drawn (seeded) from the dataset ``reference``'s grasps, pooled over its
    objects: one object-blind prediction for every object."""
    g = torch.Generator().manual_seed(seed)
    pool = GraspBatch.cat([reference.grasps(c) for c in reference.codes])
    return pool[torch.randperm(len(pool), generator=g)[:k]]


def _hands():
    from dgtr.hand.model import HandModel
    from dgtr.hand.penetration import HAND_DEPTH_POINTS

    return HandModel(dtype=torch.float64), HandModel(n_surface_points=HAND_DEPTH_POINTS, dtype=torch.float64)


def diagnose(method, cases: Sequence[ObjectCase], *, blind: GraspBatch, k: int = 16, seed: int = 0,
             pool=None, protocol=None) -> dict:
    """Every figure of the module doc for ``method`` (a built
    :class:`~dgtr.learning.method.GraspMethod`) and its two references, as
    ``{figure: {"method": ..., "gt": ..., "blind": ...}}``."""
    hands = _hands()
    preds = method.predict([c.observation for c in cases], seed=seed)
    gt, gt_idx = gt_subsets(cases, k, seed=seed)
    blinds = [_at_scale(blind, c.observation.scale) for c in cases]
    refs = reference_sets(cases, gt_idx, seed=seed)
    out = dict(palm_ratio={name: palm_ratio(p, refs) for name, p in (("method", preds), ("gt", gt), ("blind", blinds))},
               swap_test={name: swap_test(p, cases, pool=pool, protocol=protocol, hands=hands)
                          for name, p in (("method", preds), ("gt", gt), ("blind", blinds))},
               query_spread=dict(method=query_spread(preds), blind=query_spread(blinds)))
    model = getattr(method, "model", None)
    gap = None
    if isinstance(model, torch.nn.Module) and hasattr(method, "n_points"):
        from dgtr.learning.adapter import fit_cloud

        clouds = torch.stack([fit_cloud(c.observation.points, method.n_points) for c in cases])
        gap = train_eval_gap(model, clouds.to(next(model.parameters()).device), seed=seed)
    out["train_eval_gap"] = dict(method=gap)
    out["n_objects"], out["n_grasps"] = len(cases), [len(p) for p in preds]
    return out
