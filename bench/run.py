"""``bench run``: evaluate methods on a dataset with the MuJoCo judge and the paper's metrics.

Writes, under ``--out DIR``:

- ``summary.csv``: one row per method, columns :data:`SUMMARY_COLUMNS` (percentages 0-100).
- ``grasps.csv``: one row per grasp (object, scale, grasp index, every metric, the six
  per-direction outcomes, the failure reason). Appended object by object, so a crash
  loses at most the object in flight.
- ``objects.csv``: one row per (method, object): counts, means and diversity.
- ``manifest.json``: the command's arguments, the protocol's every parameter, git
  commit, package versions, seed, timings.

Aggregation: ``q1``, ``pen_cm`` are means over grasps; ``eta_np``, ``eta_tb``,
``success_any``, ``success_all`` are % of grasps; ``delta_*`` are per-object occupancies
averaged over objects. A grasp with non-finite values counts as failed everywhere
(Q1 = 0, not non-penetrating, not held) and is left out of the Pen mean. An object for
which a method returns no grasps counts in ``n_objects`` with zero diversity (and adds
no grasps to the rates).
"""
from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sim_eval.provenance import git_commit, package_versions

__all__ = ["run_benchmark", "SUMMARY_COLUMNS", "open_dataset"]

SUMMARY_COLUMNS = ["method", "protocol", "n_objects", "n_grasps", "q1", "pen_cm", "eta_np", "eta_tb",
                   "success_any", "success_all", "delta_t", "delta_r", "delta_q"]
DIRECTIONS = ["+x", "-x", "+y", "-y", "+z", "-z"]


def open_dataset(spec: str, split: str | None = None):
    """``mini`` / ``mini:SPLIT`` (the bundled benchmark; default split ``test``),
    ``dexgraspnet:PATH`` or a plain ``PATH`` -> :class:`DexGraspNetDataset`.
    ``split`` overrides a split named in ``spec``."""
    from dgtr.data.dexgraspnet import DexGraspNetDataset

    kind, _, rest = spec.partition(":")
    if kind == "mini":
        from dgtr.data.mini import mini_available, mini_root

        if not mini_available():
            raise FileNotFoundError(f"--dataset mini: the bundled benchmark is missing from {mini_root()} "
                                    "(rebuild it with `bench build-mini`)")
        return DexGraspNetDataset(mini_root(), split=split or rest or "test")
    if rest and kind == "dexgraspnet":
        return DexGraspNetDataset(rest, split=split)
    if rest and len(kind) > 1:
        raise ValueError(f"--dataset {spec!r}: unknown kind {kind!r}; expected mini[:SPLIT] or dexgraspnet:PATH")
    return DexGraspNetDataset(spec, split=split)


def _finite(grasps) -> np.ndarray:
    return grasps.finite_mask().cpu().numpy()


def _evaluate_object(obj, grasps, *, hand, pool, protocol, object_points):
    """Per-grasp metrics of one object's grasps: dict of (B,) / (B, 6) arrays."""
    from sim_eval.metrics.penetration import penetration_cm
    from sim_eval.metrics.q1 import q1

    B = len(grasps)
    hold = pool.run(obj, grasps, protocol=protocol)
    ok = _finite(grasps)
    pen = np.full(B, np.nan)
    q = np.zeros(B)
    if ok.any():
        idx = torch.as_tensor(np.flatnonzero(ok))
        good = grasps[idx]
        pen[ok] = penetration_cm(hand, obj, good, object_points=object_points)
        q[ok] = q1(hand, obj, good, penetration_m=pen[ok] / 100.0)
    return dict(q1=q, pen_cm=pen, held=hold.held, displacement=hold.displacement,
                rotation_deg=hold.rotation_deg, reason=hold.grasp_reason, seconds=hold.seconds)


