"""``bench run``: evaluate methods on a dataset with the MuJoCo judge and the paper's metrics.

Writes, under ``--out DIR``:

- ``grasps.csv``, ``objects.csv``: the per-grasp and per-(method, object) tables
  (:mod:`bench.tables`), appended object by object;
- ``summary.csv``: one row per method, computed from those two tables alone
  (:mod:`bench.summary`, which defines every aggregate);
- ``manifest.json``: the command, the dataset, every protocol parameter, each method's
  description (name, options, checkpoint digest, parameter count), git commit, package
  versions, seed, timings.

The loop: objects go in batches of ``batch_objects``; for each batch the harness
prepares one observation per (object, scale) (:func:`bench.evaluate.observations`),
asks each method for all of the batch's grasps in one :meth:`GraspMethod.predict`
call, keeps at most ``grasps_per_object`` per observation, and judges each object
(:func:`bench.evaluate.evaluate_object`).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from baselines.method import GraspMethod, MethodError
from baselines.registry import MethodSpec, build_method
from bench.evaluate import OBSERVATION_POINTS, evaluate_object, observations
from bench.summary import summarise_run, write_summary
from bench.tables import GRASP_COLUMNS, OBJECT_COLUMNS, TableWriter, empty_object_row, grasp_rows, object_row
from dgtr.data.specs import open_dataset
from dgtr.grasp import GraspBatch
from dgtr.provenance import git_commit, package_versions

__all__ = ["run_benchmark"]


def _check_output(label: str, obs, out) -> list[GraspBatch]:
    if not isinstance(out, (list, tuple)) or len(out) != len(obs):
        raise MethodError(f"method {label!r}: predict returned {type(out).__name__} of "
                          f"{len(out) if hasattr(out, '__len__') else '?'} items for {len(obs)} observations; "
                          "expected a list with one GraspBatch per observation")
    for o, g in zip(obs, out):
        if not isinstance(g, GraspBatch):
            raise MethodError(f"method {label!r}: predict returned a {type(g).__name__} for {o.code}; "
                              "expected a GraspBatch")
        if len(g) and not torch.allclose(g.scale.double().cpu(), torch.tensor(o.scale, dtype=torch.float64),
                                         rtol=0, atol=1e-6):
            raise MethodError(f"method {label!r}: grasps for {o.code} at scale {o.scale:g} carry scales "
                              f"{sorted(set(np.round(g.scale.double().cpu().numpy(), 6).tolist()))[:3]}; "
                              "each grasp must carry its observation's scale")
    return list(out)


def run_benchmark(*, dataset: str, methods: list[MethodSpec], protocol: str = "dexgraspnet",
                  protocol_overrides: dict | None = None, grasps_per_object: int | None = None,
                  max_objects: int | None = None, seed: int = 0, workers: int | None = None,
                  batch_objects: int = 8, out: str | Path, progress: bool = True) -> list[dict]:
    """Run the benchmark (see the module doc); returns the summary rows (also written).

    ``methods``: :class:`MethodSpec` s (``baselines.registry.parse_method_specs``).
    ``grasps_per_object``: keep the first K grasps of each (object, scale).
    """
    from dgtr.hand.model import HandModel
    from sim_eval.physics.pool import HoldTestPool
    from sim_eval.physics.protocol import get_protocol

    t_start = time.time()
    ds = open_dataset(dataset)
    proto = get_protocol(protocol, **(protocol_overrides or {}))
    labels = [m.label for m in methods]
    if len(set(labels)) != len(labels):
        raise MethodError(f"methods: duplicate labels in {labels}")
    built: list[GraspMethod] = [build_method(m.spec, m.options, dataset=ds) for m in methods]  # fail before work
    codes = ds.codes[:max_objects] if max_objects else ds.codes
    if not codes:
        raise ValueError(f"{dataset}: no objects to evaluate")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = dict(command=sys.argv, dataset=dataset, dataset_root=str(ds.root), split=ds.split,
                    dataset_manifest_digest=ds.manifest().get("settings_digest"),
                    methods=[dict(label=m.label, spec=m.spec, **b.describe()) for m, b in zip(methods, built)],
                    protocol=proto.to_dict(), grasps_per_object=grasps_per_object, max_objects=max_objects,
                    seed=seed, observation_points=OBSERVATION_POINTS, workers=workers,
                    batch_objects=batch_objects, objects=codes, git_commit=git_commit(),
                    versions=package_versions(), started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str))
    hand = HandModel()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(codes) * len(methods), desc="bench run", unit="obj", file=sys.stderr)
    predict_s = {m.label: 0.0 for m in methods}
    try:
        with HoldTestPool(workers=workers) as pool, TableWriter(out / "grasps.csv", GRASP_COLUMNS) as gw, \
                TableWriter(out / "objects.csv", OBJECT_COLUMNS) as ow:
            for start in range(0, len(codes), batch_objects):
                batch = codes[start:start + batch_objects]
                objs = {c: ds.load_object(c) for c in batch}
                obs = {c: observations(c, objs[c], ds.grasps(c, dtype=torch.float64).scale, seed=seed)
                       for c in batch}
                flat = [o for c in batch for o in obs[c]]
                for spec, method in zip(methods, built):
                    t0 = time.perf_counter()
                    preds = _check_output(spec.label, flat, method.predict(flat, seed=seed))
                    predict_s[spec.label] += time.perf_counter() - t0
                    i = 0
                    for code in batch:
                        parts = preds[i:i + len(obs[code])]
                        i += len(obs[code])
                        parts = [p[:grasps_per_object] if grasps_per_object else p for p in parts]
                        grasps = GraspBatch.cat(parts) if parts else None
                        if grasps is None or len(grasps) == 0:
                            ow.write([empty_object_row(spec.label, code)])
                        else:
                            r = evaluate_object(objs[code], grasps, pool=pool, protocol=proto, hand=hand)
                            scales = grasps.scale.double().cpu().numpy()
                            gw.write(grasp_rows(spec.label, code, scales, r))
                            ow.write([object_row(spec.label, code, r)])
                        gw.flush()
                        ow.flush()
                        if bar:
                            bar.update(1)
    finally:
        if bar:
            bar.close()
    rows = summarise_run(out, protocol=proto.name, methods=labels)
    write_summary(out / "summary.csv", rows)
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    manifest["seconds"] = round(time.time() - t_start, 1)
    manifest["predict_seconds"] = {k: round(v, 3) for k, v in predict_s.items()}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str))
    return rows
