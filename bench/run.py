"""``bench run``: evaluate methods on a dataset with the MuJoCo judge and the paper's metrics.

Writes, under ``--out DIR``:

- ``grasps.csv``, ``objects.csv``: the per-grasp and per-(method, object) tables
  (:mod:`bench.tables`); ``grasps.parquet`` too when pyarrow is installed;
- ``summary.csv``: one row per method, computed from those two tables alone
  (:mod:`bench.summary`, which defines every aggregate), and ``summary.md``: the same rows
  in the paper's Table 1 layout, rounded as the paper rounds;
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

**Inference time** (``t_inf_ms``): for each of the first ``timing_objects`` objects, after
the batch's call, the method is called once more on that object's observations alone
(batch 1, the same seed, :meth:`GraspMethod.timed_predict`: inside ``uncached``, so no
memoised result is reused; the output is discarded; for a method on a Ray actor, timed
in the actor) and the wall time goes into the object's row;
``summary.csv`` reports the median over the timed objects. The extra call keeps the
scored grasps independent of the timing (a method's output may depend on its batch);
the simulation pool is idle while it runs (timings come before the batch is queued).
"""
from __future__ import annotations

import contextlib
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
from bench.summary import summarise_run, write_summary, write_summary_md
from bench.journal import RunFolder
from bench.tables import GRASP_COLUMNS, OBJECT_COLUMNS, empty_object_row, grasp_rows, object_row
from dgtr.data.specs import open_dataset
from dgtr.grasp import MAX_SCALE, MIN_SCALE, GraspBatch, valid_scale_mask
from dgtr.errors import UsageError
from dgtr.provenance import code_version, git_commit, hardware, package_versions

__all__ = ["run_benchmark", "dataset_digest"]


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


