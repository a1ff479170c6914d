"""``file:PATH``: score grasps that any other code predicted, without porting it.

``bench run --methods gt,file:PATH`` reads the predictions once and hands each
observation the grasps stored for its (object, scale). Four layouts, recognised by
what ``PATH`` is:

1. **A folder of per-object NPZ files** ``PATH/<code>.npz`` -- what ``bench run`` writes
   for every method under ``OUT/predictions/<label>/`` (so a run's grasps can be scored
   again, or by another judge). Each file holds ``scale (N,)``, ``translation (N, 3)``
   metres, ``rotation (N, 3, 3)`` ``R_obj_palm`` (columns: the palm frame's axes in the
   object frame), ``joints (N, 22)`` radians in DexGraspNet's joint order
   (:data:`dgtr.hand.joints.JOINT_NAMES`); ``N = 0`` is allowed.
2. **One NPZ file** with the same four arrays plus ``code (N,)`` (strings).
3. **A DexGraspNet-layout folder** ``PATH/dataset/<code>.npy`` (records with ``qpos``,
   28 keys, and ``scale``; ``meshdata/`` is not needed): what DexGraspNet's own tools
   and :func:`dgtr.data.dexgraspnet.write_grasps` write.
4. **A CSV file** with a header ``code,scale`` and DexGraspNet's 28 ``qpos`` names
   (``WRJTx, WRJTy, WRJTz, WRJRx, WRJRy, WRJRz`` -- translation and XYZ Euler angles --
   and ``robot0:FFJ3 ... robot0:THJ0``), one grasp per row.

Objects and scales: grasps are matched to observations by object code and scale
(rounded to 6 decimals). An object of the dataset with no predictions scores as zero
grasps (its row says ``n_grasps = 0``), never as absent. Predictions for objects the
dataset does not have are reported (a line on stderr, and ``unknown_objects`` in the
run's manifest), not silently dropped; so are predictions at a scale the dataset does
not evaluate. This method sees the dataset only for those checks (``needs_dataset``).
"""
from __future__ import annotations

import csv
import hashlib
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from dgtr.learning.method import GraspMethod, MethodError, Observation
from dgtr.grasp import ROTATION_KEYS, TRANSLATION_KEYS, GraspBatch, GraspValidationError, scale_key
from dgtr.hand.joints import JOINT_NAMES

__all__ = ["Predictions", "load_predictions", "save_prediction", "PREDICTION_ARRAYS"]

PREDICTION_ARRAYS = ("scale", "translation", "rotation", "joints")


