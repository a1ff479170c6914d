"""An experiment file, parsed and checked: :func:`load_experiment`.

The file (``bench/experiments/<name>.toml``)::

    description = "one line: what the table shows"      # required
    paper = "Table 3"                                   # where the paper reports it (optional)
    dataset = "mini:test"                               # the runs' dataset unless a run names its own
    columns = ["success_any", "eta_np", "pen_cm"]       # summary.csv columns of the table (required)
    note = "what to read in it"                         # the table's note (optional)

    [trainings.full]                                    # one `bench train` run, cached by its config hash
    method = "dgtr"                                     # a trainable method
    config = "dgtr/model/configs/mini_cpu.toml"         # relative: to the package root (optional)
    set = ["train.smw_steps=0"]                         # --set overrides (optional)

    [runs.test]                                         # one `bench run` (its own folder)
    dataset = "mini:train"                              # optional; default: the experiment's
    objects = "@dgtr/model/weights/dgtr_mini/split.json:val"   # bench run --objects (optional), or
    split_of = "full"                                   # ... a training's validation objects
    objects_not_in = "mini:train"                       # ... less those of this dataset (optional)
    bootstrap = 0, timing_objects = 10, grasps_per_object, max_objects, seeds = [0]
    protocol = "dexgraspnet", protocol_set = {hold_time = 0.2}
    folder = "results/reference/mini_test"              # the full form's run folder (optional)
    leaderboard = true                                  # also leaderboard_<run>.{csv,md} (optional)

    [runs.test.rows.dmt]                                # one row: a --methods entry
    method = "dgtr"                                     # a registered method
    checkpoint = "dgtr/model/weights/dgtr_mini"         # a checkpoint path, or
    training = "full"                                   # ... a training's final weights,
    stage = "dmt"                                       # ... or the end of one of its stages
    options = {tta = false}                             # --method-arg options
    tags = {train_objects = 50}                         # extra table cells
    note = "..."                                        # the row's note cell

    [[expect]]                                          # the paper's direction: better beats worse
    metric = "success_any"; better = "test/dmt_smw"; worse = "test/dmt"

    [quick]                                             # the --quick form (bench/experiment/quick.toml first)
    dataset, max_objects, grasps_per_object, timing_objects, bootstrap, protocol_set = {...}
    options = {dgtr = {tta_steps = 2}}                  # per method, on every row of it
    train_set = {dgtr = ["train.smpt_steps=4"]}         # per method, on every training of it
    trainings = {full = ["train.smpt_steps=4"]}         # per training, last

    A training's ``--set`` items in the quick form: quick.toml's ``train_set`` of its
    method, then its own ``set``, then the experiment's ``train_set`` and ``trainings``.

Every table and key is checked: an unknown key, a missing one, an unknown method, a
training or stage no row can reach raise :class:`~dgtr.errors.UsageError` naming the
file and the key. :meth:`Experiment.resolved` applies ``[quick]`` and ``--dataset``.
"""
from __future__ import annotations

import dataclasses
import difflib
import tomllib
from pathlib import Path

from bench.experiment import EXPERIMENTS_DIR, PROJECT_ROOT
from dgtr.errors import UsageError

__all__ = ["Experiment", "Training", "Row", "RunSpec", "Expectation", "Quick", "load_experiment", "training_config",
           "experiment_names", "project_path", "QUICK_DEFAULTS"]

#: the quick-form settings every experiment starts from (its own ``[quick]`` goes on top)
QUICK_DEFAULTS = Path(__file__).resolve().parent / "quick.toml"


@dataclasses.dataclass(frozen=True)
class Training:
    name: str
    method: str
    config: str | None = None
    set: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class Row:
    label: str
    method: str
    checkpoint: str | None = None
    training: str | None = None
    stage: str | None = None
    options: dict = dataclasses.field(default_factory=dict)
    tags: dict = dataclasses.field(default_factory=dict)
    note: str = ""


@dataclasses.dataclass(frozen=True)
class RunSpec:
    name: str
    rows: tuple[Row, ...]
    dataset: str | None = None
    objects: str | None = None
    split_of: str | None = None
    objects_not_in: str | None = None
    bootstrap: int = 0
    timing_objects: int = 10
    grasps_per_object: int | None = None
    max_objects: int | None = None
    seeds: tuple[int, ...] = (0,)
    protocol: str = "dexgraspnet"
    protocol_set: dict = dataclasses.field(default_factory=dict)
    folder: str | None = None
    leaderboard: bool = False


