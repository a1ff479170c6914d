"""The checkpoint convention of every method: a folder holding

    CKPT/config.json     {"format": "dgtr-bench-checkpoint", "version": 1, "method": NAME,
                          "config": {...the method's build config...}, "meta": {...}}
    CKPT/weights.pt      a flat dict of tensors (a state dict), saved with torch.save

``weights.pt`` loads with ``torch.load(weights_only=True)``: tensors and plain
containers only, so loading a checkpoint never executes code from the file. The JSON
config says how to build the model the weights go into. :func:`checkpoint_digest` is
the sha256 of both files, recorded in each run's ``manifest.json``.

    save_checkpoint("runs/dgtr/ckpt", method="dgtr", config=cfg, state_dict=model.state_dict())
    config, state = load_checkpoint("runs/dgtr/ckpt", method="dgtr")
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
from pathlib import Path
from typing import Any, Mapping

import torch

from dgtr.errors import DataError

__all__ = ["save_checkpoint", "load_checkpoint", "checkpoint_digest", "CheckpointError", "FORMAT", "VERSION"]

FORMAT = "dgtr-bench-checkpoint"
VERSION = 1
CONFIG_FILE, WEIGHTS_FILE = "config.json", "weights.pt"


class CheckpointError(DataError):
    """A checkpoint folder that is missing, malformed, or for another method."""


def save_checkpoint(path: str | Path, *, method: str, config: Mapping[str, Any],
                    state_dict: Mapping[str, torch.Tensor], meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``path/config.json`` and ``path/weights.pt`` (each atomically). ``config``
    and ``meta`` must be JSON-serialisable; ``state_dict`` maps str -> tensor."""
    path = Path(path)
    bad = [k for k, v in state_dict.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"state_dict: expected str -> tensor, got {bad[:3]}")
    path.mkdir(parents=True, exist_ok=True)
    doc = dict(format=FORMAT, version=VERSION, method=method, config=dict(config), meta=dict(meta or {}))
    text = json.dumps(doc, indent=2, sort_keys=True)  # fails here, before any file is written
    tmp = path / (WEIGHTS_FILE + ".tmp")
    torch.save({k: v.detach().cpu().contiguous() for k, v in state_dict.items()}, tmp)
    os.replace(tmp, path / WEIGHTS_FILE)
    tmp = path / (CONFIG_FILE + ".tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path / CONFIG_FILE)
    return path


def load_checkpoint(path: str | Path, *, method: str | None = None,
                    map_location: str | torch.device = "cpu") -> tuple[dict, dict[str, torch.Tensor]]:
    """``(config, state_dict)`` of a checkpoint folder; ``method``: refuse one written
    for another method. The weights load with ``weights_only=True``."""
    path = Path(path)
    cfg_path, w_path = path / CONFIG_FILE, path / WEIGHTS_FILE
    if not cfg_path.is_file() or not w_path.is_file():
        raise CheckpointError(f"{path}: not a checkpoint (expected {CONFIG_FILE} and {WEIGHTS_FILE} in a folder)")
    try:
        doc = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{cfg_path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("config"), dict):
        raise CheckpointError(f"{cfg_path}: not a {FORMAT} config")
    if doc.get("version") != VERSION:
        raise CheckpointError(f"{cfg_path}: format version {doc.get('version')!r}; this code reads {VERSION}")
    if method is not None and doc.get("method") != method:
        raise CheckpointError(f"{path}: a checkpoint of method {doc.get('method')!r}, not {method!r}")
    try:
        state = torch.load(w_path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{w_path}: refused or unreadable weights ({first})") from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise CheckpointError(f"{w_path}: expected a flat dict of str -> tensor")
    return doc["config"], state


def checkpoint_digest(path: str | Path) -> str | None:
    """sha256 over ``config.json`` then ``weights.pt`` (``None`` if either is missing)."""
    path = Path(path)
    h = hashlib.sha256()
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        f = path / name
        if not f.is_file():
            return None
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()
