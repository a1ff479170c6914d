"""Every number of a DGTR training run, in one config, read from and dumped to TOML.

    cfg = TrainConfig.from_toml("configs/dgtr_mini.toml").override(["train.batch_size=8"])
    cfg.dump_toml(out / "config.toml")

Sections: ``[model]`` (:class:`~dgtr.model.dgtr.DGTRConfig`'s fields), ``[train]``
(:class:`TrainSettings`), ``[loss]`` (:class:`LossWeights`). An unknown key anywhere is
refused with the known ones; ``--set SECTION.KEY=VALUE`` overrides one value.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Iterable

from dgtr.errors import UsageError

__all__ = ["TrainSettings", "LossWeights", "TrainConfig", "to_toml", "build_section", "apply_overrides"]


@dataclasses.dataclass(frozen=True)
class TrainSettings:
    """The DSMT schedule and the optimiser (see :mod:`dgtr.model.train`).

    dataset: the training dataset spec; val_objects: how many of its objects are held
    out (by object, every ``n / val_objects``-th code in sorted order) as the validation
    split every choice is made on; max_objects: train on only this many of the other
    objects, evenly spaced over their sorted codes (0: all; a training-set-size curve
    on one dataset, with the same validation objects at every size). Stage lengths are
    optimiser steps: ``dmt_steps``
    (dynamic matching, no penetration), ``smw_steps`` (static-matching warm-up) and
    ``smpt_steps`` (static matching with penetration and distance losses).
    ``aux_loss``: every decoder layer's output gets the losses (DETR; the paper), else
    only the last. ``chamfer_points``: hand surface points of the chamfer loss (the
    paper: 1,024; the loss's cost grows with their square).
    """

    dataset: str = "mini:train"
    max_objects: int = 0
    val_objects: int = 10
    n_points: int = 4096
    seed: int = 0
    batch_size: int = 32
    lr: float = 2e-4
    weight_decay: float = 5e-6
    dmt_steps: int = 1500
    smw_steps: int = 500
    smpt_steps: int = 500
    warmup_steps: int = 0
    min_lr_ratio: float = 0.0
    so3_augment: bool = False
    aux_loss: bool = True
    chamfer_points: int = 1024
    grad_clip: float = 0.0
    checkpoint_every: int = 100
    eval_every: int = 100
    device: str = "cpu"
    threads: int = 0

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


_SECTIONS = ("model", "train", "loss")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    model: Any  # DGTRConfig (imported lazily: the config module stays light)
    train: TrainSettings = TrainSettings()
    loss: LossWeights = LossWeights()

    @staticmethod
    def default() -> "TrainConfig":
        from dgtr.model.dgtr import DGTRConfig

        return TrainConfig(model=DGTRConfig())

    def to_dict(self) -> dict:
        return {"model": self.model.to_dict(), "train": dataclasses.asdict(self.train),
                "loss": dataclasses.asdict(self.loss)}

    @staticmethod
    def from_dict(d: dict, *, where: str = "config") -> "TrainConfig":
        from dgtr.model.dgtr import DGTRConfig

        extra = set(d) - set(_SECTIONS)
        if extra:
            raise UsageError(f"{where}: unknown section(s) {sorted(extra)}; expected {', '.join(_SECTIONS)}")
        try:
            model = DGTRConfig.from_dict(d.get("model", {}))
        except (TypeError, ValueError) as e:
            raise UsageError(f"{where}: [model]: {e}") from None
        return TrainConfig(model=model, train=build_section(TrainSettings, d.get("train", {}), f"{where}: [train]"),
                           loss=build_section(LossWeights, d.get("loss", {}), f"{where}: [loss]"))

    @staticmethod
    def from_toml(path: str | Path) -> "TrainConfig":
        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise UsageError(f"{path}: not valid TOML ({e})") from None
        return TrainConfig.from_dict(doc, where=str(path))

    def override(self, items: Iterable[str]) -> "TrainConfig":
        """``["train.batch_size=8", "model.n_queries=8"]`` -> a copy with those values."""
        return TrainConfig.from_dict(apply_overrides(self.to_dict(), items), where="--set")

    def dump_toml(self, path: str | Path) -> None:
        Path(path).write_text(to_toml(self.to_dict()))


def apply_overrides(d: dict, items: Iterable[str]) -> dict:
    """``--set SECTION.KEY=VALUE`` items applied to a config dict of sections (in place;
    returned). Values are TOML values, or a bare word taken as a string; an unknown
    section or key raises :class:`UsageError` naming the known ones."""
    for item in items:
        key, eq, text = item.partition("=")
        section, dot, name = key.partition(".")
        if not eq or not dot or section not in d:
            raise UsageError(f"--set {item!r}: expected SECTION.KEY=VALUE with SECTION one of {', '.join(d)}")
        if name not in d[section]:
            raise UsageError(f"--set {item!r}: [{section}] has no {name!r}; it has {', '.join(d[section])}")
        try:
            d[section][name] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            d[section][name] = text  # a bare word: a string
    return d


def build_section(cls, values: dict, where: str):
    """A frozen dataclass ``cls`` of scalars from a TOML section ``values``: an unknown
    key, a wrong type or a negative number raises :class:`UsageError` (``where`` says
    which file and section)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    extra = set(values) - set(fields)
    if extra:
        raise UsageError(f"{where}: unknown key(s) {sorted(extra)}; known: {', '.join(fields)}")
    out = {}
    for k, v in values.items():
        default = getattr(cls(), k)
        if isinstance(default, bool):
            ok = isinstance(v, bool)
        elif isinstance(default, int):
            ok = isinstance(v, int) and not isinstance(v, bool) and v >= 0
        elif isinstance(default, float):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            v = float(v) if ok else v
        else:
            ok = isinstance(v, str) and bool(v)
        if not ok:
            raise UsageError(f"{where}: {k} = {v!r}: expected a {'non-negative ' if not isinstance(default, (bool, str)) else ''}"
                             f"{type(default).__name__}")
        out[k] = v
    return cls(**out)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(doc: dict) -> str:
    """A dict of sections (each a flat dict of scalars and lists) as TOML."""
    lines = []
    for section, values in doc.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        lines.append("")
    return "\n".join(lines)
