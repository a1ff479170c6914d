"""What a method's training is, for the one trainer (:mod:`dgtr.learning.trainer`): a
:class:`Recipe` -- its config sections, its model, its stages (:class:`Stage`: data) and
the loss terms of a batch in a stage."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import torch

from dgtr.errors import UsageError
from dgtr.learning.config import MethodConfig, read_toml

__all__ = ["Stage", "Recipe"]


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage of a run: ``steps`` optimiser steps under ``name``; ``options`` are the
    recipe's switches for it (e.g. DSMT's ``matching="static"``)."""

    name: str
    steps: int
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)


class Recipe:
    """How one method trains (subclass; see the module doc).

    Class attributes: ``ModelConfig``, ``TrainSettings`` (a
    :class:`~dgtr.learning.config.TrainerSettings` subclass) and ``LossConfig`` (frozen
    dataclasses: the ``[model]``, ``[train]``, ``[loss]`` sections), ``train_defaults``
    (this method's defaults for ``[train]`` keys). ``name`` is the checkpoint's method
    name: the name the method is registered under (given by the registry and the method
    adapter, :meth:`named`), or the class attribute ``checkpoint_name`` of a recipe that
    is no method of its own (ContactNet's). The hooks' ``trainer`` is the running
    :class:`~dgtr.learning.trainer.Trainer` (its ``cfg``, ``data``, ``model``, ``hand``,
    ``device``, ``train_items``, ...)."""

    ModelConfig: type = object
    TrainSettings: type = object
    LossConfig: type = object
    train_defaults: dict = {}

    checkpoint_name: str | None = None

    @property
    def name(self) -> str:
        name = self.__dict__.get("_name") or self.checkpoint_name
        if not name:
            raise UsageError(f"{type(self).__name__}: no name (look it up with dgtr.learning.registry.get_recipe)")
        return name

    def named(self, name: str) -> "Recipe":
        """Give this recipe its method's registered name (once); returns ``self``."""
        if not (self.__dict__.get("_name") or self.checkpoint_name):
            self.__dict__["_name"] = name
        return self

    # ------------------------------------------------------------------ config
    def default_config(self) -> MethodConfig:
        return self.config_from_dict({})

    def config_from_dict(self, d: dict, *, where: str = "config") -> MethodConfig:
        return MethodConfig.from_dict(self, d, where=where)

    def config_from_toml(self, path) -> MethodConfig:
        return self.config_from_dict(read_toml(path), where=str(path))

    def check_config(self, config: MethodConfig, where: str) -> None:
        """Raise :class:`UsageError` for a config this method cannot train (default: none)."""

    # ------------------------------------------------------------------ what the trainer asks
    def stages(self, config: MethodConfig) -> tuple[Stage, ...]:
        return (Stage("train", config.train.steps),)

    def n_points(self, config: MethodConfig) -> int:
        """Points per training cloud."""
        raise NotImplementedError

    def hand_points(self, config: MethodConfig) -> int:
        """Surface points of the trainer's :class:`~dgtr.hand.model.HandModel`."""
        raise NotImplementedError

    def build(self, model_config) -> torch.nn.Module:
        raise NotImplementedError

    def begin(self, trainer) -> None:
        """Per-run set-up once the trainer has its data, model and hand (default: none)."""

    def before_step(self, trainer, stage: Stage) -> None:
        """Called before each training step of ``stage`` (default: nothing)."""

    def losses(self, trainer, items: list[int], *, stage: Stage, step: int | None,
               generator: torch.Generator, share: slice) -> tuple[dict[str, torch.Tensor], float]:
        """``(terms, n)`` on the dataset items ``items``: scalar loss terms with ``loss``
        (the weighted sum minimised) and the number ``n`` that ``loss`` is a mean over on
        this rank's ``items[share]``. ``step`` is ``None`` for validation (no augmentation;
        the model in eval mode)."""
        raise NotImplementedError

    def log_every(self, trainer) -> int:
        """Steps between rows of ``losses.csv`` (default: ``eval_every``)."""
        return trainer.cfg.train.eval_every

    def state_tensors(self, trainer) -> dict[str, torch.Tensor]:
        """Recipe state a checkpoint must hold to resume exactly (default: none)."""
        return {}

    def load_state_tensors(self, trainer, state: dict[str, torch.Tensor]) -> None:
        """Inverse of :meth:`state_tensors`."""

    def meta(self, trainer) -> dict:
        """Extra JSON fields of each checkpoint's meta (default: none)."""
        return {}
