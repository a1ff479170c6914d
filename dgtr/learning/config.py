"""Run configs of every trainable method: TOML in, TOML out, unknown keys refused.

A method's config has three sections, each a frozen dataclass of scalars (lists where a
model config reads them itself): ``[model]`` (how to build the network), ``[train]`` (a
:class:`TrainerSettings` subclass: the data, the optimiser, the schedule) and ``[loss]``
(the loss weights). :class:`MethodConfig` holds them for a :class:`~dgtr.learning.trainer.Recipe`::

    cfg = recipe.config_from_toml("ddg.toml").override(["train.steps=10"])
    cfg.dump_toml(out / "config.toml")

``--set SECTION.KEY=VALUE`` (:func:`apply_overrides`) changes one value; an unknown
section or key raises :class:`~dgtr.errors.UsageError` naming the known ones.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Iterable

from dgtr.errors import UsageError

__all__ = ["TrainerSettings", "MethodConfig", "apply_overrides", "build_section", "to_toml", "read_toml"]

SECTIONS = ("model", "train", "loss")


@dataclasses.dataclass(frozen=True)
class TrainerSettings:
    """The ``[train]`` keys that :class:`~dgtr.learning.trainer.Trainer` reads for every
    method; a method's settings subclass it with its own keys and defaults.

    dataset: the training dataset spec. val_objects: how many of its objects are held out
    (by object, evenly spaced over the sorted codes) as the validation split every choice
    is made on. max_objects: train on only this many of the other objects, evenly spaced
    (0: all; the same validation objects at every size). The learning rate warms up
    linearly over ``warmup_steps``, then follows a cosine from ``lr`` to ``lr *
    min_lr_ratio`` over the run. ``grad_clip``: the gradients' largest norm (0: none).
    A checkpoint every ``checkpoint_every`` steps; the validation loss at the first log
    row ``eval_every`` steps past the last. ``threads``: torch's intra-op threads (0:
    torch's default). ``threads`` and ``checkpoint_every`` may change when a run resumes;
    every other key must not (:data:`dgtr.learning.trainer.RUNTIME_KEYS`). ``drop_last``:
    every batch has ``batch_size`` items (an epoch's last partial batch is dropped; its
    items come first in another epoch's permutation, or not), instead of a short last batch.
    """

    dataset: str = "mini:train"
    val_objects: int = 10
    max_objects: int = 0
    seed: int = 0
    batch_size: int = 32
    lr: float = 2e-4
    weight_decay: float = 0.0
    warmup_steps: int = 0
    min_lr_ratio: float = 0.0
    grad_clip: float = 0.0
    checkpoint_every: int = 100
    eval_every: int = 100
    device: str = "cpu"
    threads: int = 0
    drop_last: bool = False


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    """A method's three config sections (see the module doc); ``recipe`` (the one that
    read it; not compared) gives their classes (``ModelConfig``, ``TrainSettings``,
    ``LossConfig``) and defaults."""

    model: Any
    train: Any
    loss: Any
    recipe: Any = dataclasses.field(default=None, compare=False, repr=False)

    def to_dict(self) -> dict:
        model = self.model.to_dict() if hasattr(self.model, "to_dict") else dataclasses.asdict(self.model)
        return {"model": model, "train": dataclasses.asdict(self.train), "loss": dataclasses.asdict(self.loss)}

    @classmethod
    def from_dict(cls, recipe, d: dict, *, where: str = "config") -> "MethodConfig":
        extra = set(d) - set(SECTIONS)
        if extra:
            raise UsageError(f"{where}: unknown section(s) {sorted(extra)}; expected {', '.join(SECTIONS)}")
        model_cls = recipe.ModelConfig
        if hasattr(model_cls, "from_dict"):
            try:
                model = model_cls.from_dict(d.get("model", {}))
            except (TypeError, ValueError) as e:
                raise UsageError(f"{where}: [model]: {e}") from None
        else:
            model = build_section(model_cls, d.get("model", {}), f"{where}: [model]")
        cfg = cls(model=model,
                  train=build_section(recipe.TrainSettings, {**recipe.train_defaults, **d.get("train", {})},
                                      f"{where}: [train]"),
                  loss=build_section(recipe.LossConfig, d.get("loss", {}), f"{where}: [loss]"), recipe=recipe)
        recipe.check_config(cfg, where)
        return cfg

    def override(self, items: Iterable[str]) -> "MethodConfig":
        """``["train.steps=10", "loss.kl=0.1"]`` -> a copy with those values."""
        return self.recipe.config_from_dict(apply_overrides(self.to_dict(), items), where="--set")

    def dump_toml(self, path: str | Path) -> None:
        Path(path).write_text(to_toml(self.to_dict()))


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict; invalid TOML raises :class:`UsageError` naming the file."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{path}: not valid TOML ({e})") from None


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
