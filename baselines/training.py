"""One trainer for every learned baseline: ``bench train <method>``.

A method is a :class:`Recipe`: its model config and loss weights (dataclasses, the
``[model]`` and ``[loss]`` sections of its TOML config), how to build the model and the
loss terms of one batch. The trainer owns the rest, the same way for every method and
the same way as DGTR's (:mod:`dgtr.model.train`):

- **data**: the training dataset's items (object, scale) minus the validation objects,
  chosen by :func:`dgtr.model.train.split_by_object` with the same ``val_objects`` as DGTR,
  so every method makes its choices on the same held-out objects; clouds are
  :class:`~dgtr.data.torch_dataset.GraspSetDataset`'s (the same seeded farthest-point
  samples DGTR trains on). A batch is ``batch_size`` items with ``grasps_per_object`` of
  each item's ground-truth grasps.
- **determinism and resume**: the items of step ``s`` are a per-epoch permutation fixed by
  the seed; the grasps drawn from each item and every random number of the loss come from
  generators seeded by ``(seed, s)``. A checkpoint (every ``checkpoint_every`` steps and
  at the end) holds the model, the optimiser's tensors and the step, so a resumed run
  takes exactly the steps of an uninterrupted one.
- **outputs** under ``out``: ``config.toml``, ``split.json``, ``losses.csv`` (every loss
  term, train and validation, every ``eval_every`` steps, with the wall seconds),
  ``checkpoints/step-<s>/``, ``last``, and at the end ``model/`` (weights only, with the
  run's wall time and split in its meta): what ships.

Adam with a cosine learning-rate decay to zero over ``steps``.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
import tomllib
from pathlib import Path
from typing import Any, Callable

import torch

from baselines.checkpoint import load_checkpoint, save_checkpoint
from dgtr.model.train import load_optimiser_tensors, optimiser_tensors, write_csv
from dgtr.errors import DataError, UsageError

__all__ = ["BaselineTrainSettings", "MethodConfig", "Recipe", "BaselineTrainer", "sample_batch"]


@dataclasses.dataclass(frozen=True)
class BaselineTrainSettings:
    """``[train]`` of every baseline (see the module doc). ``dataset``, ``val_objects``,
    ``max_objects`` and ``seed`` mean what they mean for DGTR (:class:`TrainSettings`)."""

    dataset: str = "mini:train-full"
    val_objects: int = 10
    max_objects: int = 0
    seed: int = 0
    batch_size: int = 8
    grasps_per_object: int = 4
    lr: float = 1e-3
    weight_decay: float = 0.0
    steps: int = 1000
    grad_clip: float = 1.0
    hand_points: int = 256
    checkpoint_every: int = 100
    eval_every: int = 100
    device: str = "cpu"
    threads: int = 1


_SECTIONS = ("model", "train", "loss")


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    """A baseline's three config sections; TOML in, TOML out (unknown keys refused)."""

    model: Any
    train: BaselineTrainSettings
    loss: Any

    def to_dict(self) -> dict:
        return {"model": dataclasses.asdict(self.model), "train": dataclasses.asdict(self.train),
                "loss": dataclasses.asdict(self.loss)}

    @staticmethod
    def from_dict(recipe: "Recipe", d: dict, *, where: str = "config") -> "MethodConfig":
        from dgtr.model.config import build_section

        extra = set(d) - set(_SECTIONS)
        if extra:
            raise UsageError(f"{where}: unknown section(s) {sorted(extra)}; expected {', '.join(_SECTIONS)}")
        model = build_section(recipe.ModelConfig, d.get("model", {}), f"{where}: [model]")
        from baselines.common import ENCODERS

        if getattr(model, "encoder", "cpu") not in ENCODERS:
            raise UsageError(f"{where}: [model] encoder = {model.encoder!r}; expected one of {', '.join(ENCODERS)}")
        return MethodConfig(model=model,
                            train=build_section(BaselineTrainSettings, {**recipe.train_defaults, **d.get("train", {})},
                                         f"{where}: [train]"),
                            loss=build_section(recipe.LossConfig, d.get("loss", {}), f"{where}: [loss]"))

    @staticmethod
    def from_toml(recipe: "Recipe", path: str | Path) -> "MethodConfig":
        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise UsageError(f"{path}: not valid TOML ({e})") from None
        return MethodConfig.from_dict(recipe, doc, where=str(path))

    def override(self, recipe: "Recipe", items) -> "MethodConfig":
        """``["train.steps=10", "loss.kl=0.1"]`` -> a copy with those values."""
        from dgtr.model.config import apply_overrides

        return MethodConfig.from_dict(recipe, apply_overrides(self.to_dict(), items), where="--set")

    def dump_toml(self, path: str | Path) -> None:
        from dgtr.model.config import to_toml

        Path(path).write_text(to_toml(self.to_dict()))


