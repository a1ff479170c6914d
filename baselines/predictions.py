"""``file:PATH``: score grasps that any other code predicted, without porting it.

``bench run --methods gt,file:PATH`` reads the predictions once and hands each
observation the grasps stored for its (object, scale), at most ``n_grasps`` of them
(below). Four layouts, recognised by what ``PATH`` is:

1. **A folder of per-object NPZ files** ``PATH/<code>.npz`` (``.NPZ`` too) -- what
   ``bench run`` writes for every method under ``OUT/predictions/<label>/`` (so a run's
   grasps can be scored again, or by another judge). Each file holds ``scale (N,)``,
   ``translation (N, 3)`` metres, ``rotation (N, 3, 3)`` ``R_obj_palm`` (columns: the palm
   frame's axes in the object frame), ``joints (N, 22)`` radians in DexGraspNet's joint
   order (:data:`dgtr.hand.joints.JOINT_NAMES`); ``N = 0`` is allowed.
2. **One NPZ file** with the same four arrays plus ``code (N,)`` (strings; byte strings
   are read as UTF-8).
3. **A DexGraspNet-layout folder** ``PATH/dataset/<code>.npy`` (records with ``qpos``,
   28 keys, and ``scale``; ``meshdata/`` is not needed): what DexGraspNet's own tools
   and :func:`dgtr.data.dexgraspnet.write_grasps` write. A folder with both a
   ``dataset/`` folder and ``.npz`` files is refused (which are the predictions?), and so
   is an empty ``dataset/``.
4. **A CSV file** (UTF-8; a byte-order mark is allowed) with a header ``code,scale`` and
   DexGraspNet's 28 ``qpos`` names (``WRJTx, WRJTy, WRJTz, WRJRx, WRJRy, WRJRz`` --
   translation and XYZ Euler angles -- and ``robot0:FFJ3 ... robot0:THJ0``), one grasp
   per row.

docs/outside-predictions.md converts DexGraspNet's and UniDexGrasp's released files.

What can only be a mistake is refused with a one-line :class:`MethodError`: an input
that names no object at all (an empty or header-only CSV, one NPZ of ``N = 0``, an empty
``dataset/``), a folder of two layouts or with one object twice (``a.npz``, ``a.NPZ``),
a CSV that is not UTF-8 text, a ``code`` array that is not text, and joints in degrees:
no joint of the hand spans more than pi/2 either side of zero, so a value beyond 2 pi
(:data:`DEGREES_BEYOND`) cannot be radians. Most joint values far outside the limits
(more than :data:`FAR_OUTSIDE` rad, more than half of them) get a warning on stderr
instead (a wrong joint order or unit?): the judge poses them as given, or clamps them
under ``joint_limits = "mjcf"``, either way not the hand that was meant.

How many grasps: ``n_grasps`` (default :data:`DEFAULT_N_GRASPS` = 16, the learned
methods' default: the baselines' ``n_grasps``, DGTR's 16 queries) keeps the first
``n_grasps`` of each (object, scale) in file order, as ``--grasps-per-object`` does
after it; ``n_grasps=None`` keeps them all (``--method-arg LABEL.n_grasps=None``; a
``gt`` export, which has no cap, is scored again in full that way). The diversity
metrics (delta t, r, q) grow with the number of grasps, so a file with more than 16
per (object, scale) is never compared with the other methods silently: a line on
stderr says how many grasps the cap left out or, with ``None``, that the file's rows
hold more grasps than the other methods' defaults. ``describe()`` records both
(``n_grasps``, ``n_over_cap``).

Objects and scales: grasps are matched to observations by object code and scale
(rounded to 6 decimals). An object of the dataset with no predictions scores as zero
grasps (its row in ``objects.csv`` says ``n_grasps = 0``), never as absent. Predictions for objects the
dataset does not have are reported (a line on stderr, and ``unknown_objects`` in the
run's manifest), not silently dropped; so are predictions at a scale the dataset does
not evaluate. This method sees the dataset only for those checks (``needs_dataset``).
"""
from __future__ import annotations

