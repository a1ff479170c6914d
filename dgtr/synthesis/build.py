"""From synthesis outcomes to a DexGraspNet-layout dataset with a manifest.

:func:`build_dataset` runs :func:`dgtr.synthesis.pipeline.run_jobs` (resumable) and then
:func:`write_dataset`, which writes, under ``out``:

- ``meshdata/<code>/coacd/decomposed.obj``: the convex pieces the grasps were
  validated on (so the judge sees exactly that solid);
- ``dataset/<code>.npy``: the grasps that held in all six directions, each record with
  DexGraspNet's ``qpos`` and ``scale`` plus ``energy`` (every term), ``held`` (six
  booleans, :data:`~sim_eval.physics.protocol.DIRECTION_NAMES` order),
  ``penetration_m`` and ``round``;
- ``synthesis.csv.gz``: one row per synthesised hand, validated or not (energies,
  outcome, failure reason): the yield statistics;
- ``manifest.json``: settings, the command, git commit, package versions, per-object
  source, kind, licence, scale, split, counts, failure reasons, timings, the first
  round's median energy every :data:`CURVE_EVERY` steps; the split
  lists; skipped objects with the reason.

An object with no validated grasp, or whose mesh failed, is listed under ``skipped``
and has no files.
"""
from __future__ import annotations

import csv
import gzip
import io
import json
import os
import shutil
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from dgtr.data.dexgraspnet import write_grasps, write_object
from dgtr.objects.convex import split_decomposed
from dgtr.grasp import GraspBatch
from dgtr.synthesis.pipeline import (ENERGY_TERMS, BuildSettings, ObjectJob, load_outcome, outcome_pieces,
                                     run_jobs)

__all__ = ["build_dataset", "write_dataset", "yield_by_kind", "MANIFEST"]

MANIFEST = "manifest.json"
CURVE_EVERY = 50  # manifest: round 0's median total energy every this many steps


def write_dataset(jobs: list[ObjectJob], work: str | Path, out: str | Path, settings: BuildSettings,
                  status: dict[str, str | None], *, command: list[str] | None = None,
                  extra: dict | None = None, min_validated: int = 1) -> dict:
    """Write the dataset from the outcomes in ``work`` (module doc); returns the manifest.
    An object with fewer than ``min_validated`` validated grasps is skipped (with its
    statistics)."""
    from dgtr.objects.sources import PYBULLET_MESHES, source_kind, source_license
    from dgtr.provenance import git_commit, package_versions

    work, out = Path(work), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    commit = git_commit()  # before any file here changes (out may be inside the repository)
    stamp = work / "settings.json"
    work_commit = json.loads(stamp.read_text()).get("git_commit") if stamp.is_file() else None
    previous = json.loads((out / MANIFEST).read_text()) if (out / MANIFEST).is_file() else {}
    objects, skipped = [], []
    splits: dict[str, list[str]] = {}
    rows = io.StringIO()
    w = csv.writer(rows, lineterminator="\n")
    w.writerow(["object", "kind", "split", "round", "hand", *ENERGY_TERMS, "success_all", "reason",
                "penetration_mm"])
    for job in jobs:
        kind = source_kind(job.source)
        rec = dict(code=job.code, source=job.source, kind=kind, license=source_license(job.source),
                   scale=job.scale, split=job.split)
        if job.source.startswith("pybullet_data:"):
            rec["provenance"] = PYBULLET_MESHES.get(job.source.partition(":")[2], ("", ""))[1]
        if status.get(job.code):
            skipped.append(dict(rec, reason=status[job.code]))
            continue
        o = load_outcome(work / f"{job.code}.npz")
        ok = o["success_all"].astype(bool)
        for i in range(len(ok)):
            w.writerow([job.code, kind, job.split, int(o["round"][i]), i,
                        *(f"{o[k][i]:.6g}" for k in ENERGY_TERMS), int(ok[i]), o["reason"][i],
                        f"{1000 * o['penetration_m'][i]:.3f}"])
        rec.update(n_synthesized=int(len(ok)), n_validated=int(ok.sum()), rounds=int(o["round"].max()) + 1,
                   failure_reasons=dict(Counter(str(r) for r in o["reason"][~ok])),
                   seconds_synthesis=round(float(o["seconds_synthesis"]), 1),
                   seconds_judge=round(float(o["seconds_judge"]), 1), n_pieces=int(o["n_pieces"]),
                   energy_curve=[round(float(x), 3) for x in o["curve"][0, ::CURVE_EVERY]])
        if not ok.any():
            skipped.append(dict(rec, reason="no synthesised grasp held in all six directions"))
            continue
        if ok.sum() < min_validated:
            skipped.append(dict(rec, reason=f"{int(ok.sum())} validated grasps, fewer than the {min_validated} "
                                            "this dataset asks for"))
            continue
        idx = np.flatnonzero(ok)
        g = GraspBatch(torch.as_tensor(o["translation"][idx]), torch.as_tensor(o["rotation"][idx]),
                       torch.as_tensor(o["joints"][idx]), torch.as_tensor(o["scale"][idx]))
        records = [dict(energy={k: float(o[k][i]) for k in ENERGY_TERMS},
                        held=[bool(x) for x in o["held"][i]], penetration_m=float(o["penetration_m"][i]),
                        round=int(o["round"][i])) for i in idx]
        pieces = outcome_pieces(o)
        path = write_object(out, job.code, pieces)
        n_back = len(split_decomposed(path))
        if n_back != len(pieces):  # the judge must see the solid synthesis saw
            raise RuntimeError(f"{path}: wrote {len(pieces)} pieces, read back {n_back}")
        write_grasps(out, job.code, g, extra=records)
        objects.append(rec)
        splits.setdefault(job.split, []).append(job.code)
    # objects an earlier build of this folder wrote and this one does not: removed, so the
    # folder holds exactly what the manifest lists
    kept = {o["code"] for o in objects}
    for o in previous.get("objects", []):
        if o["code"] not in kept:
            (out / "dataset" / f"{o['code']}.npy").unlink(missing_ok=True)
            shutil.rmtree(out / "meshdata" / o["code"], ignore_errors=True)
    with gzip.open(out / "synthesis.csv.gz.tmp", "wt", compresslevel=9) as f:
        f.write(rows.getvalue())
    os.replace(out / "synthesis.csv.gz.tmp", out / "synthesis.csv.gz")
    manifest = dict(
        format="DexGraspNet layout (dataset/<code>.npy, meshdata/<code>/coacd/decomposed.obj)",
        command=command if command is not None else sys.argv,
        settings=settings.to_dict(), settings_digest=settings.digest(),
        git_commit=commit, work_started_at_commit=work_commit, versions=package_versions(),
        written=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        per_grasp_keys=dict(energy="every energy term at the final pose", held="six booleans, +x,-x,+y,-y,+z,-z",
                            penetration_m="deepest penetration at the start pose (judge's gate)",
                            round="synthesis round"),
        splits={k: sorted(v) for k, v in splits.items()}, objects=objects, skipped=skipped, **(extra or {}))
    tmp = out / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / MANIFEST)
    return manifest


