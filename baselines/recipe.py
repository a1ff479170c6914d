"""What the baselines' training recipes share: one stage, a batch of ground-truth grasps
per item, and the ``[train]`` section.

A baseline subclasses :class:`BaselineRecipe` and implements :meth:`~BaselineRecipe.build`
and :meth:`~BaselineRecipe.batch_losses`; :class:`~dgtr.learning.trainer.Trainer` does
the rest. A batch (:func:`sample_batch`) is ``batch_size`` training items with
``grasps_per_object`` of each item's ground-truth grasps, drawn from the step's generator.
"""
from __future__ import annotations

import dataclasses

import torch

from dgtr.errors import UsageError
from dgtr.learning.config import MethodConfig, TrainerSettings
from dgtr.learning.recipe import Recipe

__all__ = ["BaselineTrainSettings", "BaselineRecipe", "sample_batch"]


@dataclasses.dataclass(frozen=True)
class BaselineTrainSettings(TrainerSettings):
    """``[train]`` of every baseline: the shared keys (:class:`TrainerSettings`, the same
    ``dataset``, ``val_objects``, ``max_objects`` and ``seed`` as DGTR's), ``steps``,
    ``grasps_per_object`` (ground-truth grasps per item in a batch) and ``hand_points``
    (the hand's surface points in the losses)."""

    dataset: str = "mini:train-full"
    batch_size: int = 8
    lr: float = 1e-3
    grad_clip: float = 1.0
    threads: int = 1
    steps: int = 1000
    grasps_per_object: int = 4
    hand_points: int = 256


class BaselineRecipe(Recipe):
    """A trainable baseline (subclass). ``ModelConfig`` has an ``encoder`` field, a key of
    :data:`baselines.common.ENCODERS`."""

    TrainSettings = BaselineTrainSettings

    def check_config(self, config: MethodConfig, where: str) -> None:
        from baselines.common import ENCODERS

        encoder = getattr(config.model, "encoder", "cpu")
        if encoder not in ENCODERS:
            raise UsageError(f"{where}: [model] encoder = {encoder!r}; expected one of {', '.join(ENCODERS)}")
        t = config.train
        if t.batch_size < 1 or t.grasps_per_object < 1 or t.steps < 1:
            raise UsageError("train.batch_size, train.grasps_per_object and train.steps must be at least 1")

    def n_points(self, config: MethodConfig) -> int:
        from baselines.common import ENCODERS

        return ENCODERS[config.model.encoder][0]

    def hand_points(self, config: MethodConfig) -> int:
        return config.train.hand_points

    def batch_losses(self, model: torch.nn.Module, batch: dict, config: MethodConfig, hand,
                     generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Scalar loss terms of ``batch`` (:func:`sample_batch`), unweighted, plus ``loss``
        (the weighted sum that is minimised)."""
        raise NotImplementedError

    def losses(self, trainer, items, *, stage, step, generator, share):
        batch = sample_batch(trainer.data, items, trainer.cfg.train.grasps_per_object, generator, trainer.device)
        if share != slice(None):
            batch = {k: v[share] for k, v in batch.items()}
        terms = self.batch_losses(trainer.model, batch, trainer.cfg, trainer.hand, generator)
        return terms, float(len(batch["all"]))


def sample_batch(data, items: list[int], k: int, generator: torch.Generator, device) -> dict:
    """``items`` of a :class:`GraspSetDataset` with ``k`` ground-truth grasps each (drawn
    without replacement where an item has ``k`` or more, else with)::

        points (B, P, 3), normals (B, P, 3), scale (B,), translation (B, k, 3),
        rotation (B, k, 3, 3), joints (B, k, 22), all: B dicts of every ground-truth grasp
    """
    out = dict(points=[], normals=[], scale=[], translation=[], rotation=[], joints=[], all=[])
    for i in items:
        it = data[i]
        G = len(it["translation"])
        pick = (torch.randperm(G, generator=generator)[:k] if G >= k
                else torch.randint(G, (k,), generator=generator))
        out["points"].append(it["points"])
        out["normals"].append(it["normals"])
        out["scale"].append(it["scale"])
        for key in ("translation", "rotation", "joints"):
            out[key].append(it[key][pick])
        out["all"].append({key: it[key].to(device) for key in ("translation", "rotation", "joints")})
    batch = {key: torch.stack(v).to(device) for key, v in out.items() if key not in ("scale", "all")}
    batch["scale"] = torch.tensor(out["scale"], dtype=torch.float32, device=device)
    batch["all"] = out["all"]
    return batch