import csv
import hashlib
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from dgtr.learning.method import GraspMethod, MethodError, Observation
from dgtr.grasp import ROTATION_KEYS, TRANSLATION_KEYS, GraspBatch, GraspValidationError, scale_key
from dgtr.hand.joints import JOINT_NAMES, joint_limits

__all__ = ["Predictions", "load_predictions", "save_prediction", "PREDICTION_ARRAYS", "DEFAULT_N_GRASPS",
           "DEGREES_BEYOND", "FAR_OUTSIDE"]

PREDICTION_ARRAYS = ("scale", "translation", "rotation", "joints")
#: grasps per (object, scale) kept by default: the learned methods' ``n_grasps`` (pinned by a test)
DEFAULT_N_GRASPS = 16
#: rad: a joint beyond this in magnitude is refused as degrees
DEGREES_BEYOND = 2 * math.pi
#: rad beyond a joint's limits that counts as far outside (a warning when most values are)
FAR_OUTSIDE = 0.5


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


def _is_npz(f: Path) -> bool:
    """A prediction file of layout 1: ``*.npz`` in any case, not a crash's ``*.tmp.npz`` leftover."""
    name = f.name.lower()
    return name.endswith(".npz") and not name.endswith(".tmp.npz") and f.is_file()


def _codes(arrays: dict, path: Path) -> list[str]:
    """Layout 2's ``code`` array as strings (byte strings decoded as UTF-8)."""
    codes = arrays["code"]
    if codes.dtype.kind == "U":
        return [str(c) for c in codes.reshape(-1)]
    if codes.dtype.kind != "S":
        raise MethodError(f"{path}: 'code' must hold the object codes as strings, got {codes.dtype} values")
    try:
        return [bytes(c).decode("utf-8") for c in codes.reshape(-1)]
    except UnicodeDecodeError as e:
        raise MethodError(f"{path}: 'code' holds bytes that are not UTF-8 ({e.reason} at byte {e.start})") from None


def _is_float(x) -> bool:
    try:
        float(x)
        return True
    except (TypeError, ValueError):
        return False


def _by_code(code_of: list[str], g: GraspBatch) -> dict[str, GraspBatch]:
    """``g`` split by ``code_of`` (one code per grasp), codes in order of first appearance."""
    codes = np.asarray(code_of)
    return {code: g[torch.as_tensor(np.flatnonzero(codes == code))] for code in dict.fromkeys(code_of)}


def _read_folder(path: Path) -> dict[str, GraspBatch]:
    """Layouts 1 and 3; a folder that holds both, or neither, is refused."""
    files = sorted(f for f in path.iterdir() if _is_npz(f))
    if (path / "dataset").is_dir():  # 3. DexGraspNet layout
        n_npy = sum(1 for f in (path / "dataset").glob("*.npy") if not f.name.endswith(".tmp.npy"))
        if files:
            raise MethodError(f"{path}: holds both a dataset/ folder ({n_npy} .npy files) and {len(files)} .npz "
                              "files; which are the predictions? Point file: at a folder of one layout (or remove "
                              "the dataset/ folder to score the .npz files)")
        if not n_npy:
            raise MethodError(f"{path / 'dataset'}: no <code>.npy files: no predictions to score")
        from dgtr.data.dexgraspnet import DexGraspNetDataset

        ds = DexGraspNetDataset(path)
        return {code: ds.grasps(code, dtype=torch.float64) for code in ds.codes}
    if not files:  # 1. per-object NPZ files
        raise MethodError(f"{path}: no <code>.npz files and no dataset/ folder (see `bench run --help`'s "
                          "file: layouts)")
    twice = sorted(stem for stem, n in Counter(f.stem for f in files).items() if n > 1)
    if twice:
        raise MethodError(f"{path}: object(s) {', '.join(twice[:5])} have two files (extensions differing in case)")
    return {f.stem: _batch(_read_npz(f), str(f)) for f in files}


