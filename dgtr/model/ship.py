"""Make a shippable DGTR checkpoint from a ``bench train dgtr`` run folder::

    bench ship dgtr runs/dgtr_mini --out dgtr/model/weights/dgtr_mini

Writes ``DEST/config.json`` + ``DEST/weights.pt`` (:mod:`baselines.checkpoint`'s format)
with the run's final weights stored as float16 (the repository keeps no file over
10 MB; fp32 weights of the default-width model are 14.5 MB; they load back into the
float32 model, so what ships is exactly what the committed tables scored), and copies
``config.toml``, ``losses.csv`` and ``split.json`` beside them. ``config.json``'s meta
records ``stored_dtype`` and the largest rounding error.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import torch

from baselines.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

__all__ = ["ship"]

COPIED = ("config.toml", "losses.csv", "split.json")


def ship(run: str | Path, dest: str | Path, *, dtype: torch.dtype = torch.float16, method: str = "dgtr") -> Path:
    """``run/model`` -> ``dest`` (see the module doc); returns ``dest``."""
    import json

    run, dest = Path(run), Path(dest)
    config, state = load_checkpoint(run / "model", method=method)
    meta = json.loads((run / "model" / "config.json").read_text()).get("meta", {})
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

