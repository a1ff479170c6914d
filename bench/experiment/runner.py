"""Run an experiment: its trainings (cached), its benchmark runs, its table.

    exp = load_experiment("dsmt").resolved(quick=True)
    run_experiment(exp, out=Path("/tmp/dsmt"), cache=Path("runs/cache"))

**Trainings** go through the one trainer (:class:`~dgtr.learning.trainer.Trainer`, what
``bench train`` runs) into ``cache/<method>-<hash>/``, ``hash`` the sha256 of the
canonical config (:func:`config_hash`: the method and every ``[model]``, ``[train]``,
``[loss]`` value after the overrides). A folder whose ``model/weights.pt`` exists is
reused without starting the trainer; an unfinished one resumes (the trainer's own resume),
so a killed experiment continues where it stopped, and two experiments that need the
same training share it.

**Runs** are ``bench run``'s harness (:func:`bench.run.run_benchmark`), one per run and
seed, into ``out/runs/<run>[-seed<s>]/`` (or, in the full form, the run's ``folder``):
resumable and refused when the folder holds another run, like ``bench run``.

**The table** (:mod:`bench.experiment.table`) goes to ``out/table.csv`` and ``table.md``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Callable

from bench.experiment.spec import Experiment, RunSpec, Training, project_path, training_config
from dgtr.errors import UsageError
from dgtr.learning.trainer import Trainer

__all__ = ["config_hash", "TrainedRun", "train_all", "run_folders", "run_experiment"]


#: (section, key) -> value: config fields added after trainings were cached under keys
#: that did not have them, each with the value that reproduces the training before it.
#: A field at that value is left out of the hash, so adding an option whose default
#: changes nothing keeps every cached training (and the hashes the committed tables name).
HASH_NEUTRAL = {("model", "translation"): "absolute"}


def config_hash(method: str, config) -> str:
    """The first 16 hex digits of the sha256 of ``method`` and ``config.to_dict()`` as
    canonical JSON (sorted keys), less the :data:`HASH_NEUTRAL` fields at their neutral
    value: the training's cache key."""
    d = config.to_dict()
    for (section, key), neutral in HASH_NEUTRAL.items():
        if section in d and key in d[section] and d[section][key] == neutral:
            d[section] = {k: v for k, v in d[section].items() if k != key}
    doc = json.dumps(dict(method=method, config=d), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class TrainedRun:
    """A finished training: its ``folder`` (a ``bench train`` run folder) and config."""

    name: str
    method: str
    folder: Path
    config: object
    recipe: object
    reused: bool

    def checkpoint(self, stage: str | None) -> Path:
        """The final weights (``stage`` ``None`` or the last stage: ``model/``) or the
        checkpoint at the end of ``stage``."""
        stages = self.recipe.stages(self.config)
        names = [s.name for s in stages]
        if stage is None or stage == names[-1]:
            return self.folder / "model"
        if stage not in names:
            raise UsageError(f"training {self.name}: no stage {stage!r} ({', '.join(names)})")
        i = names.index(stage)
        if stages[i].steps == 0:
            raise UsageError(f"training {self.name}: stage {stage!r} has 0 steps: no checkpoint ends it")
        return self.folder / "checkpoints" / f"step-{sum(s.steps for s in stages[:i + 1]):07d}"

    def validation_objects(self) -> list[str]:
        return json.loads((self.folder / "split.json").read_text())["val"]


def train_all(exp: Experiment, *, cache: Path, progress: bool = False,
              log: Callable[[str], None] = print) -> dict[str, TrainedRun]:
    """Every training of ``exp``, trained or found in ``cache`` (module doc)."""
    out = {}
    for name, t in exp.trainings.items():
        recipe, cfg = training_config(t)
        folder = Path(cache) / f"{t.method}-{config_hash(t.method, cfg)}"
        reused = (folder / "model" / "weights.pt").is_file()
        if reused:
            log(f"training {name}: reusing {folder}")
        else:
            log(f"training {name}: {t.method} into {folder}" + (" (resuming)" if (folder / "last").exists() else ""))
            t0 = time.time()
            Trainer(recipe, cfg, folder, progress=progress, log=log).run()
            log(f"training {name}: done in {time.time() - t0:.0f} s")
        out[name] = TrainedRun(name, t.method, folder, cfg, recipe, reused)
    return out


def _objects(run: RunSpec, trained: dict[str, TrainedRun]) -> list[str] | None:
    from bench.arguments import parse_objects

    codes = None
    if run.split_of:
        codes = trained[run.split_of].validation_objects()
    elif run.objects:
        text = run.objects
        if text.startswith("@") and not Path(text[1:].partition(":")[0]).exists():
            path, colon, key = text[1:].partition(":")
            text = f"@{project_path(path)}{colon}{key}"
        codes = parse_objects(text)
    if run.objects_not_in:
        from dgtr.data.specs import open_dataset

        if codes is None:
            raise UsageError(f"run {run.name}: objects_not_in needs objects or split_of")
        seen = set(open_dataset(run.objects_not_in).codes)
        codes = [c for c in codes if c not in seen]
        if not codes:
            raise UsageError(f"run {run.name}: every object is in {run.objects_not_in}")
    return codes


def _methods(run: RunSpec, trained: dict[str, TrainedRun]):
    from dgtr.learning.registry import MethodSpec

    specs = []
    for row in run.rows:
        options = dict(row.options)
        if row.training:
            options["checkpoint"] = str(trained[row.training].checkpoint(row.stage))
        elif row.checkpoint:
            options["checkpoint"] = str(project_path(row.checkpoint))
        specs.append(MethodSpec(row.label, row.method, options))
    return specs


def check_rows(exp: Experiment) -> None:
    """Every row's method and options checked before anything trains (a typo in a row's
    option once surfaced only after hours of training): :func:`check_method_options`, a
    row trained here counting as given its checkpoint. Raises :class:`UsageError` naming
    the run and row."""
    from dgtr.learning.method import MethodError
    from dgtr.learning.registry import check_method_options

    for run in exp.runs:
        for row in run.rows:
            options = dict(row.options)
            if row.training or row.checkpoint:
                options["checkpoint"] = "(trained by the experiment)"
            try:
                check_method_options(row.method, options)
            except MethodError as e:
                raise UsageError(f"{exp.name}: run {run.name}, row {row.label}: {e}") from None


def run_folders(exp: Experiment, out: Path, *, use_folders: bool) -> dict[tuple[str, int], Path]:
    """``(run, seed) -> folder`` of every benchmark run of ``exp``."""
    folders = {}
    for run in exp.runs:
        for seed in run.seeds:
            name = run.name if len(run.seeds) == 1 else f"{run.name}-seed{seed}"
            folders[run.name, seed] = (Path(run.folder) if use_folders and run.folder and len(run.seeds) == 1
                                       else Path(out) / "runs" / name)
    return folders


def run_experiment(exp: Experiment, *, out: Path, cache: Path, workers: int | None = None, use_folders: bool = False,
                   progress: bool = False, log: Callable[[str], None] = print, quick: bool = False,
                   command: str | None = None, force: bool = False) -> Path:
    """Train, run and tabulate ``exp`` (resolved: :meth:`Experiment.resolved`); returns
    ``out/table.md``. ``use_folders``: runs with a full-form ``folder`` write there.
    ``command``: what the table says made it (default: this process's arguments).
    ``force``: a run folder holding another run (e.g. one made at another commit: a run's
    identity includes the code version) is started over, as ``bench run --force``."""
    from bench.experiment.table import check_expectations, table_rows, write_table
    from bench.run import run_benchmark
    from dgtr.provenance import git_commit

    t0 = time.time()
    commit = git_commit()  # the code that runs; a commit made while it runs is not it
    out = Path(out)
    check_rows(exp)
    trained = train_all(exp, cache=cache, progress=progress, log=log)
    folders = run_folders(exp, out, use_folders=use_folders)
    for run in exp.runs:
        objects = _objects(run, trained)
        methods = _methods(run, trained)
        dataset = run.dataset or exp.dataset
        for seed in run.seeds:
            folder = folders[run.name, seed]
            log(f"run {run.name} (seed {seed}): {len(methods)} rows on {dataset} into {folder}")
            run_benchmark(dataset=dataset, methods=methods, out=folder, protocol=run.protocol,
                          protocol_overrides=dict(run.protocol_set) or None,
                          grasps_per_object=run.grasps_per_object, max_objects=run.max_objects, objects=objects,
                          seed=seed, workers=workers, progress=progress, timing_objects=run.timing_objects,
                          bootstrap=run.bootstrap, log=log, force=force)
            if run.leaderboard:
                from bench.leaderboard import leaderboard, write_leaderboard

                board = leaderboard([folder], bootstrap=run.bootstrap, seed=seed)
                out.mkdir(parents=True, exist_ok=True)  # a full-form run's folder is elsewhere
                write_leaderboard(board, out / f"leaderboard_{run.name}.csv", out / f"leaderboard_{run.name}.md")
    rows = table_rows(exp, folders)
    meta = dict(command=command or " ".join(sys.argv), commit=commit, wall_s=round(time.time() - t0, 1),
                quick=quick, trainings={n: str(t.folder) for n, t in trained.items()})
    return write_table(exp, rows, check_expectations(exp, rows), out, meta)
