"""The run folders a report shows, read once (:func:`load_runs`).

Each run contributes its ``summary.csv`` rows, ``grasps.csv``, ``objects.csv`` and
``manifest.json``. Methods are keyed by ``"<run>/<method>"`` when several runs are
shown and two of them share a method label, else by the label alone
(:attr:`RunTables.keys`), so nothing from one run is mistaken for another's.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd

from dgtr.errors import DataError, UsageError
from sim_eval.physics.protocol import DIRECTION_NAMES

__all__ = ["RunTables", "load_runs", "direction_success", "outcome_counts", "OUTCOME_ORDER"]

#: the grasp outcomes of :func:`outcome_counts`, in the order the report stacks them
OUTCOME_ORDER = ("held 6/6", "held in some", "slipped", "lost_contact", "penetration", "unstable", "invalid_input",
                 "budget")
_TABLES = ("summary.csv", "grasps.csv", "objects.csv", "manifest.json")


@dataclasses.dataclass
class RunTables:
    """One finished ``bench run`` folder.

    Attributes:
        path: the folder. name: its display name (the folder's name, made unique).
        manifest: ``manifest.json``. summary: ``summary.csv`` (one row per method).
        grasps: ``grasps.csv`` (one row per grasp). objects: ``objects.csv``.
        keys: method label -> the key the report shows it under.
    """

    path: Path
    name: str
    manifest: dict
    summary: pd.DataFrame
    grasps: pd.DataFrame
    objects: pd.DataFrame
    keys: dict[str, str]

    @property
    def methods(self) -> list[str]:
        """The run's method labels, in its summary's order."""
        return list(self.summary["method"])


def _read_run(path: Path) -> tuple[dict, pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    from bench.summary import read_tables

    if not path.is_dir():
        raise UsageError(f"{path}: no such run folder (give folders that `bench run --out` wrote)")
    missing = [t for t in _TABLES if not (path / t).is_file()]
    if missing:
        raise DataError(f"{path}: not a finished bench run (missing {', '.join(missing)}); "
                        "rerun its bench run command to finish it")
    manifest = json.loads((path / "manifest.json").read_text())
    summary = pd.read_csv(path / "summary.csv", keep_default_na=False, na_values=["nan", ""])
    grasps, objects = read_tables(path)
    return manifest, summary, grasps, objects


def load_runs(paths) -> list[RunTables]:
    """``paths``: run folders -> one :class:`RunTables` each, in order. Raises
    :class:`~dgtr.errors.UsageError` for a missing folder or none at all, and
    :class:`~dgtr.errors.DataError` for an unfinished run."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise UsageError("give at least one run folder")
    read = [_read_run(p) for p in paths]
    names, seen = [], {}
    for p in paths:
        n = p.name or str(p)
        seen[n] = seen.get(n, 0) + 1
        names.append(n if seen[n] == 1 else f"{n}-{seen[n]}")
    labels = [list(s["method"]) for _, s, _, _ in read]
    clash = {m for i, a in enumerate(labels) for b in labels[i + 1:] for m in set(a) & set(b)}
    runs = []
    for p, n, (manifest, summary, grasps, objects), ls in zip(paths, names, read, labels):
        keys = {m: (f"{n}/{m}" if m in clash else m) for m in ls}
        runs.append(RunTables(p, n, manifest, summary, grasps, objects, keys))
    return runs


def direction_success(grasps: pd.DataFrame) -> np.ndarray:
    """``(6,)`` % of the grasps held in each of :data:`DIRECTION_NAMES` (NaN without grasps)."""
    if not len(grasps):
        return np.full(len(DIRECTION_NAMES), np.nan)
    return 100 * np.array([grasps[f"held_{d}"].to_numpy(np.float64).mean() for d in DIRECTION_NAMES])


def outcome_counts(grasps: pd.DataFrame) -> dict[str, int]:
    """Each of :data:`OUTCOME_ORDER` -> how many grasps had it: held in all six directions,
    held in some, else the judge's reason (``grasps.csv``'s ``reason``). A reason not in
    the list (or none: ``"unknown"``) is counted under its own name, after them."""
    held = grasps[[f"held_{d}" for d in DIRECTION_NAMES]].to_numpy(np.int64).sum(1) if len(grasps) else np.zeros(0)
    reason = grasps["reason"].fillna("").astype(str).to_numpy() if len(grasps) else np.zeros(0, str)
    counts = dict.fromkeys(OUTCOME_ORDER, 0)
    counts["held 6/6"] = int((held == len(DIRECTION_NAMES)).sum())
    counts["held in some"] = int(((held > 0) & (held < len(DIRECTION_NAMES))).sum())
    for r in reason[held == 0]:
        r = r or "unknown"  # a grasp held nowhere always has a reason; count one without apart
        counts[r] = counts.get(r, 0) + 1
    return counts