class Recipe:
    """A trainable baseline (subclass; see the module doc).

    Class attributes: ``name`` (the checkpoint's method name), ``ModelConfig`` and
    ``LossConfig`` (frozen dataclasses of scalars; the model config has an ``encoder``
    field, a key of :data:`baselines.common.ENCODERS`), ``train_defaults`` (this
    method's defaults for ``[train]`` keys)."""

    name = "baseline"
    ModelConfig: type = object
    LossConfig: type = object
    train_defaults: dict = {}

    def default_config(self) -> MethodConfig:
        return MethodConfig.from_dict(self, {})

    def build(self, model_config) -> torch.nn.Module:
        raise NotImplementedError

    def losses(self, model: torch.nn.Module, batch: dict, config: MethodConfig, hand,
               generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Scalar loss terms of ``batch`` (:func:`sample_batch`), unweighted, plus ``loss``
        (the weighted sum that is minimised)."""
        raise NotImplementedError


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


class BaselineTrainer:
    """One run of ``recipe`` with ``config`` in ``out`` (resumes when ``out`` holds it)."""

    def __init__(self, recipe: Recipe, config: MethodConfig, out: str | Path, *, progress: bool = True,
                 log: Callable[[str], None] = print):
        from dgtr.data.specs import open_dataset
        from dgtr.data.torch_dataset import GraspSetDataset
        from dgtr.hand.model import HandModel
        from dgtr.model.train import evenly_spaced, split_by_object
        from baselines.common import ENCODERS

        self.recipe, self.cfg, self.out, self.progress, self.log = recipe, config, Path(out), progress, log
        t = config.train
        if t.threads:
            torch.set_num_threads(t.threads)
        if t.batch_size < 1 or t.grasps_per_object < 1 or t.steps < 1:
            raise UsageError("train.batch_size, train.grasps_per_object and train.steps must be at least 1")
        self.device = torch.device(t.device)
        ds = open_dataset(t.dataset)
        train_codes, val_codes = split_by_object(ds.codes, t.val_objects)
        if t.max_objects and t.max_objects < len(train_codes):
            train_codes = evenly_spaced(train_codes, t.max_objects)
        n_points = ENCODERS[config.model.encoder][0]
        self.data = GraspSetDataset(ds, n_points=n_points, seed=t.seed)
        self.train_items = [i for i, it in enumerate(self.data.items) if it[0] in set(train_codes)]
        self.val_items = [i for i, it in enumerate(self.data.items) if it[0] in set(val_codes)]
        self.split = dict(train=train_codes, val=val_codes)
        torch.manual_seed(t.seed)
        self.model = recipe.build(config.model).to(self.device)
        self.hand = HandModel(n_surface_points=t.hand_points).to(device=self.device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
        self.step = 0
        self.seconds = 0.0  # wall seconds of training so far, over resumes

    def lr_at(self, step: int) -> float:
        t = self.cfg.train
        return t.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, step / t.steps)))

    def batch_of(self, step: int) -> list[int]:
        bs = self.cfg.train.batch_size
        spe = max(1, math.ceil(len(self.train_items) / bs))
        epoch, k = divmod(step, spe)
        g = torch.Generator().manual_seed(self.cfg.train.seed * 1_000_003 + epoch)
        perm = torch.randperm(len(self.train_items), generator=g).tolist()
        return [self.train_items[i] for i in perm[k * bs:(k + 1) * bs]]

    def train_step(self) -> dict[str, float]:
        s, t = self.step, self.cfg.train
        g = torch.Generator().manual_seed(t.seed * 5_000_011 + s)
        torch.manual_seed(t.seed * 9_000_011 + s)
        batch = sample_batch(self.data, self.batch_of(s), t.grasps_per_object, g, self.device)
        self.model.train()
        for group in self.opt.param_groups:
            group["lr"] = self.lr_at(s)
        terms = self.recipe.losses(self.model, batch, self.cfg, self.hand, g)
        loss = terms["loss"]
        if not torch.isfinite(loss):
            raise DataError(f"step {s}: the loss is {float(loss)}; stopping (last checkpoint kept)")
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if t.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), t.grad_clip)
        self.opt.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in terms.items()}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Mean loss terms over the validation items (fixed draws: comparable across steps)."""
        if not self.val_items:
            return {}
        t = self.cfg.train
        self.model.eval()
        g = torch.Generator().manual_seed(t.seed * 3_000_017)
        torch.manual_seed(t.seed * 3_000_017)
        sums, n = {}, 0
        for k in range(0, len(self.val_items), t.batch_size):
            items = self.val_items[k:k + t.batch_size]
            batch = sample_batch(self.data, items, t.grasps_per_object, g, self.device)
            for key, v in self.recipe.losses(self.model, batch, self.cfg, self.hand, g).items():
                sums[key] = sums.get(key, 0.0) + float(v) * len(items)
            n += len(items)
        return {f"val_{k}": v / n for k, v in sums.items()}

    # ------------------------------------------------------------------ checkpoints
    def save(self, *, final: bool = False) -> Path:
        state = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        state.update(optimiser_tensors(self.opt))
        name = f"step-{self.step:07d}"
        meta = dict(step=self.step, seconds=round(self.seconds, 1), split=self.split)
        path = save_checkpoint(self.out / "checkpoints" / name, method=self.recipe.name, config=self.cfg.to_dict(),
                               state_dict=state, meta=meta)
        tmp = self.out / ".last.tmp"
        tmp.write_text(name + "\n")
        os.replace(tmp, self.out / "last")
        if final:
            save_checkpoint(self.out / "model", method=self.recipe.name, config=self.cfg.to_dict(),
                            state_dict=self.model.state_dict(),
                            meta=dict(meta, trained_steps=self.step, wall_seconds=round(self.seconds, 1),
                                      dataset=self.cfg.train.dataset))
        return path

    def load(self, path: Path) -> None:
        config, state = load_checkpoint(path, method=self.recipe.name)
        if MethodConfig.from_dict(self.recipe, config).to_dict() != self.cfg.to_dict():
            raise UsageError(f"{path}: a checkpoint of another configuration; use a new --out or the same config")
        meta = json.loads((path / "config.json").read_text())["meta"]
        self.model.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("model.")})
        load_optimiser_tensors(self.opt, state)
        self.step, self.seconds = int(meta["step"]), float(meta.get("seconds", 0.0))

    def run(self) -> Path:
        """Train to ``steps`` (resuming when ``out`` holds this run); returns ``out/model``."""
        t = self.cfg.train
        self.out.mkdir(parents=True, exist_ok=True)
        cfg_path = self.out / "config.toml"
        if cfg_path.exists() and MethodConfig.from_toml(self.recipe, cfg_path).to_dict() != self.cfg.to_dict():
            raise UsageError(f"{self.out}: holds a run with another configuration ({cfg_path}); use another --out")
        self.cfg.dump_toml(cfg_path)
        (self.out / "split.json").write_text(json.dumps(self.split, indent=1) + "\n")
        last = self.out / "last"
        if last.is_file():
            self.load(self.out / "checkpoints" / last.read_text().strip())
            self.log(f"resumed at step {self.step} of {t.steps}")
        csv_path = self.out / "losses.csv"
        rows = [r for r in csv.DictReader(csv_path.open())] if csv_path.exists() else []
        rows = [r for r in rows if int(r["step"]) <= self.step]
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=t.steps, initial=self.step, desc=f"bench train {self.recipe.name}", unit="step")
        acc, n_acc, t0 = {}, 0, time.time()
        try:
            while self.step < t.steps:
                terms = self.train_step()
                now = time.time()
                self.seconds += now - t0
                t0 = now
                for k, v in terms.items():
                    acc[k] = acc.get(k, 0.0) + v
                n_acc += 1
                if bar:
                    bar.update(1)
                    bar.set_postfix(loss=f"{terms['loss']:.4f}")
                if self.step % t.eval_every == 0 or self.step == t.steps:
                    row = dict(step=self.step, lr=self.lr_at(self.step - 1), seconds=round(self.seconds, 1),
                               **{k: v / n_acc for k, v in acc.items()}, **self.validate())
                    t0 = time.time()  # validation is not training time
                    rows.append(row)
                    acc, n_acc = {}, 0
                    write_csv(csv_path, rows)
                if self.step % t.checkpoint_every == 0 or self.step == t.steps:
                    self.save(final=self.step == t.steps)
        finally:
            if bar:
                bar.close()
        if not (self.out / "model" / "weights.pt").is_file():
            self.save(final=True)
        return self.out / "model"