def _read_one_npz(path: Path) -> dict[str, GraspBatch]:
    """Layout 2."""
    arrays = _read_npz(path)
    if "code" not in arrays:
        raise MethodError(f"{path}: one NPZ file needs a 'code' array (N,) naming each grasp's object "
                          "(or give a folder of <code>.npz files)")
    g = _batch(arrays, str(path))
    codes = _codes(arrays, path)
    if len(codes) != len(g):
        raise MethodError(f"{path}: 'code' has {len(codes)} entries for {len(g)} grasps")
    if not codes:
        raise MethodError(f"{path}: holds no grasps (N = 0) and so names no object: no predictions to score")
    return _by_code(codes, g)


def _read_csv(path: Path) -> dict[str, GraspBatch]:
    """Layout 4."""
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:  # -sig: a spreadsheet's byte-order mark
            rows = list(csv.DictReader(f))
    except UnicodeDecodeError as e:
        raise MethodError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start}); save the CSV as UTF-8") from None
    if not rows:
        raise MethodError(f"{path}: no grasp rows (an empty file or a header only): no predictions to score")
    need = ["code", "scale", *TRANSLATION_KEYS, *ROTATION_KEYS, *JOINT_NAMES]
    missing = [k for k in need if k not in rows[0]]
    if missing:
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
    return _by_code([r["code"] for r in rows], g)


def _check_radians(grasps: dict[str, GraspBatch], path: Path) -> None:
    """Refuse joints in degrees (module doc)."""
    for code, g in grasps.items():
        q = g.joints.detach().double().cpu()
        beyond = torch.isfinite(q) & (q.abs() > DEGREES_BEYOND)  # (N, 22)
        if beyond.any():
            b, j = (int(i) for i in beyond.nonzero()[0])
            raise MethodError(f"{path}: object {code}: {int(beyond.any(1).sum())} of {len(g)} grasps have a joint "
                              f"beyond 2 pi, e.g. grasp {b} {JOINT_NAMES[j]} = {float(q[b, j]):g}: joints must be "
                              "radians (degrees? numpy.deg2rad converts them)")


def load_predictions(path: str | Path) -> dict[str, GraspBatch]:
    """``{object code: GraspBatch}`` from ``path`` in any of the module doc's layouts;
    raises :class:`MethodError` for what the module doc refuses."""
    path = Path(path)
    if path.is_dir():  # 1. per-object NPZ files, or 3. the DexGraspNet layout
        out = _read_folder(path)
    elif not path.is_file():
        raise MethodError(f"{path}: no such predictions file or folder")
    elif path.suffix.lower() == ".npz":  # 2. one NPZ with a code column
        out = _read_one_npz(path)
    elif path.suffix.lower() == ".csv":  # 4. CSV with qpos columns
        out = _read_csv(path)
    else:
        raise MethodError(f"{path}: expected a folder, an .npz or a .csv file")
    _check_radians(out, path)
    return out