def run_benchmark(*, dataset: str, methods: list[MethodSpec], protocol: str = "dexgraspnet",
                  protocol_overrides: dict | None = None, grasps_per_object: int | None = None,
                  max_objects: int | None = None, objects: list[str] | None = None, seed: int = 0,
                  workers: int | None = None, batch_objects: int = 8, out: str | Path, force: bool = False,
                  progress: bool = True, log=None, timing_objects: int = 10, executor: str = "local",
                  address: str | None = None, inference: str = "driver", inference_gpus: float = 1.0) -> list[dict]:
    """Run the benchmark (see the module doc); returns the summary rows (also written).

    ``methods``: :class:`MethodSpec` s (``dgtr.learning.registry.parse_method_specs``).
    ``grasps_per_object``: keep the first K grasps of each (object, scale).
    ``objects``: only these object codes (e.g. a training run's validation split); every
    code must be in the dataset. ``max_objects`` then keeps the first N of them.
    ``force``: discard a different (or malformed) run found in ``out`` and start over.
    ``log``: called with one-line notes (resuming, already complete); default: stderr.
    ``timing_objects``: how many objects (the first ones) get a batch-1 inference timing
    (``t_inf_ms``; 0: none).
    ``executor``: ``"local"`` (a process pool of ``workers``) or ``"ray"`` (Ray tasks, on
    the cluster at ``address`` or a local instance of ``workers`` CPUs); the same tables
    and the same resume either way.
    ``inference``: ``"driver"`` (every method runs in this process, the default) or
    ``"ray"`` (with ``executor="ray"``: each learned method in a Ray actor asking for
    ``inference_gpus`` GPUs; :mod:`bench.remote`). The run's identity does not depend on
    it (where the actor's node installs the package, and so the shipped checkpoints, at
    the driver's paths), so a run may be resumed with the other.
    """
    from sim_eval.physics.pool import HoldTestPool, RayHoldTestPool
    from sim_eval.physics.protocol import get_protocol

    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    t_start = time.time()
    for name, v in (("grasps_per_object", grasps_per_object), ("max_objects", max_objects),
                    ("workers", workers), ("batch_objects", batch_objects)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise UsageError(f"{name}: expected a positive integer, got {v!r}")
    if executor not in ("local", "ray"):
        raise UsageError(f"executor: expected local or ray, got {executor!r}")
    if address is not None and executor != "ray":
        raise UsageError("address: only with executor ray")
    if inference not in ("driver", "ray"):
        raise UsageError(f"inference: expected driver or ray, got {inference!r}")
    if inference == "ray" and executor != "ray":
        raise UsageError("inference ray: only with executor ray (the actors live on the Ray cluster)")
    if inference == "driver" and inference_gpus != 1.0:
        raise UsageError("inference_gpus: only with inference ray")
    if isinstance(inference_gpus, bool) or not isinstance(inference_gpus, (int, float)) or not inference_gpus >= 0:
        raise UsageError(f"inference_gpus: expected a number >= 0, got {inference_gpus!r}")
    if isinstance(timing_objects, bool) or not isinstance(timing_objects, int) or timing_objects < 0:
        raise UsageError(f"timing_objects: expected a non-negative integer, got {timing_objects!r}")
    with contextlib.ExitStack() as stack:
        ds = open_dataset(dataset)
        proto = get_protocol(protocol, **(protocol_overrides or {}))
        labels = [m.label for m in methods]
        if len(set(labels)) != len(labels):
            raise UsageError(f"methods: duplicate labels in {labels}")
        built = _build_methods(methods, ds, stack, inference=inference, gpus=inference_gpus, address=address,
                               workers=workers, log=log)  # fail before work
        with_points = any(b.uses_points for b in built)  # else no cloud is sampled (gt, file: only)
        codes = ds.codes
        if objects is not None:
            unknown = sorted(set(objects) - set(codes))
            if unknown:
                raise UsageError(f"objects: {len(unknown)} code(s) not in {dataset}: {', '.join(unknown[:5])}"
                                 f"{' ...' if len(unknown) > 5 else ''}")
            codes = [c for c in codes if c in set(objects)]
        codes = codes[:max_objects] if max_objects else codes
        if not codes:
            raise UsageError(f"{dataset}: no objects to evaluate")
        batches = [codes[s:s + batch_objects] for s in range(0, len(codes), batch_objects)]
        timed = set(codes[:timing_objects])
        order = [(label, code) for batch in batches for label in labels for code in batch]  # the tables' order
        identity = dict(dataset_root=str(Path(ds.root).resolve()), split=ds.split,
                        dataset_manifest_digest=ds.manifest().get("settings_digest"),
                        dataset_digest=dataset_digest(ds, codes), objects=codes,
                        methods=[dict(label=m.label, spec=m.spec, **b.describe()) for m, b in zip(methods, built)],
                        protocol=proto.to_dict(), grasps_per_object=grasps_per_object, seed=seed,
                        observation_points=OBSERVATION_POINTS, batch_objects=batch_objects, timing_objects=timing_objects,
                        code=code_version())
        folder = RunFolder(out, identity).open(force=force)
        out = folder.out
        if folder.finished:
            log(f"{out}: this run is already complete; its tables are unchanged (pass --force to run it again)")
            return summarise_run(out, protocol=proto.name, methods=labels)
        if folder.done:
            log(f"{out}: resuming: {len(folder.done)} of {len(order)} (method, object) results already committed")
        manifest = dict(command=sys.argv, dataset=dataset, max_objects=max_objects, workers=workers, executor=executor,
                        address=address,
                        git_commit=git_commit(), hardware=hardware(),
                        versions=package_versions(), started=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                        resumed_with=len(folder.done),
                        inference={m.label: getattr(b, "location", dict(where="driver"))
                                   for m, b in zip(methods, built)})
        folder.write_manifest(manifest)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(order), initial=len(folder.done), desc="bench run", unit="obj", file=sys.stderr)
        predict_s = {m.label: 0.0 for m in methods}
        skipped_scales: dict[str, int] = {}
        try:
            pool_ = (RayHoldTestPool(address=address, workers=workers) if executor == "ray"
                     else HoldTestPool(workers=workers))
            with pool_ as pool:
                for batch in batches:
                    todo = {label: [c for c in batch if (label, c) not in folder.done] for label in labels}
                    if not any(todo.values()):
                        continue
                    objs = {c: ds.load_object(c) for c in batch}
                    obs = {}
                    for c in batch:
                        scales = ds.grasps(c, dtype=torch.float64).scale.numpy()
                        n_bad = int((~valid_scale_mask(scales)).sum())
                        if n_bad and c not in skipped_scales:
                            skipped_scales[c] = n_bad
                            log(f"{c}: {n_bad} of the dataset's grasps have a scale that is not finite or outside "
                                f"[{MIN_SCALE:g}, {MAX_SCALE:g}]; no observation is made at those scales")
                        obs[c] = observations(c, objs[c], scales, seed=seed, points=with_points)
                    flat = [o for c in batch for o in obs[c]]
                    for spec, method in zip(methods, built):
                        if not todo[spec.label]:
                            continue
                        # the whole batch, always: a method's output may depend on its batch
                        t0 = time.perf_counter()
                        preds = _check_output(spec.label, flat, method.predict(flat, seed=seed))
                        predict_s[spec.label] += time.perf_counter() - t0
                        parts_of, t_inf = {}, {}
                        i = 0
                        for code in batch:
                            parts = preds[i:i + len(obs[code])]
                            i += len(obs[code])
                            if code not in todo[spec.label]:
                                continue
                            parts_of[code] = [p[:grasps_per_object] if grasps_per_object else p for p in parts]
                            if code in timed:  # batch 1, same seed, output discarded (module doc)
                                t_inf[code] = method.timed_predict(obs[code], seed=seed)
                        # every object of the batch to the workers at once, then committed in order
                        queued = {}
                        for code, parts in parts_of.items():
                            grasps = GraspBatch.cat(parts) if parts else None
                            save_prediction(out / "predictions" / spec.label / f"{code}.npz",
                                            grasps if grasps is not None else GraspBatch.empty())
                            if grasps is not None and len(grasps):
                                queued[code] = (grasps, pool.submit(objs[code], grasps, protocol=proto, q1=True))
                        for code in parts_of:
                            if code not in queued:
                                folder.commit(spec.label, code, [], empty_object_row(spec.label, code, t_inf.get(code)))
                            else:
                                grasps, handle = queued[code]
                                r = object_metrics(grasps, pool.collect(handle))
                                scales = grasps.scale.double().cpu().numpy()
                                folder.commit(spec.label, code, grasp_rows(spec.label, code, scales, r),
                                              object_row(spec.label, code, r, t_inf.get(code)))
                            if bar:
                                bar.update(1)
        finally:
            folder.close()
            if bar:
                bar.close()
        for spec, method in zip(methods, built):
            for note in method.run_notes(codes):
                log(f"{spec.label}: {note}")
        folder.write_tables(order, GRASP_COLUMNS, OBJECT_COLUMNS)
        rows = summarise_run(out, protocol=proto.name, methods=labels)
        write_summary_md(out / "summary.md", rows, title=f"{dataset}, protocol {proto.name}, {len(codes)} objects")
        write_summary(out / "summary.csv", rows)  # last: a run with a summary.csv is complete
        manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        manifest["seconds"] = round(time.time() - t_start, 1)
        manifest["predict_seconds"] = {k: round(v, 3) for k, v in predict_s.items()}
        manifest["dataset_grasps_at_invalid_scales"] = skipped_scales  # this attempt's objects
        folder.write_manifest(manifest)
        return rows