def load_method_checkpoint(recipe: Recipe, path: str | Path, *, device="cpu"):
    """``(model in eval mode, MethodConfig)`` from a ``bench train`` checkpoint folder;
    a missing or mismatched one raises with the command that trains it."""
    from baselines.checkpoint import CheckpointError
    from baselines.method import MethodError

    path = Path(path)
    hint = f"train one with `bench train {recipe.name} --out RUN` and pass checkpoint=RUN/model"
    if not (path / "weights.pt").is_file():
        raise MethodError(f"{path}: no {recipe.name} checkpoint ({hint})")
    try:
        config, state = load_checkpoint(path, method=recipe.name, map_location=device)
    except CheckpointError as e:
        raise MethodError(f"{e} ({hint})") from None
    cfg = MethodConfig.from_dict(recipe, config, where=f"{path}/config.json")
    model = recipe.build(cfg.model)
    weights = {k[6:] if k.startswith("model.") else k: v.float() if v.is_floating_point() else v
               for k, v in state.items() if not k.startswith("optim.")}
    try:
        model.load_state_dict(weights)
    except RuntimeError as e:
        first = " ".join(str(e).strip().splitlines()[:2])[:300]
        raise MethodError(f"{path}: weights do not fit the configured {recipe.name} ({first}; {hint})") from None
    return model.to(device).eval(), cfg
