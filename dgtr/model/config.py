"""Every number of a DGTR training run, in one config, read from and dumped to TOML.

    cfg = TrainConfig.from_toml("configs/dgtr_mini.toml").override(["train.batch_size=8"])
    cfg.dump_toml(out / "config.toml")

Sections: ``[model]`` (:class:`~dgtr.model.dgtr.DGTRConfig`'s fields), ``[train]``
(:class:`TrainSettings`), ``[loss]`` (:class:`LossWeights`): a
:class:`~dgtr.learning.config.MethodConfig` of DGTR's recipe (:class:`~dgtr.model.dsmt.DSMT`).
An unknown key anywhere is refused with the known ones; ``--set SECTION.KEY=VALUE``
overrides one value.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from dgtr.learning.config import MethodConfig, TrainerSettings, read_toml

__all__ = ["TrainSettings", "LossWeights", "TrainConfig", "DGTRSections"]


@dataclasses.dataclass(frozen=True)
class TrainSettings(TrainerSettings):
    """DGTR's ``[train]``: the shared keys (:class:`~dgtr.learning.config.TrainerSettings`)
    and the DSMT schedule (:mod:`dgtr.model.dsmt`).

    Stage lengths are optimiser steps: ``dmt_steps`` (dynamic matching, no penetration),
    ``smw_steps`` (static-matching warm-up) and ``smpt_steps`` (static matching with
    penetration and distance losses). ``n_points``: points of each training cloud.
    ``so3_augment``: rotate each item's cloud and grasps by a random rotation every DMT step
      (never in the static stages: their recorded matching is in the object's own frame).
    ``aux_loss``: every decoder layer's output gets the losses (DETR; the paper), else
    only the last. ``chamfer_points``: hand surface points of the chamfer loss (the
    paper: 1,024; the loss's cost grows with their square).

    Ablations (``bench experiment dsmt``, ``lambda-pen``): ``static_matching = false``
    makes SMW and SMPT match dynamically too (DSMT without static matching; with
    ``dmt_steps = smw_steps = 0``, a single stage trained with the penetration loss from
    the first step: no DSMT at all). ``pen_ramp_steps``: the object-penetration weight
    rises linearly from ``object_penetration / pen_ramp_steps`` to ``object_penetration``
    over SMPT's first ``pen_ramp_steps`` steps (0: the full weight from SMPT's first
    step); validation always uses the full weight.
    """

    weight_decay: float = 5e-6
    n_points: int = 4096
    dmt_steps: int = 1500
    smw_steps: int = 500
    smpt_steps: int = 500
    so3_augment: bool = False
    aux_loss: bool = True
    chamfer_points: int = 1024
    static_matching: bool = True
    pen_ramp_steps: int = 0

    @property
    def total_steps(self) -> int:
        return self.dmt_steps + self.smw_steps + self.smpt_steps


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """The paper's λ (and the SMPT distance weight). ``object_penetration`` and
    ``distance`` apply in SMPT only; DMT and SMW train without them."""

    translation: float = 10.0
    joints: float = 10.0
    rotation: float = 10.0
    chamfer: float = 1.0
    self_penetration: float = 10.0
    object_penetration: float = 50.0
    distance: float = 10.0
    match_translation: float = 2.0
    match_joints: float = 1.0
    match_rotation: float = 2.0

    def for_stage(self, stage: str) -> dict[str, float]:
        """The criterion's weights in DSMT stage ``stage`` (``dmt``, ``smw``, ``smpt``):
        one per loss; object penetration and distance are 0 outside SMPT."""
        if stage not in ("dmt", "smw", "smpt"):
            raise ValueError(f"stage: expected dmt, smw or smpt, got {stage!r}")
        smpt = stage == "smpt"
        return dict(translation=self.translation, joints=self.joints, rotation=self.rotation, chamfer=self.chamfer,
                    self_penetration=self.self_penetration,
                    object_penetration=self.object_penetration if smpt else 0.0,
                    distance=self.distance if smpt else 0.0)


class DGTRSections:
    """The config side of DGTR's recipe (:class:`~dgtr.model.dsmt.DSMT` derives from it):
    the section classes :class:`MethodConfig` reads."""

    TrainSettings = TrainSettings
    LossConfig = LossWeights
    train_defaults: dict = {}

    @property
    def ModelConfig(self):
        from dgtr.model.dgtr import DGTRConfig

        return DGTRConfig

    def check_config(self, config, where: str) -> None:
        """Every DGTR config that parses trains."""

    def config_from_dict(self, d: dict, *, where: str = "config") -> "TrainConfig":
        return TrainConfig.from_dict(d, where=where)


@dataclasses.dataclass(frozen=True)
class TrainConfig(MethodConfig):
    """DGTR's :class:`MethodConfig`: the same methods, without the recipe argument."""

    @staticmethod
    def default() -> "TrainConfig":
        return TrainConfig.from_dict({})

    @classmethod
    def from_dict(cls, d: dict, *, where: str = "config") -> "TrainConfig":
        return super().from_dict(DGTRSections(), d, where=where)

    @classmethod
    def from_toml(cls, path: str | Path) -> "TrainConfig":
        return cls.from_dict(read_toml(path), where=str(path))
