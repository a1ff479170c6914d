"""One trainer for every learned method: ``bench train <name>``.

A method's training is a :class:`Recipe`: its config classes, how to build the model,
its stages (:class:`Stage`: data, e.g. DGTR's DMT -> SMW -> SMPT, a baseline's single
``train``), and the loss terms of a batch in a stage. :class:`Trainer` owns the rest, the
same way for every method:

- **data**: the training dataset's items (object, scale) minus the validation objects
  (:func:`split_by_object`, the same ``val_objects`` for every method, so every choice is
  made on the same held-out objects); clouds are
  :class:`~dgtr.data.torch_dataset.GraspSetDataset`'s seeded farthest-point samples.
- **schedule**: Adam; the learning rate warms up linearly over ``warmup_steps``, then a
  cosine from ``lr`` to ``lr * min_lr_ratio`` over all stages' steps (:meth:`Trainer.lr_at`).
- **determinism and resume**: the items of step ``s`` are a per-epoch permutation fixed by
  the seed; the global RNG (dropout) and the step's generator (the recipe's draws) are
  seeded by ``(seed, s)``. A checkpoint (every ``checkpoint_every`` steps, at every
  validation, at each stage boundary and at the end) holds the model, the optimiser's tensors, the recipe's state
  (:meth:`Recipe.state_tensors`) and the step, in :mod:`dgtr.learning.checkpoint`'s format
  (tensors only, loaded with ``weights_only=True``), so a resumed run takes exactly the
  steps of an uninterrupted one.
- **logging**: ``losses.csv`` gets a row every :meth:`Recipe.log_every` steps and at each
  stage boundary with every loss term (the mean since the last row), the learning rate and
  the training seconds, wall (``seconds``) and this process's CPU time over all its threads
  (``cpu_seconds``, the unit of a training budget; validation excluded from both); the validation terms (``val_*``) at the first row ``eval_every``
  steps past the last validation and at every boundary. Also ``tensorboard/`` when the
  ``tensorboard`` package is installed. A non-finite loss stops the run (the last
  checkpoint is kept).
- **multi-process** (``torchrun --nproc_per_node=K -m bench train NAME ...``): every rank
  takes the same global batch and keeps its share (``items[rank::K]``); each rank's loss is
  scaled by its share of the global normaliser (:meth:`Recipe.losses` returns it: matched
  pairs, items), and the gradients are averaged over ranks, so the step is the
  single-process one (exactly, without BatchNorm and dropout, which see per-rank batches).
  NCCL on CUDA, gloo on the CPU. Rank 0 alone writes the run folder.

Outputs under ``out``: ``config.toml``, ``split.json``, ``losses.csv``,
``checkpoints/step-<s>/``, ``last`` (the newest checkpoint's name) and, at the end,
``model/`` (weights only, with the run's wall time and split in its meta): what ships.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path
from typing import Callable

import torch

from dgtr.errors import DataError, UsageError
from dgtr.learning.checkpoint import load_checkpoint, save_checkpoint
from dgtr.learning.config import MethodConfig
from dgtr.learning.recipe import Recipe, Stage

__all__ = ["Trainer", "Stage", "Recipe", "split_by_object", "evenly_spaced", "write_csv", "optimiser_tensors",
           "load_optimiser_tensors"]  # Stage and Recipe: re-exported from dgtr.learning.recipe


def evenly_spaced(codes: list[str], n: int) -> list[str]:
    """``n`` of the sorted ``codes``, evenly spaced (with codes grouped by kind, each kind
    keeps about its share)."""
    codes = sorted(codes)
    return [codes[i * len(codes) // n] for i in range(n)]


def split_by_object(codes: list[str], n_val: int) -> tuple[list[str], list[str]]:
    """``(train, val)`` codes: ``n_val`` objects evenly spaced over the sorted codes."""
    codes = sorted(codes)
    if n_val <= 0:
        return codes, []
    if n_val >= len(codes):
        raise UsageError(f"train.val_objects: {n_val} would leave no training object (the dataset has {len(codes)})")
    idx = {round(i * len(codes) / n_val) for i in range(n_val)}
    val = [c for i, c in enumerate(codes) if i in idx]
    return [c for c in codes if c not in set(val)], val


class Trainer:
    """One run of ``recipe`` with ``config`` in ``out`` (resumes when ``out`` holds it).

    Args:
        recipe: the method's :class:`Recipe`. config: its config. out: the run folder.
        progress: a tqdm bar. log: one-line messages.
    """

    def __init__(self, recipe: Recipe, config: MethodConfig, out: str | Path, *, progress: bool = True,
                 log: Callable[[str], None] = print) -> None:
        from dgtr.data.specs import open_dataset
        from dgtr.data.torch_dataset import GraspSetDataset
        from dgtr.hand.model import HandModel

        self.recipe, self.cfg, self.out = recipe, config, Path(out)
        t = config.train
        self.stages = tuple(s for s in recipe.stages(config) if s.steps > 0)
        self.total_steps = sum(s.steps for s in self.stages)
        if self.total_steps < 1 or t.batch_size < 1:
            raise UsageError("train: the stages' steps and train.batch_size must add up to at least 1")
        if t.threads:
            torch.set_num_threads(t.threads)
        self.rank, self.world = _init_distributed(t.device)
        self.progress = progress and self.rank == 0
        self.log = log if self.rank == 0 else (lambda _msg: None)
        self.device = torch.device(t.device)
        if self.device.type == "cuda" and self.world > 1:
            self.device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        if t.batch_size < self.world:
            raise UsageError(f"train.batch_size: {t.batch_size} is smaller than the {self.world} ranks")
        ds = open_dataset(t.dataset)
        train_codes, val_codes = split_by_object(ds.codes, t.val_objects)
        if t.max_objects and t.max_objects < len(train_codes):  # the same validation objects at every size
            train_codes = evenly_spaced(train_codes, t.max_objects)
        self.data = GraspSetDataset(ds, n_points=recipe.n_points(config), seed=t.seed)
        self.train_items = [i for i, it in enumerate(self.data.items) if it[0] in set(train_codes)]
        self.val_items = [i for i, it in enumerate(self.data.items) if it[0] in set(val_codes)]
        self.split = dict(train=train_codes, val=val_codes)
        torch.manual_seed(t.seed)
        self.model = recipe.build(config.model).to(self.device)
        if self.world > 1:  # every rank starts from rank 0's weights
            for p in self.model.state_dict().values():
                torch.distributed.broadcast(p, 0)
        self.hand = HandModel(n_surface_points=recipe.hand_points(config)).to(device=self.device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
        self.step = 0
        self.seconds = 0.0  # wall seconds of training so far, over resumes (validation excluded)
        self.cpu_seconds = 0.0  # this process's CPU seconds (all its threads) of training, likewise
        recipe.begin(self)

    # ------------------------------------------------------------------ schedule
    def stage_at(self, step: int) -> Stage:
        """The stage that optimiser step ``step`` (0-based) belongs to."""
        for s in self.stages:
            if step < s.steps:
                return s
            step -= s.steps
        return self.stages[-1]

    def lr_at(self, step: int) -> float:
        t = self.cfg.train
        if t.warmup_steps and step < t.warmup_steps:
            return t.lr * (step + 1) / t.warmup_steps
        x = min(1.0, step / max(1, self.total_steps))
        return t.lr * (t.min_lr_ratio + (1 - t.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * x)))

    def steps_per_epoch(self) -> int:
        n, bs = len(self.train_items), self.cfg.train.batch_size
        return max(1, n // bs if self.cfg.train.drop_last else math.ceil(n / bs))

    def batch_of(self, step: int) -> list[int]:
        """The training items of optimiser step ``step`` (fixed by the seed and the step)."""
        spe, bs = self.steps_per_epoch(), self.cfg.train.batch_size
        epoch, k = divmod(step, spe)
        g = torch.Generator().manual_seed(self.cfg.train.seed * 1_000_003 + epoch)
        perm = torch.randperm(len(self.train_items), generator=g).tolist()
        return [self.train_items[i] for i in perm[k * bs:(k + 1) * bs]]

    # ------------------------------------------------------------------ one step
    def train_step(self) -> dict[str, float]:
        s, t = self.step, self.cfg.train
        stage = self.stage_at(s)
        self.recipe.before_step(self, stage)
        items = self.batch_of(s)
        g = torch.Generator().manual_seed(t.seed * 5_000_011 + s)
        torch.manual_seed(t.seed * 9_000_011 + s)  # dropout: fixed per step
        self.model.train()
        for group in self.opt.param_groups:
            group["lr"] = self.lr_at(s)
        share = slice(self.rank, None, self.world) if self.world > 1 else slice(None)
        ghost = not items[share]  # a short last batch can leave a rank nothing: it takes part with weight 0
        if ghost:
            share = slice(0, 1)
        losses, n = self.recipe.losses(self, items, stage=stage, step=s, generator=g, share=share)
        loss = losses["loss"]
        if self.world > 1:  # this rank's share of the global mean (module doc)
            mine = torch.tensor([0.0 if ghost else float(n)], device=self.device)
            total = mine.clone()
            torch.distributed.all_reduce(total)
            # the recipe divided this rank's sum by max(mine, 1); the global mean divides by total
            loss = loss * (0.0 if ghost else max(float(mine), 1.0) / max(float(total), 1.0) * self.world)
        if not torch.isfinite(loss):
            raise DataError(f"step {s} ({stage.name}): the loss is {float(loss)}; stopping (last checkpoint kept)")
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.world > 1:
            _average_gradients(self.model, self.world)
        if t.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), t.grad_clip)
        self.opt.step()
        self.step += 1
        terms = {k: float(v.detach()) for k, v in losses.items() if torch.is_tensor(v) and v.ndim == 0}
        if self.world > 1:  # the logged terms are the global batch's means, as in one process
            keys = sorted(terms)
            weight = 0.0 if ghost else max(float(mine), 1.0)
            vec = torch.tensor([terms[k] * weight for k in keys], dtype=torch.float64, device=self.device)
            torch.distributed.all_reduce(vec)
            terms = dict(zip(keys, (vec / max(float(total), 1.0)).tolist()))
        return terms

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Mean loss terms over the validation items, in eval mode, with the weights of the
        last step's stage and fixed draws (comparable across steps)."""
        if not self.val_items:
            return {}
        t = self.cfg.train
        self.model.eval()
        stage = self.stage_at(max(0, self.step - 1))
        g = torch.Generator().manual_seed(t.seed * 3_000_017)
        torch.manual_seed(t.seed * 3_000_017)
        sums: dict[str, float] = {}
        n = 0
        for k in range(0, len(self.val_items), t.batch_size):
            items = self.val_items[k:k + t.batch_size]
            terms, _ = self.recipe.losses(self, items, stage=stage, step=None, generator=g, share=slice(None))
            for key, v in terms.items():
                if torch.is_tensor(v) and v.ndim == 0:
                    sums[key] = sums.get(key, 0.0) + float(v) * len(items)
            n += len(items)
        return {f"val_{k}": v / n for k, v in sums.items()}

    # ------------------------------------------------------------------ checkpoints
    def _meta(self) -> dict:
        return dict(step=self.step, stage=self.stage_at(max(0, self.step - 1)).name, seconds=round(self.seconds, 1),
                    cpu_seconds=round(self.cpu_seconds, 1), split=self.split, **self.recipe.meta(self))

    def save(self, *, final: bool = False) -> Path:
        name = f"step-{self.step:07d}"
        if self.rank != 0:
            _barrier()
            return self.out / "checkpoints" / name
        state = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        state.update(optimiser_tensors(self.opt))
        state.update(self.recipe.state_tensors(self))
        meta = self._meta()
        path = save_checkpoint(self.out / "checkpoints" / name, method=self.recipe.name, config=self.cfg.to_dict(),
                               state_dict=state, meta=meta)
        tmp = self.out / ".last.tmp"
        tmp.write_text(name + "\n")
        os.replace(tmp, self.out / "last")
        if final:
            save_checkpoint(self.out / "model", method=self.recipe.name, config=self.cfg.to_dict(),
                            state_dict=self.model.state_dict(),
                            meta=dict(meta, trained_steps=self.step, wall_seconds=round(self.seconds, 1),
                                      cpu_seconds=round(self.cpu_seconds, 1),
                                      dataset=self.cfg.train.dataset))
        _barrier()
        return path

    def load(self, path: str | Path) -> None:
        config, state = load_checkpoint(path, method=self.recipe.name)
        if _same_maths(self.recipe.config_from_dict(config)) != _same_maths(self.cfg):  # new fields: their defaults
            raise UsageError(f"{path}: a checkpoint of another configuration; use a new --out or the same config")
        meta = json.loads((Path(path) / "config.json").read_text())["meta"]
        self.model.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("model.")})
        load_optimiser_tensors(self.opt, state)
        self.recipe.load_state_tensors(self, state)
        self.step, self.seconds = int(meta["step"]), float(meta.get("seconds", 0.0))
        self.cpu_seconds = float(meta.get("cpu_seconds", 0.0))

    def resume_if_possible(self) -> bool:
        last = self.out / "last"
        if not last.is_file():
            return False
        path = self.out / "checkpoints" / last.read_text().strip()
        self.load(path)
        self.log(f"resumed from {path} (step {self.step} of {self.total_steps})")
        return True

    # ------------------------------------------------------------------ the run
    def _start(self) -> list[dict]:
        """Write (or check) the run folder's config and split, resume; the log so far."""
        cfg_path = self.out / "config.toml"
        if self.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
            if cfg_path.exists() and (_same_maths(self.recipe.config_from_toml(cfg_path))
                                      != _same_maths(self.cfg)):
                raise UsageError(f"{self.out}: holds a run with another configuration ({cfg_path}); "
                                 "use another --out")
            self.cfg.dump_toml(cfg_path)
            (self.out / "split.json").write_text(json.dumps(self.split, indent=1) + "\n")
        _barrier()
        self.resume_if_possible()
        csv_path = self.out / "losses.csv"
        rows = list(csv.DictReader(csv_path.open())) if csv_path.exists() else []
        return [r for r in rows if int(r["step"]) <= self.step]  # a kill after the last checkpoint

    def run(self) -> Path:
        """Train to the end of the last stage (resuming when ``out`` holds this run);
        returns ``out/model``."""
        t = self.cfg.train
        rows = self._start()
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.total_steps, initial=self.step, desc=f"bench train {self.recipe.name}", unit="step")
        acc, n_acc, last_eval = {}, 0, self.step
        board = _tensorboard(self.out / "tensorboard") if self.rank == 0 else None
        every, spe = self.recipe.log_every(self), self.steps_per_epoch()
        t0, c0 = time.time(), time.process_time()
        try:
            while self.step < self.total_steps:
                before = self.stage_at(self.step)
                terms = self.train_step()
                now, cpu = time.time(), time.process_time()
                self.seconds += now - t0
                self.cpu_seconds += cpu - c0
                t0, c0 = now, cpu
                for k, v in terms.items():
                    acc[k] = acc.get(k, 0.0) + v
                n_acc += 1
                if bar:
                    bar.update(1)
                    bar.set_postfix(stage=before.name, loss=f"{terms['loss']:.4f}")
                boundary = self.step == self.total_steps or self.stage_at(self.step) is not before
                validated = False
                if self.step % every == 0 or boundary:
                    row = dict(step=self.step, epoch=self.step / spe, stage=before.name, lr=self.lr_at(self.step - 1),
                               seconds=round(self.seconds, 1), cpu_seconds=round(self.cpu_seconds, 1),
                               **{k: v / n_acc for k, v in acc.items()})
                    if self.step - last_eval >= t.eval_every or boundary:  # at the first row past it
                        row.update(self.validate())
                        last_eval, validated = self.step, True
                    t0, c0 = time.time(), time.process_time()  # validation is not training time
                    rows.append(row)
                    acc, n_acc = {}, 0
                    if self.rank == 0:
                        write_csv(self.out / "losses.csv", rows)
                        if board is not None:
                            for k, v in row.items():
                                if isinstance(v, float) and k != "epoch":
                                    board.add_scalar(k, v, self.step)
                # every validated step keeps its weights too, so ``bench ship --step best``
                # chooses among all the validation losses, not only those that happen to
                # fall on a checkpoint_every multiple
                if self.step % t.checkpoint_every == 0 or boundary or validated:
                    self.save(final=self.step == self.total_steps)
        finally:
            if bar:
                bar.close()
            if board is not None:
                board.close()
        _barrier()
        if not (self.out / "model" / "weights.pt").is_file():
            self.save(final=True)
        return self.out / "model"


