"""``dgtr``: DGTR as a :class:`~dgtr.learning.method.GraspMethod` for ``bench run``.

    bench run --dataset mini:test --methods gt,dgtr
    bench run ... --methods raw=dgtr,tta=dgtr,star=dgtr --method-arg raw.tta=False --method-arg star.top_k=4

Options (``--method-arg LABEL.KEY=VALUE``):

- ``checkpoint``: a folder written by ``bench train dgtr`` (``OUT/model``); default: the
  shipped :data:`SHIPPED_CHECKPOINT`.
- ``tta`` (default ``True``): refine with AB-TTA (:mod:`dgtr.model.tta`); ``False``
  scores the raw network.
- ``top_k`` (default ``None``): DGTR* -- keep the ``k`` best of the ``N`` grasps per
  observation by contact points and penetration (:mod:`dgtr.model.selection`).
- ``device`` (default ``"cpu"``; ``"cuda"`` when present).
- ``tta_<field>``: any field of :class:`~dgtr.model.tta.TTAConfig`, e.g. ``tta_steps=50``,
  ``tta_tau=0.02``, ``tta_distance="vanilla"``, ``tta_moderate_translation=true`` (the
  paper's translation moderation; off by default, chosen on validation). Values are
  checked against the field's type (``false``, ``False`` and ``0`` differ: only the
  first two are a bool).

An observation the network cannot use (non-finite points, fewer points than the first
set-abstraction layer needs) gets no grasps and one line on stderr; the run goes on.
Clouds with more points than the network's ``n_points`` are reduced to that many by
farthest-point sampling (deterministic).
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Sequence

import torch

from dgtr.grasp import GraspBatch
from dgtr.learning.adapter import LearnedMethod, load_trained
from dgtr.learning.method import MethodError, Observation
from dgtr.model.dsmt import DSMT

__all__ = ["DGTRMethod", "SHIPPED_CHECKPOINT", "load_dgtr"]

#: the checkpoint ``bench train dgtr`` made on the bundled mini benchmark (issue 23's third
#: retrain's recipe on ``mini:train-full``, with SO(3) augmentation, at the object-penetration
#: weight 500 that validation chose; how it was trained and chosen: its TRAINING.md). The three
#: before it, ``weights/dgtr_mini_aug23`` (the same recipe at weight 50), ``weights/dgtr_mini_full23``
#: (the second retrain) and ``weights/dgtr_mini`` (the first checkpoint), stay beside it for comparison.
SHIPPED_CHECKPOINT = Path(__file__).resolve().parent / "weights" / "dgtr_mini_pen23"


def load_dgtr(path: str | Path, *, device: str | torch.device = "cpu"):
    """``(model, TrainConfig)`` from a checkpoint folder (training or shipped)."""
    return load_trained(DGTRMethod.recipe.named(DGTRMethod.name), path, device=device)


class DGTRMethod(LearnedMethod):
    """DGTR (+ AB-TTA, + DGTR* top-k); see the module doc."""

    recipe = DSMT()
    shipped_checkpoint = SHIPPED_CHECKPOINT

    def __init__(self, *, checkpoint: str | Path | None = None, tta: bool = True, top_k: int | None = None,
                 device: str = "cpu", **tta_fields) -> None:
        from dgtr.hand.model import HandModel
        from dgtr.learning.method import prefixed_options
        from dgtr.model.tta import TTAConfig

        self.tta_config = prefixed_options(tta_fields, TTAConfig, method=self.name,
                                           others="checkpoint, tta, top_k, device")
        if top_k is not None and (not isinstance(top_k, int) or top_k < 1):
            raise MethodError(f"top_k: expected a positive integer or None, got {top_k!r}")
        super().__init__(checkpoint=checkpoint, device=device)
        self.tta, self.top_k = bool(tta), top_k
        self._use_cache = True
        self.hand = HandModel(n_surface_points=1024).to(device=self.device)

    @classmethod
    def check_options(cls, options: dict) -> None:
        """``options``: the ``tta_<field>`` ones (the named ones are the registry's)."""
        from dgtr.learning.method import prefixed_options
        from dgtr.model.tta import TTAConfig

        prefixed_options(options, TTAConfig, method=cls.name, others="checkpoint, tta, top_k, device")

    @property
    def n_points(self) -> int:
        return self.config.model.n_points

    @contextlib.contextmanager
    def uncached(self):
        """Inside it, AB-TTA is always computed, and its result is not cached."""
        before, self._use_cache = self._use_cache, False
        try:
            yield
        finally:
            self._use_cache = before

    def _tta_key(self, observations: Sequence[Observation], seed: int) -> tuple:
        import hashlib

        h = hashlib.sha256()
        for o in observations:
            h.update(f"{o.code}|{o.scale!r}|".encode())
            h.update(o.points.detach().cpu().contiguous().numpy().tobytes())
        return (self.checkpoint_sha256, repr(self.tta_config), str(self.device), seed, h.hexdigest())

    def sample(self, clouds: torch.Tensor, scales: list[float], observations: list[Observation],
               generator: torch.Generator) -> list[GraspBatch]:
        from dgtr.model.selection import select_top_k
        from dgtr.model.tta import ab_tta

        preds = self.model.predict_grasps(clouds, torch.tensor(scales, dtype=torch.float32, device=self.device))
        grasps = GraspBatch.cat(preds)
        owner = torch.cat([torch.full((len(p),), j, dtype=torch.long) for j, p in enumerate(preds)])
        full = [o.points.to(self.device, torch.float32) for o in observations]
        per_grasp = torch.stack(full)[owner.to(self.device)]  # (G, P, 3): clouds of one size (the run's)
        if self.tta:
            key = self._tta_key(observations, generator.initial_seed())  # predict()'s seed
            cached = _TTA_CACHE.get(key) if self._use_cache else None
            if cached is None:
                with torch.enable_grad():
                    grasps = ab_tta(self.hand, grasps, per_grasp, self.tta_config)
                if self._use_cache:
                    _TTA_CACHE.clear()  # one entry: a run asks for the same batch under two labels in a row
                    _TTA_CACHE[key] = grasps
            else:
                grasps = cached
        keep = torch.arange(len(grasps))
        if self.top_k is not None:
            with torch.enable_grad():
                keep = select_top_k(self.hand, grasps, per_grasp, owner, k=self.top_k)
        return [grasps[keep[owner[keep] == j]] for j in range(len(observations))]


#: the last AB-TTA result, keyed by everything it depends on (:meth:`DGTRMethod._tta_key`):
#: ``dgtr`` and ``dgtr_star=dgtr --method-arg dgtr_star.top_k=4`` in one run refine the same
#: batch once (AB-TTA is deterministic; the cache changes no number)
_TTA_CACHE: dict[tuple, GraspBatch] = {}