def _far_outside_note(grasps: dict[str, GraspBatch]) -> str | None:
    """The warning for joints mostly far outside their limits (module doc), or None."""
    q = torch.cat([g.joints.detach().double().cpu() for g in grasps.values()]) if grasps else torch.zeros(0, 22)
    q = q[torch.isfinite(q).all(1)]
    if not len(q):
        return None
    lo, hi = joint_limits(dtype=torch.float64)
    far = ((lo - q) > FAR_OUTSIDE) | ((q - hi) > FAR_OUTSIDE)  # (N, 22)
    if 2 * int(far.sum()) <= far.numel():
        return None
    return (f"{int(far.sum())} of {far.numel()} joint values are more than {FAR_OUTSIDE:g} rad outside the hand's "
            "limits (the judge poses them as given, or clamps them): check the joint order "
            "(dgtr.hand.joints.JOINT_NAMES) and that they are radians")


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    files = (sorted(p for p in path.rglob("*") if p.is_file() and not p.name.lower().endswith(".tmp.npz"))
             if path.is_dir() else [path])
    for f in files:
        h.update(str(f.relative_to(path) if path.is_dir() else f.name).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


class Predictions(GraspMethod):
    """Grasps read from ``path`` (see the module doc for the layouts); at most
    ``n_grasps`` (default 16; ``None``: all) per (object, scale), the first in file order."""

    needs_dataset = True
    uses_points = False  # its grasps are read from files: only code and scale are read

    def __init__(self, *, path: str, dataset, n_grasps: int | None = DEFAULT_N_GRASPS) -> None:
        if n_grasps is not None and (isinstance(n_grasps, bool) or not isinstance(n_grasps, int) or n_grasps < 1):
            raise MethodError(f"n_grasps: expected a positive integer or None (all), got {n_grasps!r}")
        self.path = Path(path)
        self.n_grasps = n_grasps
        self.grasps = load_predictions(self.path)
        self.sha256 = _digest(self.path)
        known = set(dataset.codes)
        self.unknown_objects = sorted(set(self.grasps) - known)
        if self.unknown_objects:
            n, some = sum(len(self.grasps[c]) for c in self.unknown_objects), self.unknown_objects[:5]
            self._say(f"{n} predicted grasps for {len(self.unknown_objects)} object(s) the dataset does not have, "
                      f"not scored: {', '.join(some)}{' ...' if len(self.unknown_objects) > 5 else ''}")
        note = _far_outside_note(self.grasps)
        if note:
            self._say(note)
        self._by_scale = {}
        for code, g in self.grasps.items():
            keys = np.array([scale_key(float(s)) for s in g.scale.tolist()])
            self._by_scale[code] = {k: np.flatnonzero(keys == k) for k in dict.fromkeys(keys.tolist())}
        self.n_over_cap = self._note_cap()
        self._asked: set[tuple[str, float]] = set()

    def _say(self, line: str) -> None:
        print(f"file:{self.path}: {line}", file=sys.stderr)

    def _note_cap(self) -> int:
        """Grasps beyond ``n_grasps`` (left out), with a line on stderr when the file's
        (object, scale) pairs hold more grasps than the other methods' default."""
        sizes = [len(idx) for by in self._by_scale.values() for idx in by.values()]
        most = max(sizes, default=0)
        if most <= (self.n_grasps or DEFAULT_N_GRASPS):
            return 0
        if self.n_grasps is None:
            self._say(f"up to {most} grasps per (object, scale), all scored (n_grasps=None); the other methods "
                      f"predict {DEFAULT_N_GRASPS} by default, and the diversity metrics grow with the number of "
                      "grasps: compare them only at equal counts")
            return 0
        over = sum(max(0, n - self.n_grasps) for n in sizes)
        pairs = sum(n > self.n_grasps for n in sizes)
        self._say(f"{pairs} (object, scale) pair(s) hold more than {self.n_grasps} grasps (up to {most}); the first "
                  f"{self.n_grasps} of each are scored, {over} left out, as the other methods predict "
                  f"{DEFAULT_N_GRASPS} (--method-arg LABEL.n_grasps=K to change, None for all)")
        return over

    def predict(self, observations: Sequence[Observation], *, seed: int) -> list[GraspBatch]:
        out = []
        for o in observations:
            key = scale_key(o.scale)
            self._asked.add((o.code, key))
            idx = self._by_scale.get(o.code, {}).get(key)
            if idx is None:
                out.append(GraspBatch.empty())
            else:
                out.append(self.grasps[o.code][torch.as_tensor(idx[:self.n_grasps])])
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
                 n_predicted=int(sum(len(g) for g in self.grasps.values())), n_grasps=self.n_grasps,
                 n_over_cap=self.n_over_cap)
        return d