def save_prediction(path: str | Path, grasps: GraspBatch) -> Path:
    """Write one object's grasps as ``path`` (layout 1), atomically, in their dtype."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **{k: getattr(grasps, k).detach().cpu().numpy() for k in PREDICTION_ARRAYS})
    tmp.replace(path)
    return path


def _batch(arrays: dict, where: str) -> GraspBatch:
    missing = [k for k in PREDICTION_ARRAYS if k not in arrays]
    if missing:
        raise MethodError(f"{where}: missing array(s) {', '.join(missing)}; expected {', '.join(PREDICTION_ARRAYS)}")
    bad = [k for k in PREDICTION_ARRAYS if arrays[k].dtype.kind not in "fiu"]
    if bad:
        raise MethodError(f"{where}: array(s) {', '.join(bad)} are not numbers")
    dtype = torch.float32 if arrays["translation"].dtype == np.float32 else torch.float64
    try:
        return GraspBatch(*(torch.as_tensor(np.asarray(arrays[k]), dtype=dtype) for k in
                            ("translation", "rotation", "joints", "scale")))
    except GraspValidationError as e:
        raise MethodError(f"{where}: {e}") from None


def _read_npz(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise MethodError(f"{path}: not a readable NPZ file ({e})") from None


def _is_float(x) -> bool:
    try:
        float(x)
        return True
    except (TypeError, ValueError):
        return False


def _group(code_of: list[str], g: GraspBatch, out: dict) -> None:
    codes = np.asarray(code_of)
    for code in dict.fromkeys(code_of):
        out.setdefault(code, []).append(g[torch.as_tensor(np.flatnonzero(codes == code))])


def load_predictions(path: str | Path) -> dict[str, GraspBatch]:
    """``{object code: GraspBatch}`` from ``path`` in any of the module doc's layouts."""
    path = Path(path)
    groups: dict[str, list[GraspBatch]] = {}
    if path.is_dir() and (path / "dataset").is_dir():  # 3. DexGraspNet layout
        from dgtr.data.dexgraspnet import DexGraspNetDataset

        ds = DexGraspNetDataset(path)
        return {code: ds.grasps(code, dtype=torch.float64) for code in ds.codes}
    if path.is_dir():  # 1. per-object NPZ files
        files = sorted(f for f in path.glob("*.npz") if not f.name.endswith(".tmp.npz"))  # not a crash's leftover
        if not files:
            raise MethodError(f"{path}: no <code>.npz files and no dataset/ folder (see `bench run --help`'s "
                              "file: layouts)")
        return {f.stem: _batch(_read_npz(f), str(f)) for f in files}
    if not path.is_file():
        raise MethodError(f"{path}: no such predictions file or folder")
    if path.suffix.lower() == ".npz":  # 2. one NPZ with a code column
        arrays = _read_npz(path)
        if "code" not in arrays:
            raise MethodError(f"{path}: one NPZ file needs a 'code' array (N,) naming each grasp's object "
                              "(or give a folder of <code>.npz files)")
        g = _batch(arrays, str(path))
        codes = [str(c) for c in arrays["code"]]
        if len(codes) != len(g):
            raise MethodError(f"{path}: 'code' has {len(codes)} entries for {len(g)} grasps")
        _group(codes, g, groups)
    elif path.suffix.lower() == ".csv":  # 4. CSV with qpos columns
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        need = ["code", "scale", *TRANSLATION_KEYS, *ROTATION_KEYS, *JOINT_NAMES]
        have = set(rows[0]) if rows else set()
        missing = [k for k in need if k not in have]
        if rows and missing:
            raise MethodError(f"{path}: missing column(s) {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}"
                              "; expected code, scale and DexGraspNet's 28 qpos names")
        qpos, scales = [], []
        for i, r in enumerate(rows):
            try:
                qpos.append({k: float(r[k]) for k in need[2:]})
                scales.append(float(r["scale"]))
            except (TypeError, ValueError):
                bad = next(k for k in need[1:] if not _is_float(r[k]))
                raise MethodError(f"{path}: row {i + 2}: {bad} = {str(r[bad])[:40]!r} is not a number") from None
        try:
            g = GraspBatch.from_qpos(qpos, scales, dtype=torch.float64)
        except GraspValidationError as e:
            raise MethodError(f"{path}: {e}") from None
        _group([r["code"] for r in rows], g, groups)
    else:
        raise MethodError(f"{path}: expected a folder, an .npz or a .csv file")
    return {code: GraspBatch.cat(parts) for code, parts in groups.items()}


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    files = (sorted(p for p in path.rglob("*") if p.is_file() and not p.name.endswith(".tmp.npz"))
             if path.is_dir() else [path])
    for f in files:
        h.update(str(f.relative_to(path) if path.is_dir() else f.name).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


class Predictions(GraspMethod):
    """Grasps read from ``path`` (see the module doc for the layouts)."""

    needs_dataset = True
    uses_points = False  # its grasps are read from files: only code and scale are read

    def __init__(self, *, path: str, dataset) -> None:
        self.path = Path(path)
        self.grasps = load_predictions(self.path)
        self.sha256 = _digest(self.path)
        known = set(dataset.codes)
        self.unknown_objects = sorted(set(self.grasps) - known)
        if self.unknown_objects:
            n = sum(len(self.grasps[c]) for c in self.unknown_objects)
            print(f"file:{self.path}: {n} predicted grasps for {len(self.unknown_objects)} object(s) the dataset "
                  f"does not have, not scored: {', '.join(self.unknown_objects[:5])}"
                  f"{' ...' if len(self.unknown_objects) > 5 else ''}", file=sys.stderr)
        self._by_scale = {}
        for code, g in self.grasps.items():
            keys = np.array([scale_key(float(s)) for s in g.scale.tolist()])
            self._by_scale[code] = {k: np.flatnonzero(keys == k) for k in dict.fromkeys(keys.tolist())}
        self._asked: set[tuple[str, float]] = set()

    def predict(self, observations: Sequence[Observation], *, seed: int) -> list[GraspBatch]:
        out = []
        for o in observations:
            key = scale_key(o.scale)
            self._asked.add((o.code, key))
            idx = self._by_scale.get(o.code, {}).get(key)
            if idx is None:
                out.append(GraspBatch.empty())
            else:
                out.append(self.grasps[o.code][torch.as_tensor(idx)])
        return out

    def run_notes(self, codes: Sequence[str]) -> list[str]:
        in_run = set(codes)
        stray = [(c, k) for c, k in self.unmatched_scales() if c in in_run]
        if not stray:
            return []
        return [f"predictions at {len(stray)} (object, scale) pair(s) the dataset does not evaluate, not scored: "
                + ", ".join(f"{c} at {k:g}" for c, k in stray[:5]) + (" ..." if len(stray) > 5 else "")]

    def unmatched_scales(self) -> list[tuple[str, float]]:
        """(object, scale) pairs with predictions that no observation asked for, among the
        objects that were predicted (every observation of an object comes in one call)."""
        asked = {c for c, _ in self._asked}
        return sorted((c, k) for c, by in self._by_scale.items() if c in asked
                      for k in by if (c, k) not in self._asked)

    def describe(self) -> dict:
        d = super().describe()
        d.update(path=str(self.path), predictions_sha256=self.sha256, unknown_objects=self.unknown_objects,
                 n_predicted=int(sum(len(g) for g in self.grasps.values())))
        return d