def run_benchmark(*, dataset: str, methods: list[str], protocol: str = "dexgraspnet",
                  protocol_overrides: dict | None = None, grasps_per_object: int | None = None,
                  max_objects: int | None = None, seed: int = 0, workers: int | None = None,
                  out: str | Path, progress: bool = True) -> list[dict]:
    """Run the benchmark; returns the summary rows (also written to ``out``)."""
    from baselines.registry import get_method
    from dgtr.hand.model import HandModel
    from sim_eval.metrics.diversity import diversity_metrics
    from sim_eval.metrics.penetration import PEN_POINTS, eta_np, eta_tb
    from sim_eval.physics.pool import HoldTestPool
    from sim_eval.physics.protocol import get_protocol

    t_start = time.time()
    ds = open_dataset(dataset)
    proto = get_protocol(protocol, **(protocol_overrides or {}))
    method_objs = [get_method(m) for m in methods]  # unknown names fail before any work
    codes = ds.codes[:max_objects] if max_objects else ds.codes
    if not codes:
        raise ValueError(f"{dataset}: no objects to evaluate")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = dict(command=sys.argv, dataset=dataset, dataset_root=str(ds.root), split=ds.split,
                    dataset_manifest_digest=ds.manifest().get("settings_digest"), methods=methods, protocol=proto.to_dict(),
                    grasps_per_object=grasps_per_object, max_objects=max_objects, seed=seed,
                    workers=workers, objects=codes, git_commit=git_commit(), versions=package_versions(),
                    started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str))

    grasp_cols = (["method", "object", "scale", "grasp_index", "q1", "pen_cm", "success_any", "success_all"]
                  + [f"held_{d}" for d in DIRECTIONS] + [f"disp_m_{d}" for d in DIRECTIONS]
                  + [f"rot_deg_{d}" for d in DIRECTIONS] + ["reason"])
    object_cols = ["method", "object", "n_grasps", "q1", "pen_cm", "success_any", "success_all", "delta_t",
                   "delta_r", "delta_q", "joint_std", "pca_diversity", "sim_seconds"]
    gfile = (out / "grasps.csv").open("w", newline="")
    ofile = (out / "objects.csv").open("w", newline="")
    gw, ow = csv.writer(gfile), csv.writer(ofile)
    gw.writerow(grasp_cols)
    ow.writerow(object_cols)
    hand = HandModel()
    per_method: dict[str, dict] = {m: dict(objects=0, q1=[], pen=[], any=[], all=[], dt=[], dr=[], dq=[])
                                   for m in methods}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(codes) * len(methods), desc="bench run", unit="obj", file=sys.stderr)
    try:
        with HoldTestPool(workers=workers) as pool:
            for code in codes:
                obj = ds.load_object(code)
                object_points, _ = obj.surface_points(PEN_POINTS, seed=seed)
                for name, method in zip(methods, method_objs):
                    grasps = method.predict(ds, code, k=grasps_per_object, seed=seed)
                    acc = per_method[name]
                    acc["objects"] += 1
                    if len(grasps) == 0:  # counts as an object with zero diversity, no grasps
                        ow.writerow([name, code, 0, "", "", "", ""] + ["0.0000"] * 5 + ["0.00"])
                        for k in ("dt", "dr", "dq"):
                            acc[k].append(0.0)
                        if bar:
                            bar.update(1)
                        continue
                    r = _evaluate_object(obj, grasps, hand=hand, pool=pool, protocol=proto,
                                         object_points=object_points)
                    s_any, s_all = r["held"].any(1), r["held"].all(1)
                    div = diversity_metrics(grasps[grasps.finite_mask()])
                    scales = grasps.scale.double().numpy()
                    for b in range(len(grasps)):
                        gw.writerow([name, code, f"{scales[b]:.6g}", b, f"{r['q1'][b]:.6f}", f"{r['pen_cm'][b]:.6f}",
                                     int(s_any[b]), int(s_all[b])] + [int(x) for x in r["held"][b]]
                                    + [f"{x:.6f}" for x in r["displacement"][b]]
                                    + [f"{x:.3f}" for x in r["rotation_deg"][b]] + [r["reason"][b]])
                    ow.writerow([name, code, len(grasps), f"{r['q1'].mean():.6f}", f"{np.nanmean(r['pen_cm']):.6f}",
                                 f"{100 * s_any.mean():.3f}", f"{100 * s_all.mean():.3f}"]
                                + [f"{div[k]:.4f}" for k in ("delta_t", "delta_r", "delta_q", "joint_std",
                                                              "pca_diversity")] + [f"{r['seconds']:.2f}"])
                    gfile.flush()
                    ofile.flush()
                    acc["q1"].append(r["q1"])
                    acc["pen"].append(r["pen_cm"])
                    acc["any"].append(s_any)
                    acc["all"].append(s_all)
                    acc["dt"].append(div["delta_t"])
                    acc["dr"].append(div["delta_r"])
                    acc["dq"].append(div["delta_q"])
                    if bar:
                        bar.update(1)
    finally:
        gfile.close()
        ofile.close()
        if bar:
            bar.close()

    rows = []
    for name in methods:
        acc = per_method[name]
        if not acc["q1"]:
            continue
        q, pen = np.concatenate(acc["q1"]), np.concatenate(acc["pen"])
        pen_np = np.where(np.isnan(pen), np.inf, pen)  # an invalid grasp is not non-penetrating
        rows.append(dict(method=name, protocol=proto.name, n_objects=acc["objects"], n_grasps=len(q),
                         q1=q.mean(), pen_cm=np.nanmean(pen), eta_np=eta_np(pen_np), eta_tb=eta_tb(q),
                         success_any=100 * np.concatenate(acc["any"]).mean(),
                         success_all=100 * np.concatenate(acc["all"]).mean(),
                         delta_t=np.mean(acc["dt"]), delta_r=np.mean(acc["dr"]), delta_q=np.mean(acc["dq"])))
    with (out / "summary.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, SUMMARY_COLUMNS)
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, (float, np.floating)) else v) for k, v in row.items()})
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    manifest["seconds"] = round(time.time() - t_start, 1)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str))
    return rows