@dataclasses.dataclass(frozen=True)
class Expectation:
    """The paper finds row ``better`` better than row ``worse`` on ``metric`` (each row
    ``RUN/LABEL``; better: higher, or lower for Pen, hand depth and T_inf)."""

    metric: str
    better: str
    worse: str


@dataclasses.dataclass(frozen=True)
class Quick:
    dataset: str | None = None
    max_objects: int | None = None
    grasps_per_object: int | None = None
    timing_objects: int | None = None
    bootstrap: int | None = None
    protocol_set: dict = dataclasses.field(default_factory=dict)
    options: dict = dataclasses.field(default_factory=dict)
    train_set: dict = dataclasses.field(default_factory=dict)
    trainings: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    path: Path
    description: str
    columns: tuple[str, ...]
    runs: tuple[RunSpec, ...]
    trainings: dict = dataclasses.field(default_factory=dict)
    dataset: str = "mini:test"
    paper: str = ""
    note: str = ""
    expect: tuple[Expectation, ...] = ()
    quick: Quick | None = None

    def row_keys(self) -> list[str]:
        """``run/label`` of every row, in table order (each seed of a run repeats them)."""
        return [f"{r.name}/{row.label}" for r in self.runs for row in r.rows]

    def resolved(self, *, quick: bool = False, dataset: str | None = None) -> "Experiment":
        """The experiment as it runs: with ``quick``, ``[quick]`` applied over
        :data:`QUICK_DEFAULTS` (and no run writes to its full-form ``folder``); with
        ``dataset``, it replaces the experiment's dataset (runs naming their own keep it)."""
        exp = self
        if quick:
            base, top = _read_quick(QUICK_DEFAULTS), self.quick or Quick()
            q = _merge_quick(base, top)
            # the shared quick sizes first, the training's own choices next, the experiment's quick sets last
            trainings = {name: dataclasses.replace(t, set=(*base.train_set.get(t.method, ()), *t.set,
                                                           *top.train_set.get(t.method, ()),
                                                           *q.trainings.get(name, ())))
                         for name, t in self.trainings.items()}
            runs = tuple(dataclasses.replace(
                r, folder=None,
                max_objects=q.max_objects if q.max_objects is not None else r.max_objects,
                grasps_per_object=q.grasps_per_object if q.grasps_per_object is not None else r.grasps_per_object,
                timing_objects=q.timing_objects if q.timing_objects is not None else r.timing_objects,
                bootstrap=q.bootstrap if q.bootstrap is not None else r.bootstrap,
                protocol_set={**r.protocol_set, **q.protocol_set},
                rows=tuple(dataclasses.replace(row, options={**row.options, **q.options.get(row.method, {})})
                           for row in r.rows)) for r in self.runs)
            exp = dataclasses.replace(exp, trainings=trainings, runs=runs, quick=None,
                                      dataset=q.dataset or exp.dataset)
        if dataset:
            exp = dataclasses.replace(exp, dataset=dataset)
        return exp


def project_path(text: str) -> Path:
    """A path of an experiment file: absolute, or relative to the package root."""
    p = Path(text)
    return p if p.is_absolute() else PROJECT_ROOT / p


def experiment_names() -> list[str]:
    """The packaged experiments, sorted."""
    return sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.toml"))


