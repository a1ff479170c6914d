"""A finished ``bench run`` folder, read for pictures: its grasps, outcomes, objects, protocol.

    run = RunFolderView.open("results/reference/ci")
    run.methods, run.codes                  # labels and object codes it holds
    grasps, rows = run.grasps("dgtr", "proc-mug-101")   # GraspBatch (N,), N grasps.csv rows

What it reads: ``manifest.json`` (``dataset_root``, ``split``, ``dataset``, ``protocol``),
``grasps.csv`` (one row per judged grasp) and ``predictions/<label>/<code>.npz`` (the
grasps, row ``i`` = ``grasp_index`` ``i``). The dataset is the manifest's
``dataset_root`` when that folder exists; a run made elsewhere (another checkout) whose
root is absent falls back to the dataset its ``dataset`` spec names when that is the
bundled ``mini`` (the objects are looked up by code, and every code must be there).
"""
from __future__ import annotations

import csv
import json
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from dgtr.errors import DataError, UsageError

__all__ = ["RunFolderView"]


class RunFolderView:
    """Read-only view of a run folder (see the module doc); errors are one line."""

    def __init__(self, root: Path, manifest: dict, rows: list[dict]) -> None:
        self.root = root
        self.manifest = manifest
        self._rows: dict[tuple[str, str], list[dict]] = {}
        for r in rows:
            self._rows.setdefault((r["method"], r["object"]), []).append(r)
        for v in self._rows.values():
            v.sort(key=lambda r: int(r["grasp_index"]))

    @classmethod
    def open(cls, run_dir: str | Path) -> "RunFolderView":
        root = Path(run_dir)
        if not root.is_dir():
            raise DataError(f"run folder {root}: no such folder (expected the OUT of a finished `bench run`)")
        for name in ("manifest.json", "grasps.csv"):
            if not (root / name).is_file():
                raise DataError(f"run folder {root}: no {name} (is it a finished `bench run` folder?)")
        try:
            manifest = json.loads((root / "manifest.json").read_text())
        except json.JSONDecodeError as e:
            raise DataError(f"{root / 'manifest.json'}: not valid JSON ({e})") from None
        with open(root / "grasps.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        return cls(root, manifest, rows)

    @property
    def methods(self) -> list[str]:
        """Method labels, in the manifest's order (those with rows)."""
        labels = [m["label"] for m in self.manifest.get("methods", [])]
        have = {m for m, _ in self._rows}
        return [m for m in labels if m in have] + sorted(have - set(labels))

    @property
    def codes(self) -> list[str]:
        """Object codes with rows, in the manifest's order."""
        order = list(self.manifest.get("objects", []))
        have = {c for _, c in self._rows}
        return [c for c in order if c in have] + sorted(have - set(order))

    def check(self, *, method: str | None = None, code: str | None = None) -> None:
        """Refuse an unknown method label or object code, naming those the run has."""
        if method is not None and method not in self.methods:
            raise UsageError(f"method {method!r}: not in run {self.root}; it has {', '.join(self.methods)}")
        if code is not None and code not in self.codes:
            raise UsageError(f"object {code!r}: not in run {self.root}; it has {', '.join(self.codes)}")

    def has(self, method: str, code: str) -> bool:
        """Whether ``grasps.csv`` has rows for (``method``, ``code``)."""
        return bool(self._rows.get((method, code)))

    def rows(self, method: str, code: str) -> list[dict]:
        """The ``grasps.csv`` rows of (``method``, ``code``), by ``grasp_index``."""
        self.check(method=method, code=code)
        if not self.has(method, code):
            raise UsageError(f"{method} on {code}: no grasps in run {self.root}")
        return self._rows[(method, code)]

    def grasps(self, method: str, code: str):
        """``(GraspBatch (N,) float64, rows)``: the scored grasps and their rows."""
        from dgtr.grasp import GraspBatch

        rows = self.rows(method, code)
        path = self.root / "predictions" / method / f"{code}.npz"
        if not path.is_file():
            raise DataError(f"{path}: missing (grasps.csv has {len(rows)} rows for {method} on {code})")
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: torch.as_tensor(np.asarray(z[k], np.float64)) for k in
                      ("translation", "rotation", "joints", "scale")}
        grasps = GraspBatch(arrays["translation"], arrays["rotation"], arrays["joints"], arrays["scale"])
        if len(grasps) != len(rows):
            raise DataError(f"{path}: {len(grasps)} grasps but grasps.csv has {len(rows)} rows for {method} on {code}")
        return grasps, rows

    @cached_property
    def dataset(self):
        """The run's dataset (see the module doc)."""
        from dgtr.data.dexgraspnet import DexGraspNetDataset
        from dgtr.data.specs import open_dataset

        root, split = self.manifest.get("dataset_root"), self.manifest.get("split")
        if root and Path(root).is_dir():
            return DexGraspNetDataset(root, split=split)
        spec = str(self.manifest.get("dataset", ""))
        if spec.startswith("mini"):
            ds = open_dataset(spec, split=split)
            missing = [c for c in self.codes if c not in ds.codes]
            if not missing:
                return ds
        raise DataError(f"run folder {self.root}: its dataset_root {root} is absent and dataset {spec!r} "
                        "is not the bundled mini benchmark with its objects")

    def load_object(self, code: str):
        self.check(code=code)
        return self.dataset.load_object(code)

    @cached_property
    def protocol(self):
        """The run's judge protocol (:class:`~sim_eval.physics.protocol.Protocol`)."""
        from sim_eval.physics.protocol import Protocol

        if "protocol" not in self.manifest:
            raise DataError(f"{self.root / 'manifest.json'}: no protocol")
        return Protocol.from_dict(self.manifest["protocol"])
