"""``bench run``: evaluate methods on a dataset with the MuJoCo judge and the paper's metrics.

Writes, under ``--out DIR``:

- ``grasps.csv``, ``objects.csv``: the per-grasp and per-(method, object) tables
  (:mod:`bench.tables`); ``grasps.parquet`` too when pyarrow is installed;
- ``summary.csv``: one row per method, computed from those two tables alone
  (:mod:`bench.summary`, which defines every aggregate), and ``summary.md``: the same rows
  in the paper's Table 1 layout, rounded as the paper rounds; with ``bootstrap=N``, both
  also carry 95% bootstrap-over-objects intervals of the main metrics, seeded by ``seed``
  (:mod:`bench.bootstrap`; without it they are exactly what they were before);
- ``manifest.json``: the run's identity (dataset and its digest, every protocol
  parameter, each method's description: name, options, checkpoint digest, parameter
  count; seed, code version) and provenance (command, git commit with its dirty flag,
  package versions, hardware, wall time);
- ``journal.jsonl``: each finished (method, object), committed as it finishes;
- ``predictions/<label>/<code>.npz``: the grasps each method was scored on (after
  ``grasps_per_object``), written before the object is committed; score them again,
  anywhere, with ``--methods file:OUT/predictions/<label>`` (:mod:`baselines.predictions`).

The folder is crash-safe and resumable (:mod:`bench.journal`): the same command on the
same ``--out`` continues where a killed run stopped and ends with the same tables; a
different command is refused (``force=True`` starts over); the three tables appear
only when every object is done.

The loop: objects go in batches of ``batch_objects``; for each batch the harness
prepares one observation per (object, scale) (:func:`bench.evaluate.observations`; its
cloud only if some method reads points, :attr:`GraspMethod.uses_points`),
asks each method for all of the batch's grasps in one :meth:`GraspMethod.predict`
call, keeps at most ``grasps_per_object`` per observation, queues every object of the
batch in the pool at once (its workers run the hold test and Q1, objects in parallel),
and commits the objects in order as their results come back
(:func:`bench.evaluate.object_metrics`).

**Stability margin** (``margin=True``, ``bench run --margin``): the pool's workers also
search each grasp's margin (:mod:`sim_eval.physics.margin`: the largest load, in multiples
of the protocol's, each direction resists) into ``grasps.csv``'s ``margin_g`` columns and
``summary.csv``'s ``margin_g_median`` / ``margin_auc``; off by default because it
multiplies the judge's simulation time (``sim_eval/physics/README.md``: about 10x), and the
columns are then empty. A run with it has another identity than one without (a resume must
match), a run without it the identity it always had.

**Inference time** (``t_inf_ms``): for each of the first ``timing_objects`` objects, after
the batch's call, the method is called once more on that object's observations alone
(batch 1, the same seed, :meth:`GraspMethod.timed_predict`: inside ``uncached``, so no
memoised result is reused; the output is discarded; for a method on a Ray actor, timed
in the actor) and the wall time goes into the object's row;
``summary.csv`` reports the median over the timed objects. The extra call keeps the
scored grasps independent of the timing (a method's output may depend on its batch);
the simulation pool is idle while it runs (timings come before the batch is queued).

In code: :class:`RunPlan` holds the run's arguments, checked when it is made;
:func:`run_benchmark` opens the dataset, the methods and the run folder for it, scores the
batches (:func:`score_batches`) and finishes the run (tables, summary, manifest:
:func:`finish_run`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import sys
import time
from pathlib import Path

import numpy as np
import torch

from dgtr.learning.method import GraspMethod, MethodError
from baselines.predictions import save_prediction
from dgtr.learning.registry import MethodSpec, build_method
from bench.evaluate import OBSERVATION_POINTS, object_metrics, observations
from bench.summary import read_tables, run_title, summarise, summarise_run, write_summary, write_summary_md
from bench.journal import RunFolder
from bench.tables import GRASP_COLUMNS, OBJECT_COLUMNS, empty_object_row, grasp_rows, object_row
from dgtr.data.specs import open_dataset
from dgtr.grasp import MAX_SCALE, MIN_SCALE, GraspBatch, valid_scale_mask
from dgtr.errors import UsageError
from dgtr.provenance import code_version, git_commit, hardware, package_versions

__all__ = ["run_benchmark", "RunPlan", "OpenRun", "score_batches", "finish_run", "dataset_digest"]


def _check_output(label: str, obs, out) -> list[GraspBatch]:
    if not isinstance(out, (list, tuple)) or len(out) != len(obs):
        raise MethodError(f"method {label!r}: predict returned {type(out).__name__} of "
                          f"{len(out) if hasattr(out, '__len__') else '?'} items for {len(obs)} observations; "
                          "expected a list with one GraspBatch per observation")
    for o, g in zip(obs, out):
        if not isinstance(g, GraspBatch):
            raise MethodError(f"method {label!r}: predict returned a {type(g).__name__} for {o.code}; "
                              "expected a GraspBatch")
        s = g.scale.detach().double().cpu()
        if (torch.isfinite(s) & ((s - o.scale).abs() > 1e-6)).any():  # a non-finite one fails as invalid_input
            raise MethodError(f"method {label!r}: grasps for {o.code} at scale {o.scale:g} carry scales "
                              f"{sorted(set(np.round(s.numpy(), 6).tolist()))[:3]}; "
                              "each grasp must carry its observation's scale")
    return list(out)


def dataset_digest(ds, codes: list[str]) -> str:
    """sha256 over the grasp file and mesh of each of ``codes`` (what a resumed run must
    find unchanged)."""
    h = hashlib.sha256()
    for code in codes:
        for path in (ds.grasp_path(code), ds.mesh_path(code)):
            h.update(f"{code}/{path.name}\0".encode())
            if path.is_file():
                with path.open("rb") as f:
                    for block in iter(lambda: f.read(1 << 20), b""):
                        h.update(block)
            else:
                h.update(b"<missing>")
    return h.hexdigest()


def _build_methods(methods: list[MethodSpec], ds, stack: contextlib.ExitStack, *, inference: str, gpus: float,
                   address: str | None, workers: int | None, log) -> list[GraspMethod]:
    """Every method, built here or (``inference="ray"``, learned methods) in a Ray actor;
    Ray, if this starts it, is shut down when ``stack`` closes (after the pool's use)."""
    if inference != "ray":
        return [build_method(m.spec, m.options, dataset=ds) for m in methods]
    from bench.remote import RemoteMethod, runs_remotely

    try:
        import ray
    except ImportError:
        raise UsageError('--inference ray: Ray is not installed (pip install "dgtr-bench[ray]")') from None
    from sim_eval.physics.pool import init_ray

    built = []
    for m in methods:
        if not runs_remotely(m.spec):
            log(f"{m.label}: nothing to infer (it reads grasps); it stays in the driver")
            built.append(build_method(m.spec, m.options, dataset=ds))
            continue
        if init_ray(ray, address=address, workers=workers):  # False when already initialised
            stack.callback(ray.shutdown)
        have = ray.cluster_resources().get("GPU", 0.0)
        if gpus > have:
            raise UsageError(f"--inference-gpus {gpus:g}: the Ray cluster has {have:g} GPU(s); an actor that asks "
                             "for more would wait forever (--inference-gpus 0 runs it on a CPU)")
        method = RemoteMethod(ray, m.spec, m.options, gpus=gpus)
        stack.callback(method.close)
        built.append(method)
    return built


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """The arguments of one benchmark run, checked when the plan is made: a bad value
    raises :class:`~dgtr.errors.UsageError` naming it, before any dataset, method or
    folder is opened.

    ``methods``: :class:`MethodSpec` s (``dgtr.learning.registry.parse_method_specs``).
    ``grasps_per_object``: keep the first K grasps of each (object, scale).
    ``objects``: only these object codes (e.g. a training run's validation split); every
    code must be in the dataset. ``max_objects`` then keeps the first N of them.
    ``force``: discard a different (or malformed) run found in ``out`` and start over.
    ``timing_objects``: how many objects (the first ones) get a batch-1 inference timing
    (``t_inf_ms``; 0: none).
    ``margin``: also the stability margin of every grasp (module doc); part of the run's
    identity when on.
    ``bootstrap``: replicates of the bootstrap-over-objects intervals added to the summary
    (:mod:`bench.bootstrap`, seeded by ``seed``; 0: none). Not part of the run's identity:
    a finished run given one gets its intervals from its tables, without simulating again.
    ``executor``: ``"local"`` (a process pool of ``workers``) or ``"ray"`` (Ray tasks, on
    the cluster at ``address`` or a local instance of ``workers`` CPUs); the same tables
    and the same resume either way.
    ``inference``: ``"driver"`` (every method runs in this process, the default) or
    ``"ray"`` (with ``executor="ray"``: each learned method in a Ray actor asking for
    ``inference_gpus`` GPUs; :mod:`bench.remote`). The run's identity does not depend on
    it (where the actor's node installs the package, and so the shipped checkpoints, at
    the driver's paths), so a run may be resumed with the other.
    """

    dataset: str
    methods: list[MethodSpec]
    out: str | Path
    protocol: str = "dexgraspnet"
    protocol_overrides: dict | None = None
    grasps_per_object: int | None = None
    max_objects: int | None = None
    objects: list[str] | None = None
    seed: int = 0
    workers: int | None = None
    batch_objects: int = 8
    force: bool = False
    progress: bool = True
    timing_objects: int = 10
    executor: str = "local"
    address: str | None = None
    inference: str = "driver"
    inference_gpus: float = 1.0
    bootstrap: int = 0
    margin: bool = False

    def __post_init__(self):
        if not str(self.out).strip():  # Path("") is the current folder
            raise UsageError(f"out: expected a folder, got {str(self.out)!r}")
        for name in ("grasps_per_object", "max_objects", "workers", "batch_objects"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise UsageError(f"{name}: expected a positive integer, got {v!r}")
        if self.executor not in ("local", "ray"):
            raise UsageError(f"executor: expected local or ray, got {self.executor!r}")
        if self.address is not None and self.executor != "ray":
            raise UsageError("address: only with executor ray")
        if self.inference not in ("driver", "ray"):
            raise UsageError(f"inference: expected driver or ray, got {self.inference!r}")
        if self.inference == "ray" and self.executor != "ray":
            raise UsageError("inference ray: only with executor ray (the actors live on the Ray cluster)")
        if self.inference == "driver" and self.inference_gpus != 1.0:
            raise UsageError("inference_gpus: only with inference ray")
        gpus = self.inference_gpus
        if isinstance(gpus, bool) or not isinstance(gpus, (int, float)) or not gpus >= 0:
            raise UsageError(f"inference_gpus: expected a number >= 0, got {gpus!r}")
        t = self.timing_objects
        if isinstance(t, bool) or not isinstance(t, int) or t < 0:
            raise UsageError(f"timing_objects: expected a non-negative integer, got {t!r}")
        b = self.bootstrap
        if isinstance(b, bool) or not isinstance(b, int) or b < 0:
            raise UsageError(f"bootstrap: expected a non-negative integer, got {b!r}")
        if not isinstance(self.margin, bool):
            raise UsageError(f"margin: expected True or False, got {self.margin!r}")

    @property
    def labels(self) -> list[str]:
        return [m.label for m in self.methods]


@dataclasses.dataclass
class OpenRun:
    """A plan with its dataset, protocol, built methods and run folder opened.

    ``codes``: the objects evaluated; ``batches``: them in groups of ``batch_objects``;
    ``timed``: the codes that get a batch-1 timing; ``order``: every (label, code), the
    tables' row order; ``out``: the run folder's path; ``with_points``: whether some method
    reads the observations' clouds (else none is sampled: gt, file: only); ``margin``: the
    judge also searches each grasp's stability margin."""

    ds: object
    proto: object
    built: list[GraspMethod]
    with_points: bool
    codes: list[str]
    batches: list[list[str]]
    timed: set[str]
    order: list[tuple[str, str]]
    folder: RunFolder
    out: Path
    margin: bool = False


def _select_codes(plan: RunPlan, ds) -> list[str]:
    """The dataset's codes, limited to ``plan.objects`` and then to ``plan.max_objects``."""
    codes = ds.codes
    if plan.objects is not None:
        unknown = sorted(set(plan.objects) - set(codes))
        if unknown:
            raise UsageError(f"objects: {len(unknown)} code(s) not in {plan.dataset}: {', '.join(unknown[:5])}"
                             f"{' ...' if len(unknown) > 5 else ''}")
        codes = [c for c in codes if c in set(plan.objects)]
    codes = codes[:plan.max_objects] if plan.max_objects else codes
    if not codes:
        raise UsageError(f"{plan.dataset}: no objects to evaluate")
    return codes


def _open_run(plan: RunPlan, stack: contextlib.ExitStack, log) -> OpenRun:
    """Open the dataset, the protocol, the methods (failing before any work) and the run
    folder, whose identity a resumed run must match."""
    from sim_eval.physics.margin import K_MAX, TOLERANCE
    from sim_eval.physics.protocol import get_protocol

    ds = open_dataset(plan.dataset)
    proto = get_protocol(plan.protocol, **(plan.protocol_overrides or {}))
    labels = plan.labels
    if len(set(labels)) != len(labels):
        raise UsageError(f"methods: duplicate labels in {labels}")
    built = _build_methods(plan.methods, ds, stack, inference=plan.inference, gpus=plan.inference_gpus,
                           address=plan.address, workers=plan.workers, log=log)  # fail before work
    codes = _select_codes(plan, ds)
    batches = [codes[s:s + plan.batch_objects] for s in range(0, len(codes), plan.batch_objects)]
    order = [(label, code) for batch in batches for label in labels for code in batch]  # the tables' order
    identity = dict(dataset_root=str(Path(ds.root).resolve()), split=ds.split,
                    dataset_manifest_digest=ds.manifest().get("settings_digest"),
                    dataset_digest=dataset_digest(ds, codes), objects=codes,
                    methods=[dict(label=m.label, spec=m.spec, **b.describe()) for m, b in zip(plan.methods, built)],
                    protocol=proto.to_dict(), grasps_per_object=plan.grasps_per_object, seed=plan.seed,
                    observation_points=OBSERVATION_POINTS, batch_objects=plan.batch_objects,
                    timing_objects=plan.timing_objects, code=code_version())
    if plan.margin:  # only when on: a run without it keeps the identity it always had
        identity["margin"] = dict(k_max=K_MAX, tol=TOLERANCE)
    folder = RunFolder(plan.out, identity).open(force=plan.force)
    return OpenRun(ds=ds, proto=proto, built=built, with_points=any(b.uses_points for b in built), codes=codes,
                   batches=batches, timed=set(codes[:plan.timing_objects]), order=order, folder=folder,
                   out=folder.out, margin=plan.margin)


def _start_manifest(plan: RunPlan, run: OpenRun) -> dict:
    """The run's provenance as this attempt starts (``finish_run`` adds its end)."""
    return dict(command=sys.argv, dataset=plan.dataset, max_objects=plan.max_objects, workers=plan.workers,
                executor=plan.executor, address=plan.address,
                git_commit=git_commit(), hardware=hardware(),
                versions=package_versions(), started=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                resumed_with=len(run.folder.done),
                inference={m.label: getattr(b, "location", dict(where="driver"))
                           for m, b in zip(plan.methods, run.built)})


def run_benchmark(*, log=None, **arguments) -> list[dict]:
    """Run the benchmark (see the module doc) of :class:`RunPlan` ``(**arguments)``;
    returns the summary rows (also written). ``log``: called with one-line notes
    (resuming, already complete); default: stderr."""
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    t_start = time.time()
    plan = RunPlan(**arguments)
    with contextlib.ExitStack() as stack:
        run = _open_run(plan, stack, log)
        if run.folder.finished:
            log(f"{run.out}: this run is already complete; its tables are unchanged (pass --force to run it again)")
            if plan.bootstrap:
                from bench.bootstrap import bootstrap_run

                log(f"{run.out}: adding bootstrap intervals ({plan.bootstrap} replicates) from its tables")
                return bootstrap_run(run.out, n=plan.bootstrap, seed=plan.seed)
            return summarise_run(run.out, protocol=run.proto.name, methods=plan.labels)
        if run.folder.done:
            log(f"{run.out}: resuming: {len(run.folder.done)} of {len(run.order)} (method, object) results "
                "already committed")
        manifest = _start_manifest(plan, run)
        run.folder.write_manifest(manifest)
        predict_s, skipped_scales = score_batches(plan, run, log)
        return finish_run(plan, run, manifest, predict_s=predict_s, skipped_scales=skipped_scales,
                          t_start=t_start, log=log)


def score_batches(plan: RunPlan, run: OpenRun, log) -> tuple[dict[str, float], dict[str, int]]:
    """Score every batch with (method, object) results still to commit, in order; the run
    folder is closed at the end, also on an error. Returns each method's seconds in its
    batch ``predict`` calls and, per object, the dataset grasps at invalid scales."""
    from sim_eval.physics.pool import HoldTestPool, RayHoldTestPool

    bar = None
    if plan.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(run.order), initial=len(run.folder.done), desc="bench run", unit="obj", file=sys.stderr)
    predict_s = {label: 0.0 for label in plan.labels}
    skipped_scales: dict[str, int] = {}
    try:
        pool_ = (RayHoldTestPool(address=plan.address, workers=plan.workers) if plan.executor == "ray"
                 else HoldTestPool(workers=plan.workers))
        with pool_ as pool:
            for batch in run.batches:
                todo = {label: [c for c in batch if (label, c) not in run.folder.done] for label in plan.labels}
                if not any(todo.values()):
                    continue
                objs = {c: run.ds.load_object(c) for c in batch}
                obs = {c: _observe(plan, run, c, objs[c], skipped_scales, log) for c in batch}
                flat = [o for c in batch for o in obs[c]]
                for spec, method in zip(plan.methods, run.built):
                    if not todo[spec.label]:
                        continue
                    # the whole batch, always: a method's output may depend on its batch
                    t0 = time.perf_counter()
                    preds = _check_output(spec.label, flat, method.predict(flat, seed=plan.seed))
                    predict_s[spec.label] += time.perf_counter() - t0
                    parts_of, t_inf = _split_predictions(plan, run, method, batch, todo[spec.label], obs, preds)
                    _judge_and_commit(run, pool, spec.label, parts_of, t_inf, objs, bar)
    finally:
        run.folder.close()
        if bar:
            bar.close()
    return predict_s, skipped_scales


def _observe(plan: RunPlan, run: OpenRun, code: str, obj, skipped_scales: dict[str, int], log) -> list:
    """One observation per valid scale of ``code``'s grasps; the invalid scales are noted once."""
    scales = run.ds.grasps(code, dtype=torch.float64).scale.numpy()
    n_bad = int((~valid_scale_mask(scales)).sum())
    if n_bad and code not in skipped_scales:
        skipped_scales[code] = n_bad
        log(f"{code}: {n_bad} of the dataset's grasps have a scale that is not finite or outside "
            f"[{MIN_SCALE:g}, {MAX_SCALE:g}]; no observation is made at those scales")
    return observations(code, obj, scales, seed=plan.seed, points=run.with_points)


def _split_predictions(plan: RunPlan, run: OpenRun, method: GraspMethod, batch: list[str], todo: list[str],
                       obs: dict, preds: list[GraspBatch]) -> tuple[dict, dict]:
    """A batch's predictions -> ``{code: [GraspBatch per observation]}`` for the codes still
    to do (each cut to ``grasps_per_object``), and the batch-1 timings of the timed ones."""
    parts_of, t_inf = {}, {}
    i = 0
    for code in batch:
        parts = preds[i:i + len(obs[code])]
        i += len(obs[code])
        if code not in todo:
            continue
        gpo = plan.grasps_per_object
        parts_of[code] = [p[:gpo] if gpo else p for p in parts]
        if code in run.timed:  # batch 1, same seed, output discarded (module doc)
            t_inf[code] = method.timed_predict(obs[code], seed=plan.seed)
    return parts_of, t_inf


def _judge_and_commit(run: OpenRun, pool, label: str, parts_of: dict, t_inf: dict, objs: dict, bar) -> None:
    """Save each object's grasps, queue every object at once in the pool, then commit the
    objects in order as their results come back."""
    queued = {}
    for code, parts in parts_of.items():
        grasps = GraspBatch.cat(parts) if parts else None
        save_prediction(run.out / "predictions" / label / f"{code}.npz",
                        grasps if grasps is not None else GraspBatch.empty())
        if grasps is not None and len(grasps):
            queued[code] = (grasps, pool.submit(objs[code], grasps, protocol=run.proto, q1=True, margin=run.margin))
    for code in parts_of:
        if code not in queued:
            run.folder.commit(label, code, [], empty_object_row(label, code, t_inf.get(code)))
        else:
            grasps, handle = queued[code]
            r = object_metrics(grasps, pool.collect(handle))
            scales = grasps.scale.double().cpu().numpy()
            run.folder.commit(label, code, grasp_rows(label, code, scales, r),
                              object_row(label, code, r, t_inf.get(code)))
        if bar:
            bar.update(1)


def finish_run(plan: RunPlan, run: OpenRun, manifest: dict, *, predict_s: dict[str, float],
               skipped_scales: dict[str, int], t_start: float, log) -> list[dict]:
    """The methods' notes, the three tables, summary.md and summary.csv (last: a run with a
    summary.csv is complete) and the manifest's end; returns the summary rows."""
    for spec, method in zip(plan.methods, run.built):
        for note in method.run_notes(run.codes):
            log(f"{spec.label}: {note}")
    out, proto = run.out, run.proto
    run.folder.write_tables(run.order, GRASP_COLUMNS, OBJECT_COLUMNS)
    grasps, objects = read_tables(out)
    rows, note = summarise(grasps, objects, protocol=proto.name, methods=plan.labels), None
    if plan.bootstrap:
        from bench.bootstrap import add_intervals, bootstrap_record, interval_note

        rows = add_intervals(rows, grasps, objects, n=plan.bootstrap, seed=plan.seed)
        note = interval_note(plan.bootstrap, plan.seed)
        manifest["bootstrap"] = bootstrap_record(plan.bootstrap, plan.seed)
    write_summary_md(out / "summary.md", rows, title=run_title(plan.dataset, proto.name, len(run.codes)), note=note)
    write_summary(out / "summary.csv", rows)  # last: a run with a summary.csv is complete
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    manifest["seconds"] = round(time.time() - t_start, 1)
    manifest["predict_seconds"] = {k: round(v, 3) for k, v in predict_s.items()}
    manifest["dataset_grasps_at_invalid_scales"] = skipped_scales  # this attempt's objects
    run.folder.write_manifest(manifest)
    return rows