def load_experiment(name_or_path: str | Path) -> Experiment:
    """A packaged experiment by name, or an experiment file by path; checked (module doc)."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = EXPERIMENTS_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            names = experiment_names()
            close = difflib.get_close_matches(str(name_or_path), names, n=2)
            hint = f" Did you mean {', '.join(close)}?" if close else ""
            raise UsageError(f"experiment {name_or_path!r}: no such experiment.{hint} "
                             f"Available: {', '.join(names)}")
    if not path.is_file():
        raise UsageError(f"experiment file {path}: not found")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{path}: not valid TOML ({e})") from None
    return _experiment(doc, path)


# ---------------------------------------------------------------------------- checking
def _keys(d, where: str, *, required: tuple = (), optional: tuple = ()) -> dict:
    if not isinstance(d, dict):
        raise UsageError(f"{where}: expected a table, got {type(d).__name__}")
    unknown = sorted(set(d) - set(required) - set(optional))
    if unknown:
        raise UsageError(f"{where}: unknown key(s) {unknown}; known: {', '.join(required + optional)}")
    missing = [k for k in required if k not in d]
    if missing:
        raise UsageError(f"{where}: missing {', '.join(missing)}")
    return d


def _typed(d: dict, key: str, kind, where: str, default=None):
    if key not in d:
        return default
    v = d[key]
    ok = isinstance(v, kind) and not (kind in (int, (int,)) and isinstance(v, bool))
    if kind is int and ok and v < 0:
        ok = False
    if not ok:
        name = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise UsageError(f"{where}: {key} = {v!r}: expected a{' non-negative' if kind is int else ''} {name}")
    return v


def _strings(d: dict, key: str, where: str) -> tuple[str, ...]:
    v = _typed(d, key, list, where, [])
    if not all(isinstance(x, str) for x in v):
        raise UsageError(f"{where}: {key}: expected a list of strings, got {v!r}")
    return tuple(v)


def training_config(t: Training):
    """``(recipe, config)`` of training ``t``: its config file (or the method's defaults)
    with its ``set`` overrides."""
    from dgtr.learning.registry import get_recipe

    recipe = get_recipe(t.method)
    cfg = recipe.config_from_toml(project_path(t.config)) if t.config else recipe.default_config()
    return recipe, cfg.override(list(t.set))


def _is_test_split(dataset: str) -> bool:
    """``"mini:test"`` (or any ``<dataset>:test``): the split nothing may be chosen on."""
    return dataset.strip().rsplit(":", 1)[-1] == "test"


def _no_test_selection(r: dict, rw: str) -> None:
    """A run that picks its objects from a split file or a training's validation objects
    is where something is chosen: it must name its own dataset (so ``--dataset`` cannot
    re-point it), and that dataset may not be a test split."""
    selects = r.get("split_of") is not None or str(r.get("objects", "")).startswith("@")
    if not selects:
        return
    dataset = r.get("dataset")
    if not isinstance(dataset, str):
        raise UsageError(f"{rw}: a run that takes its objects from a split (objects = '@...' or split_of) must "
                         "name its dataset (the one the split belongs to)")
    if _is_test_split(dataset):
        raise UsageError(f"{rw}: dataset {dataset!r}: a selection run may not be on a test split")


def _no_test_training(t: "Training", tw: str) -> None:
    """No training may see a test split."""
    _, cfg = training_config(t)
    dataset = getattr(cfg.train, "dataset", None)
    if isinstance(dataset, str) and _is_test_split(dataset):
        raise UsageError(f"{tw}: trains on {dataset!r}, a test split")


def _experiment(doc: dict, path: Path) -> Experiment:
    from bench.summary import SUMMARY_COLUMNS
    from dgtr.learning.method import MethodUsageError
    from dgtr.learning.registry import available_methods, get_recipe

    w = str(path)
    _keys(doc, w, required=("description", "columns", "runs"),
          optional=("paper", "dataset", "note", "trainings", "expect", "quick"))
    columns = _strings(doc, "columns", w)
    known_cols = set(SUMMARY_COLUMNS) | {f"{c}_{s}" for c in SUMMARY_COLUMNS for s in ("lo", "hi")}
    bad = [c for c in columns if c not in known_cols]
    if bad or not columns:
        raise UsageError(f"{w}: columns: {bad or 'none given'}; summary.csv has {', '.join(SUMMARY_COLUMNS)} "
                         "(and <metric>_lo/_hi with bootstrap)")
    trainings = {}
    for name, t in _typed(doc, "trainings", dict, w, {}).items():
        tw = f"{w}: [trainings.{name}]"
        _keys(t, tw, required=("method",), optional=("config", "set"))
        method = _typed(t, "method", str, tw)
        try:
            get_recipe(method)
        except MethodUsageError as e:  # names the trainable ones
            raise UsageError(f"{tw}: method: {e}") from None
        config = _typed(t, "config", str, tw)
        if config is not None and not project_path(config).is_file():
            raise UsageError(f"{tw}: config {config!r}: no such file (relative paths are read from {PROJECT_ROOT})")
        trainings[name] = Training(name, method, config, _strings(t, "set", tw))
        _no_test_training(trainings[name], tw)
    runs = []
    methods = set(available_methods())
    for rname, r in _typed(doc, "runs", dict, w, {}).items():
        rw = f"{w}: [runs.{rname}]"
        _keys(r, rw, required=("rows",), optional=("dataset", "objects", "split_of", "objects_not_in", "bootstrap",
                                                   "timing_objects", "grasps_per_object", "max_objects", "seeds",
                                                   "protocol", "protocol_set", "folder", "leaderboard"))
        split_of = _typed(r, "split_of", str, rw)
        if split_of is not None and split_of not in trainings:
            raise UsageError(f"{rw}: split_of {split_of!r}: no such training ({', '.join(trainings) or 'none'})")
        if split_of is not None and "objects" in r:
            raise UsageError(f"{rw}: give objects or split_of, not both")
        _no_test_selection(r, rw)
        rows = []
        for label, row in _typed(r, "rows", dict, rw, {}).items():
            ww = f"{w}: [runs.{rname}.rows.{label}]"
            _keys(row, ww, required=("method",), optional=("checkpoint", "training", "stage", "options", "tags",
                                                          "note"))
            method = _typed(row, "method", str, ww)
            if method not in methods:
                close = difflib.get_close_matches(method, sorted(methods), n=2)
                hint = f" Did you mean {', '.join(close)}?" if close else ""
                raise UsageError(f"{ww}: method {method!r}: not a registered method.{hint} "
                                 f"Registered: {', '.join(sorted(methods))}")
            training, stage = _typed(row, "training", str, ww), _typed(row, "stage", str, ww)
            checkpoint = _typed(row, "checkpoint", str, ww)
            if training is not None and training not in trainings:
                raise UsageError(f"{ww}: training {training!r}: no such training ({', '.join(trainings) or 'none'})")
            if training is not None and checkpoint is not None:
                raise UsageError(f"{ww}: give checkpoint or training, not both")
            if stage is not None:
                if training is None:
                    raise UsageError(f"{ww}: stage {stage!r} needs a training")
                names = [s.name for s in get_recipe(trainings[training].method).stages(
                    get_recipe(trainings[training].method).default_config())]
                if stage not in names:
                    raise UsageError(f"{ww}: stage {stage!r}: {trainings[training].method} has {', '.join(names)}")
            if checkpoint is not None and not project_path(checkpoint).exists():
                raise UsageError(f"{ww}: checkpoint {checkpoint!r}: not found (relative paths are read from "
                                 f"{PROJECT_ROOT})")
            rows.append(Row(label, method, checkpoint, training, stage, dict(_typed(row, "options", dict, ww, {})),
                            dict(_typed(row, "tags", dict, ww, {})), _typed(row, "note", str, ww, "")))
        if not rows:
            raise UsageError(f"{rw}: no rows")
        seeds = _typed(r, "seeds", list, rw, [0])
        if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
            raise UsageError(f"{rw}: seeds = {seeds!r}: expected a list of non-negative integers")
        gpo, mo = _typed(r, "grasps_per_object", int, rw), _typed(r, "max_objects", int, rw)
        runs.append(RunSpec(rname, tuple(rows), dataset=_typed(r, "dataset", str, rw),
                            objects=_typed(r, "objects", str, rw), split_of=split_of,
                            objects_not_in=_typed(r, "objects_not_in", str, rw),
                            bootstrap=_typed(r, "bootstrap", int, rw, 0),
                            timing_objects=_typed(r, "timing_objects", int, rw, 10),
                            grasps_per_object=gpo, max_objects=mo, seeds=tuple(seeds),
                            protocol=_typed(r, "protocol", str, rw, "dexgraspnet"),
                            protocol_set=dict(_typed(r, "protocol_set", dict, rw, {})),
                            folder=_typed(r, "folder", str, rw),
                            leaderboard=_typed(r, "leaderboard", bool, rw, False)))
    if not runs:
        raise UsageError(f"{w}: runs: none given")
    used = {row.training for r in runs for row in r.rows} | {r.split_of for r in runs}
    unused = sorted(set(trainings) - used)
    if unused:
        raise UsageError(f"{w}: [trainings.{unused[0]}]: no row or run uses it")
    exp = Experiment(name=path.stem, path=path, description=_typed(doc, "description", str, w),
                     columns=columns, runs=tuple(runs), trainings=trainings,
                     dataset=_typed(doc, "dataset", str, w, "mini:test"), paper=_typed(doc, "paper", str, w, ""),
                     note=_typed(doc, "note", str, w, ""),
                     quick=_quick(_typed(doc, "quick", dict, w, {}), f"{w}: [quick]"))
    q, qw = exp.quick, f"{w}: [quick]"
    for name in q.trainings:
        if name not in trainings:
            raise UsageError(f"{qw}: trainings.{name}: no such training ({', '.join(trainings) or 'none'})")
    for key, known in (("options", methods), ("train_set", {t.method for t in trainings.values()})):
        for m in getattr(q, key):
            if m not in known:
                raise UsageError(f"{qw}: {key}.{m}: no row or training of method {m!r} here")
    keys = exp.row_keys()
    expect = []
    for i, e in enumerate(_typed(doc, "expect", list, w, [])):
        ew = f"{w}: expect[{i}]"
        _keys(e, ew, required=("metric", "better", "worse"))
        x = Expectation(*(_typed(e, k, str, ew) for k in ("metric", "better", "worse")))
        for k in (x.better, x.worse):
            if k not in keys:
                raise UsageError(f"{ew}: {k!r} is not a row (RUN/LABEL): {', '.join(keys)}")
        if x.metric not in known_cols:
            raise UsageError(f"{ew}: metric {x.metric!r}: not a summary.csv column")
        expect.append(x)
    return dataclasses.replace(exp, expect=tuple(expect))


def _quick(d: dict, where: str) -> Quick:
    _keys(d, where, optional=("dataset", "max_objects", "grasps_per_object", "timing_objects", "bootstrap",
                              "protocol_set", "options", "train_set", "trainings"))
    for key in ("options", "train_set", "trainings"):
        for k, v in _typed(d, key, dict, where, {}).items():
            if key == "options" and not isinstance(v, dict):
                raise UsageError(f"{where}: options.{k}: expected a table of method options")
            if key != "options" and not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
                raise UsageError(f"{where}: {key}.{k}: expected a list of SECTION.KEY=VALUE strings")
    return Quick(dataset=_typed(d, "dataset", str, where), max_objects=_typed(d, "max_objects", int, where),
                 grasps_per_object=_typed(d, "grasps_per_object", int, where),
                 timing_objects=_typed(d, "timing_objects", int, where),
                 bootstrap=_typed(d, "bootstrap", int, where),
                 protocol_set=dict(_typed(d, "protocol_set", dict, where, {})),
                 options=dict(_typed(d, "options", dict, where, {})),
                 train_set=dict(_typed(d, "train_set", dict, where, {})),
                 trainings=dict(_typed(d, "trainings", dict, where, {})))


def _read_quick(path: Path) -> Quick:
    try:
        return _quick(tomllib.loads(path.read_text()), str(path))
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{path}: not valid TOML ({e})") from None


def _merge_quick(base: Quick, top: Quick) -> Quick:
    """``top`` over ``base``: scalars replace, tables merge per method, lists concatenate."""
    pick = lambda a, b: b if b is not None else a  # noqa: E731
    return Quick(dataset=pick(base.dataset, top.dataset), max_objects=pick(base.max_objects, top.max_objects),
                 grasps_per_object=pick(base.grasps_per_object, top.grasps_per_object),
                 timing_objects=pick(base.timing_objects, top.timing_objects),
                 bootstrap=pick(base.bootstrap, top.bootstrap),
                 protocol_set={**base.protocol_set, **top.protocol_set},
                 options={m: {**base.options.get(m, {}), **top.options.get(m, {})}
                          for m in {**base.options, **top.options}},
                 train_set={m: [*base.train_set.get(m, []), *top.train_set.get(m, [])]
                            for m in {**base.train_set, **top.train_set}},
                 trainings={n: [*base.trainings.get(n, []), *top.trainings.get(n, [])]
                            for n in {**base.trainings, **top.trainings}})