def build_dataset(jobs: list[ObjectJob], out: str | Path, *, work: str | Path, settings: BuildSettings,
                  workers: int = 1, progress: bool = True, command: list[str] | None = None,
                  extra: dict | None = None, min_validated: int = 1) -> dict:
    """Synthesise (resumable, in ``work``) and write the dataset to ``out``; returns the manifest."""
    status = run_jobs(jobs, work, settings, workers=workers, progress=progress)
    return write_dataset(jobs, work, out, settings, status, command=command, extra=extra,
                         min_validated=min_validated)


def yield_by_kind(manifest: dict) -> list[dict]:
    """Per object kind (and split): objects, synthesised and validated hands, yield %,
    validated grasps per CPU-second (each object runs on one thread), median energy
    at the first round's end. Skipped objects with outcomes count too."""
    rows: dict[tuple[str, str], dict] = {}
    for o in manifest["objects"] + [s for s in manifest["skipped"] if "n_synthesized" in s]:
        r = rows.setdefault((o["kind"], o["split"]), dict(kind=o["kind"], split=o["split"], objects=0,
                                                          synthesized=0, validated=0, cpu_s=0.0, energy=[]))
        r["objects"] += 1
        r["synthesized"] += o["n_synthesized"]
        r["validated"] += o.get("n_validated", 0)
        r["cpu_s"] += o["seconds_synthesis"] + o["seconds_judge"]
        r["energy"].append(o["energy_curve"][-1])
    out = []
    for r in sorted(rows.values(), key=lambda r: (r["split"], r["kind"])):
        out.append(dict(kind=r["kind"], split=r["split"], objects=r["objects"], synthesized=r["synthesized"],
                        validated=r["validated"], yield_pct=round(100 * r["validated"] / max(r["synthesized"], 1), 1),
                        validated_per_cpu_s=round(r["validated"] / max(r["cpu_s"], 1e-9), 3),
                        final_energy_median=round(float(np.median(r["energy"])), 2)))
    return out
