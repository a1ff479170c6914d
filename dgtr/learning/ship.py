"""Make a shippable checkpoint from a ``bench train`` run folder (any method)::

    bench ship dgtr runs/dgtr_mini --out dgtr/model/weights/dgtr_mini

Writes ``DEST/config.json`` + ``DEST/weights.pt`` (:mod:`dgtr.learning.checkpoint`'s format)
with the run's final weights stored as float16 (the repository keeps no file over
10 MB; fp32 weights of the default-width model are 14.5 MB; they load back into the
float32 model, so what ships is exactly what the committed tables scored), and copies
``config.toml``, ``losses.csv`` and ``split.json`` beside them. ``config.json``'s meta
records ``stored_dtype`` and the largest rounding error.

``step`` ships a saved training checkpoint (``run/checkpoints/step-<N>``) instead of the
final weights; ``step="best"`` picks the one with the lowest validation loss in the
run's ``losses.csv`` (:func:`best_step`; the earliest on a tie): the step count chosen on
the held-out validation objects, never on a test split.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import torch

from dgtr.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

__all__ = ["ship", "best_step"]

COPIED = ("config.toml", "losses.csv", "split.json")


def best_step(run: str | Path) -> int:
    """The step of ``run/losses.csv``'s lowest ``val_loss`` among the steps that have a
    saved checkpoint (``run/checkpoints/step-<N>``); the earliest on a tie."""
    import csv

    run = Path(run)
    path = run / "losses.csv"
    if not path.is_file():
        raise CheckpointError(f"{run}: no losses.csv, so no validation loss to choose a step by")
    rows = [r for r in csv.DictReader(path.open()) if r.get("val_loss") not in (None, "")]
    rows = [r for r in rows if (run / "checkpoints" / f"step-{int(r['step']):07d}" / "weights.pt").is_file()]
    if not rows:
        raise CheckpointError(f"{run}: no step with both a validation loss and a saved checkpoint")
    return int(min(rows, key=lambda r: (float(r["val_loss"]), int(r["step"])))["step"])


def ship(run: str | Path, dest: str | Path, *, dtype: torch.dtype = torch.float16, method: str = "dgtr",
         step: int | str | None = None) -> Path:
    """``run/model`` (or its checkpoint at ``step``) -> ``dest`` (see the module doc);
    returns ``dest``."""
    import json

    run, dest = Path(run), Path(dest)
    source = run / "model"
    chosen_by = "lowest val_loss" if step == "best" else "given"
    if step is not None:
        step = best_step(run) if step == "best" else int(step)
        source = run / "checkpoints" / f"step-{step:07d}"
        if not (source / "weights.pt").is_file():
            raise CheckpointError(f"{run}: no checkpoint at step {step} ({source})")
    config, state = load_checkpoint(source, method=method)
    meta = json.loads((source / "config.json").read_text()).get("meta", {})
    if step is not None:  # a training checkpoint: the model's tensors, without the optimiser's
        state = {k[6:]: v for k, v in state.items() if k.startswith("model.")}
        meta = dict(meta, trained_steps=step, selected_step=step, selected_by=chosen_by)
    stored, worst = {}, 0.0
    for k, v in state.items():
        if v.is_floating_point():
            low = v.to(dtype)
            if not torch.isfinite(low).all():
                raise CheckpointError(f"{run}: {k} does not fit {dtype} (values up to {float(v.abs().max()):.3g})")
            worst = max(worst, float((low.float() - v.float()).abs().max()) if v.numel() else 0.0)
            stored[k] = low
        else:
            stored[k] = v
    dest.mkdir(parents=True, exist_ok=True)
    save_checkpoint(dest, method=method, config=config, state_dict=stored,
                    meta=dict(meta, stored_dtype=str(dtype).removeprefix("torch."),
                              max_rounding_error=worst, run=str(run)))
    for name in COPIED:
        if (run / name).is_file():
            shutil.copyfile(run / name, dest / name)
    return dest

