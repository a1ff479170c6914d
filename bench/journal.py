"""A ``bench run`` output folder that survives being killed: atomic files, a commit
journal, resume, and a refusal to mix two different runs.

Layout of ``--out DIR`` (what a reader may rely on):

- ``manifest.json`` -- written (atomically) before any work: the run's *identity*
  (everything that decides the numbers: dataset, split, its digest, the objects,
  methods with their options and checkpoint digests, protocol, seed, grasps per
  object, batch size, code version; ``identity_keys`` lists them) plus provenance. ``finished`` is added last,
  when every table is in place: a run is complete exactly when it is there.
- ``journal.jsonl`` -- one line per finished (method, object): its grasp rows and its
  object row. Each line is flushed and fsync'ed before the next object starts, so a
  kill loses at most the object in flight. A last line cut short by a kill is
  detected (no newline or not JSON) and dropped on resume; a bad line anywhere else
  means the file was edited and is refused.
- ``grasps.csv``, ``objects.csv``, ``summary.md``, ``summary.csv`` -- written from the journal alone
  once all its units are in, each through a temporary file and ``os.replace``
  (``summary.csv`` last), in the run's fixed order, so a resumed run's tables equal an
  uninterrupted run's (``sim_seconds`` and ``t_inf_ms`` aside: they are wall times).

Reusing ``--out`` (:meth:`RunFolder.open`):

- empty or absent: a new run;
- same identity, not finished: resume (already-committed objects are skipped);
- same identity, finished: nothing to do (the tables stay as they are);
- anything else -- another identity, a malformed ``manifest.json`` or journal, a
  folder that is not a run -- is refused with one line saying what differs, unless
  ``force=True``, which deletes the run's files and starts over. A folder holding
  files that are not a run's is never deleted, even with ``force``.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterable

from dgtr.errors import DataError, UsageError

__all__ = ["RunFolder", "atomic_write_text", "RUN_FILES", "RUN_DIRS", "DERIVED"]

MANIFEST, JOURNAL = "manifest.json", "journal.jsonl"
RUN_FILES = (MANIFEST, JOURNAL, "grasps.csv", "grasps.parquet", "objects.csv", "summary.md", "summary.csv")
#: folders a run owns: each method's scored grasps, ``predictions/<label>/<code>.npz``
#: (:func:`baselines.predictions.save_prediction`), written before the object is committed
RUN_DIRS = ("predictions",)
#: what other commands derive from a finished run and write into its folder by default
#: (``bench render``'s ``pictures/``, ``bench report``'s ``report.html``): they describe
#: the run, so ``--force`` deletes them with it
DERIVED = ("pictures", "report.html")


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file in its folder, fsync, ``os.replace``."""
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _diff(a: Any, b: Any, where: str = "") -> list[str]:
    """Paths at which two JSON values differ (at most a few)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{where}.{k}" if where else str(k))
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _diff(x, y, f"{where}[{i}]")]
    return [] if a == b else [where or "(root)"]


class RunFolder:
    """One ``bench run`` output folder (see the module doc).

    Args:
        out: the folder. identity: JSON-serialisable dict of everything that decides
            the run's numbers.
    """

    def __init__(self, out: str | Path, identity: dict) -> None:
        self.out = Path(out)
        self.identity = json.loads(json.dumps(identity, default=str))  # as it reads back
        self.done: dict[tuple[str, str], dict] = {}
        self.finished = False
        self._journal = None

    # ------------------------------------------------------------------ opening
    def open(self, *, force: bool = False) -> "RunFolder":
        """Check the folder, load what a previous attempt committed (see the module doc)."""
        out = self.out
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out}: is a file, not a folder")
        out.mkdir(parents=True, exist_ok=True)
        if not os.access(out, os.W_OK | os.X_OK):
            raise DataError(f"--out {out}: folder is not writable")
        present = {p.name for p in out.iterdir()} - {f".{f}.tmp" for f in RUN_FILES}
        if not present:
            return self
        if MANIFEST not in present:
            raise UsageError(f"--out {out}: not empty and not a bench run (no {MANIFEST}); choose an empty or new folder")
        try:
            old = json.loads((out / MANIFEST).read_text())
            keys = old.get("identity_keys") if isinstance(old, dict) else None
            if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
                raise ValueError("no 'identity_keys' list")
            old_identity = {k: old.get(k) for k in keys}
        except (ValueError, UnicodeDecodeError) as e:
            if force:
                return self._clear(present)
            raise DataError(f"{out / MANIFEST}: malformed ({' '.join(str(e).split())}); "
                            "pass --force to discard this folder's run and start over") from None
        differ = _diff(old_identity, self.identity)
        if differ:
            if force:
                return self._clear(present)
            shown = ", ".join(differ[:6]) + (f" and {len(differ) - 6} more" if len(differ) > 6 else "")
            cmd = old.get("command")
            was = f" (it was: {' '.join(map(str, cmd))[:200]})" if isinstance(cmd, list) and cmd else ""
            raise UsageError(f"--out {out}: holds a run of another command{was}, which differs in {shown}; "
                             "rerun that command to resume it, choose another --out, or pass --force to start over")
        self.finished = bool(old.get("finished")) and (out / "summary.csv").is_file()
        if force:
            return self._clear(present)
        self.done = self._read_journal()
        if not self.finished:
            (out / "summary.csv").unlink(missing_ok=True)  # only a complete run has one
        return self

    def _clear(self, present: set[str]) -> "RunFolder":
        foreign = sorted(present - set(RUN_FILES) - set(RUN_DIRS) - set(DERIVED) - {".report.html.tmp"})
        if foreign:
            raise UsageError(f"--out {self.out}: --force would delete a run, but the folder also holds "
                             f"{', '.join(foreign[:3])}; choose another --out")
        for name in RUN_FILES:
            (self.out / name).unlink(missing_ok=True)
        for name in RUN_DIRS + DERIVED:
            path = self.out / name
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
        self.done, self.finished = {}, False
        return self

    def _read_journal(self) -> dict[tuple[str, str], dict]:
        path = self.out / JOURNAL
        if not path.is_file():
            return {}
        data = path.read_bytes()
        done: dict[tuple[str, str], dict] = {}
        good = 0  # byte offset after the last complete line
        lines = data.split(b"\n")
        for i, line in enumerate(lines):
            last = i == len(lines) - 1
            if last and not line:
                break
            try:
                unit = json.loads(line)
                key = (unit["method"], unit["object"])
                if not isinstance(unit["grasps"], list) or not isinstance(unit["object_row"], dict):
                    raise ValueError("bad fields")
            except (ValueError, KeyError, TypeError):
                if last:  # a line cut short by a kill: drop it
                    break
                raise DataError(f"{path}: line {i + 1} is not a journal entry; the folder was edited -- "
                                "pass --force to start over") from None
            if last:  # complete JSON but no newline: also a cut (the newline is written with it)
                break
            if key in done:
                raise DataError(f"{path}: line {i + 1} repeats {key[0]}/{key[1]}; pass --force to start over")
            done[key] = unit
            good += len(line) + 1
        if good != len(data):
            with path.open("r+b") as f:
                f.truncate(good)
        return done

    # ------------------------------------------------------------------ writing
    def write_manifest(self, manifest: dict) -> None:
        """``manifest.json`` (atomic): the identity's keys, ``identity_keys`` naming them,
        then ``manifest``'s (provenance; it may not redefine an identity key)."""
        clash = set(manifest) & set(self.identity)
        if clash:
            raise ValueError(f"manifest: {sorted(clash)} are identity keys")
        doc = dict(self.identity, identity_keys=sorted(self.identity), **manifest)
        atomic_write_text(self.out / MANIFEST, json.dumps(doc, indent=2, default=str) + "\n")

    def commit(self, method: str, code: str, grasp_rows: list[dict], object_row: dict) -> None:
        """Append one finished (method, object) to the journal, durably."""
        if (method, code) in self.done:
            raise RuntimeError(f"{method}/{code} committed twice")  # a harness bug, not data
        unit = dict(method=method, object=code, grasps=grasp_rows, object_row=object_row)
        if self._journal is None:
            self._journal = (self.out / JOURNAL).open("a", newline="")
        self._journal.write(json.dumps(unit, separators=(",", ":")) + "\n")
        self._journal.flush()
        os.fsync(self._journal.fileno())
        self.done[(method, code)] = unit

    def close(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None

    def write_tables(self, order: Iterable[tuple[str, str]], grasp_columns: list[str],
                     object_columns: list[str]) -> None:
        """``grasps.csv`` and ``objects.csv`` from the journal, units in ``order``."""
        import csv
        import io

        order = list(order)
        missing = [k for k in order if k not in self.done]
        if missing:
            raise RuntimeError(f"write_tables: {len(missing)} units not committed, e.g. {missing[0]}")
        for name, cols, rows in (
                ("grasps.csv", grasp_columns, (r for k in order for r in self.done[k]["grasps"])),
                ("objects.csv", object_columns, (self.done[k]["object_row"] for k in order))):
            buf = io.StringIO()
            w = csv.DictWriter(buf, cols, extrasaction="raise")
            w.writeheader()
            w.writerows(rows)
            atomic_write_text(self.out / name, buf.getvalue())
        write_parquet(self.out / "grasps.csv")


def write_parquet(csv_path: Path) -> Path | None:
    """``grasps.parquet`` beside ``grasps.csv`` (the same table, typed: ints, floats,
    strings) when pyarrow is installed (``pip install "dgtr-bench[parquet]"``); ``None``
    otherwise. The CSV stays the table every command reads."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return None
    import pandas as pd

    frame = pd.read_csv(csv_path, keep_default_na=False, na_values=["nan", ""], dtype={"reason": str})
    path = csv_path.with_suffix(".parquet")
    tmp = path.with_name(f".{path.name}.tmp")
    frame.to_parquet(tmp, index=False)
    os.replace(tmp, path)
    return path