#: ``[train]`` keys a run may resume with changed: where and how fast it runs, not what it computes
RUNTIME_KEYS = ("threads", "checkpoint_every")


def _same_maths(config: MethodConfig) -> dict:
    """``config.to_dict()`` without :data:`RUNTIME_KEYS` (what must match to resume a run)."""
    d = config.to_dict()
    d["train"] = {k: v for k, v in d["train"].items() if k not in RUNTIME_KEYS}
    return d


def optimiser_tensors(opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """An optimiser's per-parameter state as flat ``optim.<i>.<name>`` tensors (a checkpoint
    of :mod:`dgtr.learning.checkpoint`'s format holds tensors only)."""
    return {f"optim.{i}.{k}": v if torch.is_tensor(v) else torch.tensor(v)
            for i, st in opt.state_dict()["state"].items() for k, v in st.items()}


def load_optimiser_tensors(opt: torch.optim.Optimizer, state: dict[str, torch.Tensor]) -> None:
    """Inverse of :func:`optimiser_tensors` (the ``optim.`` keys of ``state``; none: no-op)."""
    opt_state: dict[int, dict] = {}
    for k, v in state.items():
        if k.startswith("optim."):
            _, i, name = k.split(".", 2)
            opt_state.setdefault(int(i), {})[name] = v
    if opt_state:
        sd = opt.state_dict()
        sd["state"] = opt_state
        opt.load_state_dict(sd)


def write_csv(path: Path, rows: list[dict]) -> None:
    """``rows`` (dicts; columns in order of first appearance) to ``path``, atomically."""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _tensorboard(path: Path):
    """A TensorBoard ``SummaryWriter`` on ``path`` when the ``tensorboard`` package is
    installed (the same terms as ``losses.csv``), else ``None``."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(path))


def _init_distributed(device: str) -> tuple[int, int]:
    """``(rank, world_size)``: joins ``torchrun``'s process group when ``WORLD_SIZE`` > 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return dist.get_rank(), dist.get_world_size()


def _average_gradients(model: torch.nn.Module, world: int) -> None:
    """Every parameter's gradient averaged over the ranks (one flat all-reduce; a missing
    gradient counts as zero, so every rank reduces the same tensor)."""
    params = [p for p in model.parameters() if p.requires_grad]
    flat = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in params])
    torch.distributed.all_reduce(flat)
    flat /= world
    offset = 0
    for p in params:
        n = p.numel()
        p.grad = flat[offset:offset + n].view_as(p).clone()
        offset += n


def _barrier() -> None:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.barrier()
