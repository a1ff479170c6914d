"""``bench``: the command-line entry point of dgtr-bench.

Subcommands register in :data:`COMMANDS` (name -> (help, add_arguments, run)).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

from dgtr.errors import UsageError

__all__ = ["main", "build_parser"]


def _add_inspect(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", help="a DexGraspNet-layout folder (root/dataset/*.npy, root/meshdata/), "
                                "dexgraspnet:PATH, or mini (the bundled benchmark)")
    p.add_argument("--split", default=None,
                   help="only this split's objects (train or test for mini; needs a manifest.json with splits)")
    p.add_argument("--grasps", action="store_true",
                   help="also measure, per object, the median over its grasps of the maximum penetration "
                        "of object surface points into the hand (mm) and of the number of hand links "
                        "within 2 mm of the object")
    p.add_argument("--csv", action="store_true",
                   help="print the per-object table as CSV: object,n_grasps,scales (with --grasps also "
                        "pen_mm_median,contact_links_median)")
    p.add_argument("--points", type=positive_int, default=4096, help="object surface points for --grasps (default 4096)")


def _run_inspect(args: argparse.Namespace) -> int:
    from dgtr.data.specs import open_dataset
    from dgtr.data.inspection import inspect_dataset

    ds = open_dataset(args.path, split=args.split)
    progress = None
    if not args.csv and sys.stderr.isatty():
        from tqdm import tqdm

        progress = lambda xs: tqdm(xs, desc="objects", unit="obj", file=sys.stderr)  # noqa: E731
    reports = inspect_dataset(ds, grasps=args.grasps, n_points=args.points, progress=progress)
    if args.csv:
        w = csv.writer(sys.stdout, lineterminator="\n")
        head = ["object", "n_grasps", "scales"] + (["pen_mm_median", "contact_links_median"] if args.grasps else [])
        w.writerow(head)
        for r in reports:
            row = [r.code, r.n_grasps, " ".join(f"{s:g}" for s in r.scales)]
            if args.grasps:
                row += [_fmt(r.pen_mm_median, 3), _fmt(r.contact_links_median, 1)]
            w.writerow(row)
        return _inspect_verdict(reports)
    where = ds.name or f"{ds.root}" + (f" [{ds.split}]" if ds.split else "")
    print(f"{where}: {len(reports)} objects, {sum(r.n_grasps for r in reports)} grasps")
    head = f"{'object':<48} {'grasps':>6}  scales"
    if args.grasps:
        head += "  pen_mm_median  contact_links_median"
    print(head)
    for r in reports:
        line = f"{r.code:<48} {r.n_grasps:>6}  {','.join(f'{s:g}' for s in r.scales)}"
        if args.grasps:
            line += f"  {_fmt(r.pen_mm_median, 3):>13}  {_fmt(r.contact_links_median, 1):>20}"
        print(line)
    problems = [(r.code, p) for r in reports for p in r.problems]
    print(f"problems: {len(problems)}" if problems else "problems: none")
    for code, p in problems:
        print(f"  {code}: {p}")
    return _inspect_verdict(reports)


def _inspect_verdict(reports) -> int:
    """Exit 1 (with one line) when some object cannot be used at all."""
    from dgtr.errors import DataError

    bad = [r for r in reports if r.unusable]
    if bad:
        raise DataError(f"{len(bad)} of {len(reports)} objects unusable: "
                        + "; ".join(f"{r.code} ({r.unusable})" for r in bad[:3])[:600]
                        + (f"; and {len(bad) - 3} more" if len(bad) > 3 else ""))
    return 0


def _add_run(p: argparse.ArgumentParser) -> None:
    from dgtr.learning.registry import ENTRY_POINT_GROUP
    from dgtr.data.specs import DATASET_SPEC_HELP

    p.add_argument("--dataset", required=True, help=DATASET_SPEC_HELP)
    p.add_argument("--methods", required=True, metavar="[LABEL=]METHOD,...",
                   help="comma-separated methods: a registered name (gt, ...), an installed entry point of "
                        f"group {ENTRY_POINT_GROUP}, module:Class for any importable GraspMethod, or file:PATH "
                        "for grasps predicted elsewhere (a folder of <code>.npz, as OUT/predictions/<label>/; one "
                        ".npz with a code array; a DexGraspNet-layout folder; a CSV of code, scale and the 28 qpos "
                        "names: baselines/predictions.py). LABEL "
                        "(default: the name) names the method's rows and its --method-arg options; use two "
                        "labels to run one method twice with different options, e.g. dgtr,notta=dgtr")
    p.add_argument("--method-arg", dest="method_args", action="append", default=[], metavar="LABEL.KEY=VALUE",
                   help="an option of one method (repeatable), passed to its constructor: e.g. "
                        "dgtr.checkpoint=PATH, dgtr.device=cuda, dgtr.n_grasps=16, dgtr.tta=False. Values "
                        "are Python literals where they parse, strings otherwise")
    p.add_argument("--protocol", default="dexgraspnet", help="hold-test preset: dexgraspnet (default) or dexgraspbench")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one protocol parameter (repeatable), e.g. --set timestep=0.001")
    p.add_argument("--grasps-per-object", type=positive_int, default=None, metavar="K",
                   help="keep the first K grasps a method returns per (object, scale) (default: all)")
    p.add_argument("--max-objects", type=positive_int, default=None, metavar="N", help="the first N objects by code")
    p.add_argument("--objects", default=None, metavar="CODE,...|@FILE[:KEY]",
                   help="only these objects: comma-separated codes, or @FILE: a text file of codes (one per line) "
                        "or a JSON list; @FILE:KEY takes a JSON object's list, e.g. @runs/dgtr/split.json:val "
                        "(a training run's validation objects)")
    p.add_argument("--seed", type=seed_int, default=0,
                   help="seeds the observation point clouds and every method's sampling (default 0)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="simulation processes (default: all cores); with --executor ray and no --address, the "
                        "local Ray instance's CPUs")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="where the physics runs: local (a process pool, the default) or ray (Ray tasks; pip "
                        "install \"dgtr-bench[ray]\"); the same tables and resume either way; inference: see --inference")
    p.add_argument("--address", default=None,
                   help="with --executor ray: the cluster to join (e.g. auto, HOST:6379, ray://HOST:10001); "
                        "default: start a local Ray instance")
    p.add_argument("--inference", choices=["driver", "ray"], default="driver",
                   help="where the methods run: driver (this process, the default) or ray (with --executor ray: "
                        "each learned method in a Ray actor of its own; gt and file: stay here). The run's tables "
                        "and identity do not depend on it")
    p.add_argument("--inference-gpus", type=float, default=None, metavar="G",
                   help="with --inference ray: GPUs per method actor (default 1; 0.5 shares one; 0: a CPU actor). "
                        "Name the device too, e.g. --method-arg dgtr.device=cuda")
    p.add_argument("--batch-objects", type=positive_int, default=8, metavar="N",
                   help="objects whose observations go to a method in one predict call (default 8)")
    p.add_argument("--timing-objects", type=_non_negative_int, default=10, metavar="N",
                   help="time each method's inference at batch 1 on the first N objects (an extra, discarded "
                        "predict call each): summary.csv's t_inf_ms is their median (default 10; 0: none)")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder (summary.csv, grasps.csv, objects.csv, manifest.json, journal.jsonl). "
                        "Rerunning the same command on it resumes a killed or interrupted run (finished objects "
                        "are kept); a different command is refused unless --force")
    p.add_argument("--force", action="store_true",
                   help="if --out holds another command's run (or a malformed one), delete its files and start over")


def parse_objects(text: str | None) -> list[str] | None:
    """``--objects``: ``a,b`` / ``@codes.txt`` / ``@list.json`` / ``@split.json:val`` -> codes."""
    if text is None:
        return None
    if not text.startswith("@"):
        codes = [c.strip() for c in text.split(",") if c.strip()]
    else:
        path, _, key = text[1:].partition(":")
        body = Path(path).read_text()  # OSError -> exit 1, naming the file
        if path.endswith(".json"):
            try:
                doc = json.loads(body)
            except json.JSONDecodeError as e:
                raise UsageError(f"--objects {text}: not valid JSON ({e})") from None
            if key:
                if not isinstance(doc, dict) or key not in doc:
                    raise UsageError(f"--objects {text}: {path} has no key {key!r}")
                doc = doc[key]
            if not isinstance(doc, list) or not all(isinstance(c, str) for c in doc):
                raise UsageError(f"--objects {text}: expected a JSON list of object codes")
            codes = doc
        else:
            codes = [line.strip() for line in body.splitlines() if line.strip() and not line.startswith("#")]
    if not codes:
        raise UsageError(f"--objects {text}: no object codes")
    return codes


def _run_run(args: argparse.Namespace) -> int:
    from dgtr.learning.registry import parse_method_specs
    from bench.run import run_benchmark
    from bench.summary import SUMMARY_COLUMNS
    for name, v in (("--grasps-per-object", args.grasps_per_object), ("--max-objects", args.max_objects),
                    ("--workers", args.workers), ("--batch-objects", args.batch_objects)):
        if v is not None and v < 1:
            raise UsageError(f"{name}: expected a positive integer, got {v}")
    if args.inference_gpus is not None and args.inference != "ray":
        raise UsageError("--inference-gpus: only with --inference ray")
    methods = parse_method_specs(args.methods, args.method_args)
    args._resume_hint = f"finished objects are kept in {args.out}; rerun the same command to resume"
    rows = run_benchmark(dataset=args.dataset, methods=methods, protocol=args.protocol,
                         protocol_overrides=parse_overrides(args.overrides),
                         grasps_per_object=args.grasps_per_object, max_objects=args.max_objects,
                         objects=parse_objects(args.objects),
                         seed=args.seed, workers=args.workers, batch_objects=args.batch_objects, out=args.out,
                         force=args.force, progress=sys.stderr.isatty(), timing_objects=args.timing_objects,
                         executor=args.executor, address=args.address, inference=args.inference,
                         inference_gpus=1.0 if args.inference_gpus is None else args.inference_gpus)
    print(" | ".join(SUMMARY_COLUMNS))
    for r in rows:
        print(" | ".join(f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c]) for c in SUMMARY_COLUMNS))
    print(f"wrote {args.out}/summary.csv, summary.md, grasps.csv, objects.csv, manifest.json")
    return 0


def parse_overrides(items: list[str]) -> dict:
    """``["kp=1000", "cone=pyramidal"]`` -> ``{"kp": 1000, "cone": "pyramidal"}`` (``--set
    FIELD=VALUE``; values as :func:`dgtr.learning.registry.parse_value` reads them)."""
    from dgtr.learning.registry import parse_value

    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise UsageError(f"--set {item!r}: expected FIELD=VALUE")
        out[key] = parse_value(value)
    return out


def _add_validate_judge(p: argparse.ArgumentParser) -> None:
    from sim_eval.physics.protocol import PRESETS

    p.add_argument("--root", default="../shared/dexgraspnet_sample",
                   help="a DexGraspNet-layout folder of validated grasps (default ../shared/dexgraspnet_sample)")
    p.add_argument("--protocol", action="append", choices=sorted(PRESETS),
                   help="repeat for several (default: dexgraspnet)")
    p.add_argument("--workers", type=positive_int, default=os.cpu_count(), help="simulation processes (default: all cores)")
    p.add_argument("--max-per-object", type=positive_int, default=None, metavar="N",
                   help="judge N evenly spaced grasps per object (default: all)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="protocol override (repeatable), e.g. --set timestep=0.001")
    p.add_argument("--out", type=Path, default=Path("runs/physics_validation.json"),
                   help="JSON record (default runs/physics_validation.json)")


def _run_validate_judge(args: argparse.Namespace) -> int:
    import json

    from dgtr.data.dexgraspnet import DexGraspNetDataset
    from dgtr.provenance import git_commit, package_versions
    from sim_eval.physics.validate_shared import render, run_protocol

    ds = DexGraspNetDataset(args.root)
    overrides = parse_overrides(args.overrides)
    records = []
    for name in args.protocol or ["dexgraspnet"]:
        print(f"protocol {name} {overrides or ''}", flush=True)
        rec = run_protocol(ds, name, overrides, workers=args.workers, max_per_object=args.max_per_object,
                           log=lambda line: print(line, flush=True))
        records.append(rec)
        print(render(rec), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(git=git_commit(), versions=package_versions(), root=str(args.root),
                max_per_object=args.max_per_object, cpu_count=os.cpu_count())
    args.out.write_text(json.dumps(dict(meta=meta, records=records), indent=1, default=str))
    print(f"wrote {args.out}")
    return 0


def _add_fixture(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, help="folder to write (DexGraspNet layout)")
    p.add_argument("--grasps-per-object", type=positive_int, default=16)
    p.add_argument("--seed", type=seed_int, default=0)


def _run_fixture(args: argparse.Namespace) -> int:
    from dgtr.data.fixture import make_fixture

    make_fixture(args.out, grasps_per_object=args.grasps_per_object, seed=args.seed)
    print(f"wrote fixture dataset to {args.out}")
    return 0


def _add_synth_options(p: argparse.ArgumentParser, *, defaults, work_help: str, full=None) -> None:
    """Synthesis options; unset ones take ``defaults`` (or, with ``--full``, ``full``)."""
    s = defaults

    def d(name, value):
        alt = "" if full is None else f"; with --full {value(full)}"
        return f"(default {value(s)}{alt})"

    p.add_argument("--work", type=Path, default=None,
                   help=f"folder for per-object results (resumable: rerun the same command to continue; "
                        f"default: {work_help})")
    p.add_argument("--workers", type=positive_int, default=1, help="processes, one object each (default 1)")
    p.add_argument("--hands", type=positive_int, default=None,
                   help=f"hands per round {d('hands', lambda b: b.hands_per_round)}")
    p.add_argument("--rounds", type=positive_int, default=None,
                   help=f"most rounds per object {d('rounds', lambda b: b.max_rounds)}")
    p.add_argument("--target", type=positive_int, default=None,
                   help=f"stop an object once this many grasps held in all six directions "
                        f"{d('target', lambda b: b.target)}")
    p.add_argument("--steps", type=positive_int, default=None,
                   help=f"optimiser steps {d('steps', lambda b: b.synthesis.n_steps)}")
    p.add_argument("--seed", type=seed_int, default=None, help=f"{d('seed', lambda b: b.seed)}")


def _settings(args, base):
    import dataclasses

    for name in ("workers", "hands", "rounds", "target", "steps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise UsageError(f"--{name}: expected a positive integer, got {getattr(args, name)}")

    def pick(name, value):
        return value if getattr(args, name) is None else getattr(args, name)

    return dataclasses.replace(base, synthesis=dataclasses.replace(base.synthesis,
                                                                   n_steps=pick("steps", base.synthesis.n_steps)),
                               hands_per_round=pick("hands", base.hands_per_round),
                               max_rounds=pick("rounds", base.max_rounds), target=pick("target", base.target),
                               seed=pick("seed", base.seed))


def _report(manifest: dict, out: Path) -> int:
    """Print what a build produced; a build that produced no object is an error (exit 1)."""
    from collections import Counter

    from dgtr.errors import DataError

    n_syn = sum(o["n_synthesized"] for o in manifest["objects"]) + sum(o.get("n_synthesized", 0)
                                                                        for o in manifest["skipped"])
    n_val = sum(o["n_validated"] for o in manifest["objects"])
    for o in manifest["skipped"]:
        print(f"  skipped {o['code']}: {o['reason']}")
    if not manifest["objects"]:
        why = Counter(str(o["reason"]).split(":")[0].split("(")[0].strip() for o in manifest["skipped"])
        n_held = sum(o.get("n_validated", 0) for o in manifest["skipped"])
        raise DataError(f"{out}: nothing produced -- all {len(manifest['skipped'])} objects were skipped ("
                        + "; ".join(f"{n}x {r}" for r, n in why.most_common()) + f"); {n_syn} grasps synthesised, "
                        f"{n_held or 'none'} validated (details above and in the manifest)")
    print(f"wrote {out}: {len(manifest['objects'])} objects, {n_val} validated grasps of {n_syn} synthesised")
    return 0


def _add_synth(p: argparse.ArgumentParser) -> None:
    from dgtr.synthesis.pipeline import BuildSettings

    p.add_argument("sources", nargs="+",
                   help="mesh files (OBJ/STL/PLY), folders of them, or procedural:<kind>:<seed>")
    p.add_argument("--scale", type=object_scale, default=0.1, help="DexGraspNet object scale (default 0.1)")
    p.add_argument("--out", type=Path, required=True, help="dataset folder to write (DexGraspNet layout)")
    _add_synth_options(p, defaults=BuildSettings(), work_help="OUT-work beside OUT")


def _run_synth(args: argparse.Namespace) -> int:
    import re

    from dgtr.synthesis.build import build_dataset
    from dgtr.synthesis.pipeline import BuildSettings, ObjectJob

    settings = _settings(args, BuildSettings())
    sources: list[str] = []
    for s in args.sources:
        path = Path(s)
        if path.is_dir():
            found = sorted(f for f in path.iterdir() if f.suffix.lower() in (".obj", ".stl", ".ply"))
            if not found:
                raise FileNotFoundError(f"{path}: no .obj/.stl/.ply files")
            sources += [f"file:{f}" for f in found]
        elif s.startswith("procedural:"):
            sources.append(s)
        elif path.is_file():
            sources.append(f"file:{path}")
        else:
            raise FileNotFoundError(f"{s}: no such mesh file or folder (or procedural:<kind>:<seed>)")
    jobs = []
    for src in sources:
        stem = Path(src.partition(":")[2]).stem if src.startswith("file:") else src.replace(":", "-").replace("procedural-", "proc-")
        jobs.append(ObjectJob(re.sub(r"[^A-Za-z0-9_-]", "_", stem), src, args.scale))
    work = args.work or args.out.parent / f"{args.out.name}-work"
    manifest = build_dataset(jobs, args.out, work=work, settings=settings, workers=args.workers,
                             progress=sys.stderr.isatty())
    return _report(manifest, args.out)


def _add_build_mini(p: argparse.ArgumentParser) -> None:
    from dgtr.data.mini import MINI_ROOT
    from dgtr.synthesis.mini import MINI_SETTINGS

    p.add_argument("--out", type=Path, default=None,
                   help=f"where to write (default {MINI_ROOT}; with --full dgtr/data/mini_full)")
    from dgtr.synthesis.mini import FULL_SETTINGS

    _add_synth_options(p, defaults=MINI_SETTINGS, full=FULL_SETTINGS,
                       work_help="runs/mini-work under the current folder; with --full runs/mini-full-work")
    p.add_argument("--max-objects", type=positive_int, default=None,
                   help="only the first N objects of the list (a trial run; needs --out elsewhere)")
    p.add_argument("--full", action="store_true",
                   help="build the bigger training split's 248 extra objects instead (mini:train-full = mini:train + "
                        "these), into dgtr/data/mini_full (work folder runs/mini-full-work), with its own settings "
                        "(3 rounds, target 40, coacd capped at 16 pieces); the test split is not touched")


def _run_build_mini(args: argparse.Namespace) -> int:
    if args.full:
        return _run_build_full(args)
    from dgtr.synthesis.build import build_dataset
    from dgtr.data.mini import MINI_ROOT
    from dgtr.synthesis.mini import MINI_SETTINGS, mini_jobs

    if args.out is None:
        args.out = MINI_ROOT
    settings = _settings(args, MINI_SETTINGS)
    if args.max_objects is not None and args.max_objects < 1:
        raise UsageError(f"--max-objects: expected a positive integer, got {args.max_objects}")
    if args.out.resolve() == MINI_ROOT.resolve() and (args.max_objects is not None or settings != MINI_SETTINGS):
        raise UsageError("a trial build (--max-objects or settings other than the bundled ones) would overwrite "
                         f"the bundled benchmark in {MINI_ROOT}: pass --out to write elsewhere")
    try:
        jobs = mini_jobs()[: args.max_objects]
    except ImportError as e:
        raise ImportError(f"{e} -- the mini benchmark's 6 household test meshes come from pybullet_data") from None
    work = args.work or Path("runs") / "mini-work"
    manifest = build_dataset(jobs, args.out, work=work, settings=settings, workers=args.workers,
                             progress=sys.stderr.isatty(), extra=dict(name="dgtr-bench mini benchmark"))
    return _report(manifest, args.out)


def _run_build_full(args: argparse.Namespace) -> int:
    from dgtr.data.mini import FULL_MIN_VALIDATED, FULL_ROOT
    from dgtr.synthesis.build import build_dataset
    from dgtr.synthesis.mini import FULL_SETTINGS, full_jobs

    out = args.out or FULL_ROOT
    settings = _settings(args, FULL_SETTINGS)
    if out.resolve() == FULL_ROOT.resolve() and (args.max_objects is not None or settings != FULL_SETTINGS):
        raise UsageError("a trial build (--max-objects or settings other than the bundled ones) would overwrite "
                         f"the bundled split in {FULL_ROOT}: pass --out to write elsewhere")
    jobs = full_jobs()[: args.max_objects]
    work = args.work or Path("runs") / "mini-full-work"
    manifest = build_dataset(jobs, out, work=work, settings=settings, workers=args.workers,
                             progress=sys.stderr.isatty(), min_validated=FULL_MIN_VALIDATED,
                             extra=dict(name="dgtr-bench mini benchmark, the extra objects of mini:train-full",
                                        joins="mini:train"))
    return _report(manifest, out)


def _add_perf(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", nargs="?", default="all", choices=["all", "synth", "steps", "judge", "latency"],
                   help="all (the default): the suite's figures in one run, as ratios (bench/perf.py: the judge's "
                        "CPU time by stage, judge vs bare mj_step, end-to-end CPU-s per grasp of bench run --methods "
                        "gt with 1 and 2 workers, DGTR vs the 16-pass UniDexGrasp at batch 1; about 10 minutes on 2 cores, "
                        "twice that with --baseline); "
                        "synth: where grasp-synthesis time goes; steps: validated yield and throughput "
                        "against the optimiser's step count (--steps, --objects); judge: hold-test time per "
                        "grasp, bare mj_step cost and 1- vs 2-worker throughput on --root; latency: each of "
                        "--methods' predict time at batch 1 (one observation of --dataset), median of --repeats")
    p.add_argument("--methods", default="dgtr", metavar="[LABEL=]METHOD,...",
                   help="latency: the methods, as in bench run (default dgtr)")
    p.add_argument("--method-arg", dest="method_args", action="append", default=[], metavar="LABEL.KEY=VALUE",
                   help="latency: an option of one method (repeatable), as in bench run")
    p.add_argument("--dataset", default="mini:test", help="latency: the dataset whose first object is timed")
    p.add_argument("--repeats", type=positive_int, default=20, help="latency: timed calls per method (default 20)")
    p.add_argument("--points", type=positive_int, default=4096,
                   help="latency: the observation's points (default 4096 as in bench run; 1024, the CPU networks' "
                        "input, times the networks without the farthest-point reduction)")
    p.add_argument("--root", default="../shared/dexgraspnet_sample",
                   help="judge: a DexGraspNet-layout dataset spec (default ../shared/dexgraspnet_sample)")
    p.add_argument("--n", type=positive_int, default=None,
                   help="judge: grasps per object (default 10); all: grasps per object for the stage breakdown "
                        "and per (object, scale) for the end-to-end run (default 40)")
    p.add_argument("--steps", default="300,600,1200", help="steps: comma-separated step counts")
    p.add_argument("--objects", default="procedural:box:7,procedural:mug:7,procedural:torus:7",
                   help="steps: comma-separated mesh sources")
    p.add_argument("--weights", choices=["default", "dexgraspnet"], default="default",
                   help="steps: energy weights (dexgraspnet: DexGraspNet's, without E_hpen)")
    p.add_argument("--csv", type=Path, default=None, help="steps: also write the table here")
    p.add_argument("--object", default="procedural:mug:0", help="mesh source (default procedural:mug:0)")
    p.add_argument("--scale", type=object_scale, default=0.1)
    p.add_argument("--hands", type=positive_int, default=64)
    p.add_argument("--manifest", type=Path, default=None,
                   help="also report validated grasps per CPU-second of a built dataset (its manifest.json)")
    p.add_argument("--throughput", default="procedural:box:7,procedural:mug:7,procedural:torus:7",
                   help="synth: mesh sources whose end-to-end validated grasps per CPU-second (one round of "
                        "--hands hands, mini settings, synthesis + judge, on the CPU) are measured after the step "
                        "profile, about a minute each; '' skips it")
    p.add_argument("--baseline", default=None, metavar="REV",
                   help="all, synth, judge: also measure git revision REV (a temporary worktree), "
                        "alternating with this tree object by object, and print the ratio")


def _run_perf(args: argparse.Namespace) -> int:
    import json

    import torch

    from dgtr.synthesis.step_profile import profile_synthesis

    torch.set_num_threads(1)
    if args.what == "all":
        return _run_perf_all(args)
    if args.what == "latency":
        return _run_latency(args)
    if args.what == "steps":
        return _run_steps_study(args)
    if args.what == "judge":
        return _run_judge_timing(args)
    r = profile_synthesis(args.object, scale=args.scale, n_hands=args.hands)
    print(f"{args.object} at scale {args.scale}: {r.pop('pieces')} convex pieces, {r.pop('hands')} hands, "
          f"one thread")
    for k, v in r.items():
        print(f"  {k:<55} {1000 * v:9.1f} ms")
    if args.manifest:
        from dgtr.synthesis.build import yield_by_kind

        m = json.loads(args.manifest.read_text())
        rows = yield_by_kind(m)
        cols = list(rows[0]) if rows else []
        print(" | ".join(cols))
        for row in rows:
            print(" | ".join(str(row[c]) for c in cols))
        objs = m["objects"] + [o for o in m["skipped"] if "n_synthesized" in o]
        sec = sum(o["seconds_synthesis"] + o["seconds_judge"] for o in objs)
        val = sum(o.get("n_validated", 0) for o in objs)
        syn = sum(o["n_synthesized"] for o in objs)
        print(f"{args.manifest}: {val} validated of {syn} synthesised in {sec:.0f} CPU-s (one thread per "
              f"object): {val / sec:.3f} validated grasps per CPU-second")
    sources = [s for s in args.throughput.split(",") if s]
    if args.baseline and not sources:
        raise UsageError("--baseline compares end-to-end throughput: give --throughput SOURCES too")
    if sources:
        _print_throughput(sources, args)
    return 0


def _run_latency(args: argparse.Namespace) -> int:
    from dgtr.learning.registry import parse_method_specs
    from bench.latency import method_latency

    rows = method_latency(args.dataset, parse_method_specs(args.methods, args.method_args), repeats=args.repeats,
                          points=args.points)
    print(f"predict() at batch 1 on {rows[0]['object']} ({args.dataset}, {args.points} points), one CPU thread, "
          f"{args.repeats} calls each:")
    print("method | grasps | median ms | p10 ms | p90 ms")
    for r in rows:
        print(f"{r['label']} | {r['n_grasps']} | {r['median_ms']:.1f} | {r['p10_ms']:.1f} | {r['p90_ms']:.1f}")
    return 0


def _print_throughput(sources: list[str], args: argparse.Namespace) -> None:
    from dgtr.synthesis.step_profile import throughput

    print(f"end to end, {args.hands} hands per object at scale {args.scale}, one thread:")
    print("object | code | hands | validated | synthesis_s | judge_s | validated_per_cpu_s")

    def show(r):
        print(f"{r['object']} | {r['code']} | {r['hands']} | {r['validated']} | {r['seconds_synthesis']:.1f} | "
              f"{r['seconds_judge']:.1f} | {r['validated_per_cpu_s']:.3f}", flush=True)

    rows = throughput(sources, scale=args.scale, hands=args.hands, baseline=args.baseline, progress=show)
    total = {}
    for r in rows:
        t = total.setdefault(r["code"], [0, 0.0])
        t[0] += r["validated"]
        t[1] += r["seconds_synthesis"] + r["seconds_judge"]
    for code, (v, sec) in total.items():
        print(f"total {code}: {v} validated in {sec:.0f} CPU-s = {v / sec:.3f} validated grasps per CPU-second")
    if args.baseline:
        cur, base = total["current"], total[args.baseline]
        if base[0] == 0:
            print(f"ratio current / {args.baseline}: undefined ({args.baseline} validated no grasp; use more --hands)")
        else:
            print(f"ratio current / {args.baseline}: {(cur[0] / cur[1]) / (base[0] / base[1]):.2f}x validated "
                  "grasps per CPU-second")


def _run_steps_study(args: argparse.Namespace) -> int:
    from dgtr.synthesis.step_profile import steps_study

    steps = [int(x) for x in args.steps.split(",")]
    from dgtr.synthesis.energy import DEXGRASPNET_WEIGHTS

    weights = DEXGRASPNET_WEIGHTS if args.weights == "dexgraspnet" else None
    rows = steps_study([s for s in args.objects.split(",") if s], steps, scale=args.scale, n_hands=args.hands,
                       weights=weights)
    cols = list(rows[0])
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with args.csv.open("w", newline="") as f:
            w = csv.DictWriter(f, cols)
            w.writeheader()
            w.writerows(rows)
    return 0


def _run_judge_timing(args: argparse.Namespace) -> int:
    from dgtr.data.specs import open_dataset
    from sim_eval.physics.timing import judge_breakdown, judge_timing

    n = args.n or 10
    _print_breakdown(judge_breakdown(args.root, n=n, baseline=args.baseline), n, args.root)
    r = judge_timing(open_dataset(args.root), n=n)
    _print_bare_step(r)
    for workers, gps in r["grasps_per_s"].items():
        print(f"throughput, {workers} worker(s): {gps:.2f} grasps/s")
    return 0


def _print_breakdown(rows: dict, n: int, root) -> None:
    from sim_eval.physics.timing import STAGES

    names = list(rows)
    print(f"CPU-seconds per grasp by stage, one thread, {n} grasps per object of {root}:")
    print("stage | " + " | ".join(names) + (f" | ratio {names[1]} / current" if len(names) > 1 else ""))
    for k in (*STAGES, "total"):
        vals = [rows[name][k] for name in names]
        ratio = f" | {vals[1] / vals[0]:.2f}x" if len(vals) > 1 and vals[0] > 0 else ""
        print(f"{k} | " + " | ".join(f"{v:.4f}" for v in vals) + ratio)
    print("held in all six: " + ", ".join(f"{name} {rows[name]['held_all']} of {rows[name]['n']}" for name in names))


def _print_bare_step(r: dict) -> float:
    import numpy as np

    us = np.asarray(r["mj_step_us"])
    full = us.mean() * r["full_grasp_steps"] / 1e6
    print(f"simulation only, one core: {r['sim_s_per_grasp']:.3f} s per grasp ({r['n_simulated']} grasps); bare "
          f"mj_step {us.mean():.0f} us x {r['full_grasp_steps']} steps = {full:.3f} s per full-length grasp: "
          f"the judge's simulation costs {r['sim_s_per_grasp'] / full:.2f}x a bare full-length one")
    return full


def _run_perf_all(args: argparse.Namespace) -> int:
    from dgtr.learning.registry import parse_method_specs
    from bench.latency import method_latency
    from bench.perf import end_to_end
    from dgtr.data.specs import absolute_spec, open_dataset
    from sim_eval.physics.timing import judge_breakdown, judge_timing

    n, root = args.n or 40, absolute_spec(args.root)
    say = lambda line: print(line, flush=True)  # noqa: E731
    say(f"bench perf: {root}, {n} grasps per object; CPU-seconds on one thread unless said otherwise")
    say("")
    rows = judge_breakdown(root, n=n, baseline=args.baseline)
    _print_breakdown(rows, n, args.root)
    cur = rows["current"]
    say(f"metrics per grasp (Q1 + diversity): {cur['q1'] + cur['diversity']:.4f} CPU-s, "
        f"{(cur['q1'] + cur['diversity']) / cur['total']:.0%} of the judge")
    say("")
    full = _print_bare_step(judge_timing(open_dataset(root), n=n, throughput=False))
    say(f"judge end to end per grasp (all stages) vs a bare full-length simulation: {cur['total'] / full:.2f}x")
    say("")
    e2e = end_to_end(root, n=n, baseline=args.baseline)
    say(f"end to end, bench run --methods gt --grasps-per-object {n} on {args.root} (driver + workers, metrics "
        "included):")
    say("tree | workers | grasps | wall s | CPU-s per grasp | grasps per s")
    for name, by_w in e2e.items():
        for w, r in by_w.items():
            say(f"{name} | {w} | {r['n']} | {r['wall']:.1f} | {r['cpu'] / r['n']:.4f} | {r['n'] / r['wall']:.2f}")
    for name, by_w in e2e.items():
        if 1 in by_w and 2 in by_w:
            say(f"{name}: 2 workers give {by_w[1]['wall'] / by_w[2]['wall']:.2f}x the throughput of 1")
    if args.baseline:
        c, b = e2e["current"][1], e2e[args.baseline][1]
        say(f"CPU-s per grasp, {args.baseline} / current: {(b['cpu'] / b['n']) / (c['cpu'] / c['n']):.2f}x")
    say("")
    specs = parse_method_specs("dgtr,unidexgrasp16=unidexgrasp",
                               ["dgtr.tta=False", "unidexgrasp16.passes=16", "unidexgrasp16.tta=False"])
    lat = {r["label"]: r for r in method_latency("mini:test", specs, repeats=5, warmup=1)}
    d, u = lat["dgtr"], lat["unidexgrasp16"]
    say(f"inference at batch 1 ({d['object']} of mini:test, 4,096 points, median of 5): DGTR one pass "
        f"{d['median_ms']:.0f} ms for {d['n_grasps']} grasps, UniDexGrasp 16 passes {u['median_ms']:.0f} ms for "
        f"{u['n_grasps']}: DGTR {u['median_ms'] / d['median_ms']:.1f}x faster (both without test-time adaptation)")
    return 0


def _add_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("method", metavar="METHOD",
                   help="what to train: a registered method with a training recipe (dgtr: the three DSMT stages; "
                        "ddg, grasptta, unidexgrasp, scenediffuser), or a component one of them declares "
                        "(contactnet: shared by grasptta and unidexgrasp); every one through the same trainer")
    p.add_argument("--config", type=Path, default=None,
                   help="a TOML file with [model], [train], [loss] sections (default: the method's built-in "
                        "defaults); dumped to OUT/config.toml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value (repeatable), e.g. --set train.batch_size=8")
    p.add_argument("--out", type=Path, required=True,
                   help="run folder: config.toml, losses.csv, checkpoints/, model/ (the final weights). Rerunning "
                        "the same command resumes from the last checkpoint")


def _run_train(args: argparse.Namespace) -> int:
    from dgtr.learning.config import read_toml
    from dgtr.learning.registry import get_recipe
    from dgtr.learning.trainer import Trainer

    recipe = get_recipe(args.method)
    cfg = recipe.config_from_dict(read_toml(args.config), where=str(args.config)) if args.config \
        else recipe.default_config()
    cfg = cfg.override(args.overrides)
    args._resume_hint = f"checkpoints are kept in {args.out}; rerun the same command to resume"
    trainer = Trainer(recipe, cfg, args.out, progress=sys.stderr.isatty(),
                      log=lambda line: print(line, file=sys.stderr, flush=True))
    model = trainer.run()
    if trainer.rank == 0:
        print(f"wrote {model} (config {args.out / 'config.toml'}, losses {args.out / 'losses.csv'}; "
              f"{trainer.seconds:.0f} s of training)")
    if trainer.world > 1:
        import torch.distributed

        torch.distributed.destroy_process_group()
    return 0


def _add_ship(p: argparse.ArgumentParser) -> None:
    p.add_argument("method", metavar="METHOD", help="the trained method (a name bench train takes)")
    p.add_argument("run", type=Path, help="a bench train folder (its model/ holds the final weights)")
    p.add_argument("--out", type=Path, required=True,
                   help="the checkpoint folder to write (config.json, float16 weights.pt, config.toml, losses.csv, "
                        "split.json)")
    p.add_argument("--step", default=None, metavar="N|best",
                   help="ship the run's saved checkpoint at step N instead of its final weights; best: the step "
                        "with the lowest validation loss in its losses.csv (the step count chosen on validation)")


def _run_ship(args: argparse.Namespace) -> int:
    from dgtr.learning.registry import get_recipe
    from dgtr.learning.ship import ship

    step = args.step
    if step not in (None, "best"):
        step = positive_int(step)
    print(f"wrote {ship(args.run, args.out, method=get_recipe(args.method).name, step=step)}")
    return 0


def _fmt(x, nd: int) -> str:
    return "" if x is None else f"{x:.{nd}f}"


def _add_leaderboard(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="finished bench run folders")
    p.add_argument("--export", type=Path, required=True, metavar="CSV",
                   help="write the ranked table here (columns: bench/leaderboard.py LEADERBOARD_COLUMNS)")
    p.add_argument("--md", type=Path, default=None, help="also write it as Markdown (the paper's Table 1 layout)")
    p.add_argument("--allow-mixed", action="store_true",
                   help="merge runs of different datasets, splits, objects or protocols (refused otherwise); each "
                        "row keeps its own dataset, split and protocol columns")


def _run_leaderboard(args: argparse.Namespace) -> int:
    from bench.leaderboard import leaderboard, write_leaderboard

    board = leaderboard(args.runs, allow_mixed=args.allow_mixed)
    write_leaderboard(board, args.export, args.md)
    for r in board.to_dict("records"):
        print(f"{r['rank']:>3}. {r['method']:<24} success_any {_fmt(r['success_any'], 2):>6}  q1 {_fmt(r['q1'], 4)}  "
              f"({r['dataset']}, {r['n_objects']} objects)")
    print(f"wrote {args.export}" + (f" and {args.md}" if args.md else ""))
    return 0


def _add_check(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, metavar="RUN_DIR", help="a finished bench run folder")
    p.add_argument("--reference", type=Path, required=True, metavar="DIR",
                   help="the reference run folder to compare with, e.g. results/reference/ci")
    p.add_argument("--tolerances", type=Path, default=None, metavar="FILE",
                   help="TOML with a [tolerances] table, metric = absolute tolerance; metrics without one are "
                        "not checked (default: results/reference/tolerances.toml)")


def _run_check(args: argparse.Namespace) -> int:
    from bench.leaderboard import check, read_tolerances
    from dgtr.errors import EXIT_DATA

    result = check(args.run, args.reference, read_tolerances(args.tolerances))
    for note in result.notes:
        print(f"note: {note}")
    if result.ok:
        print(f"no regression: {args.run} vs {args.reference} ({result.checked} metric values within tolerance)")
        return 0
    print(f"REGRESSION: {args.run} vs {args.reference}, {len(result.failures)} failure(s):")
    for line in result.failures:
        print(f"  {line}")
    return EXIT_DATA


COMMANDS = {
    "inspect": ("show what a dataset folder holds: objects, grasps, scales, problems", _add_inspect, _run_inspect),
    "run": ("evaluate methods on a dataset: MuJoCo six-direction test, Q1, Pen, diversity", _add_run, _run_run),
    "train": ("train a learned method (dgtr: the three DSMT stages; a baseline: baselines/training.py; resumable)", _add_train, _run_train),
    "ship": ("write a shippable checkpoint (float16 weights, config, loss log) from a bench train folder",
             _add_ship, _run_ship),
    "synth": ("synthesise grasps for meshes (DexGraspNet energy + optimiser), keep those that pass the "
              "six-direction test; writes a DexGraspNet-layout dataset", _add_synth, _run_synth),
    "perf": ("the suite's performance figures in one run (the default), or where time goes (synth: one "
             "optimiser step by energy term; steps: yield against step count; judge: the hold test)",
             _add_perf, _run_perf),
    "build-mini": ("rebuild the bundled mini benchmark (80 objects; resumable)", _add_build_mini, _run_build_mini),
    "validate-judge": ("validate the hold test on Isaac-Gym-validated grasps against three negative controls "
                       "(palm away, open hand, other object)", _add_validate_judge, _run_validate_judge),
    "leaderboard": ("merge finished runs into one ranked table (CSV, optional Markdown); refuses runs that "
                    "are not comparable", _add_leaderboard, _run_leaderboard),
    "check": ("compare a run with a reference run, metric by metric, with per-metric tolerances; exit 1 on a "
              "regression", _add_check, _run_check),
    "fixture": ("write a tiny DexGraspNet-layout demo dataset (3 primitives; not a benchmark)", _add_fixture,
                _run_fixture),
}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``bench run: error: ... (see bench run --help)``), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def _bounded_int(text: str, low: int, high: int | None, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = None
    if v is None or v < low or (high is not None and v >= high):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def _non_negative_int(text: str) -> int:
    return _bounded_int(text, 0, None, "a non-negative integer")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _bounded_int(text, 1, None, "a positive integer")


def seed_int(text: str) -> int:
    """argparse type: a seed, 0 <= seed < 2**32."""
    return _bounded_int(text, 0, 2 ** 32, "an integer seed in [0, 2**32)")


def object_scale(text: str) -> float:
    """argparse type: an object scale in ``[MIN_SCALE, MAX_SCALE]`` (dgtr.grasp)."""
    from dgtr.grasp import MAX_SCALE, MIN_SCALE

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not MIN_SCALE <= v <= MAX_SCALE:  # also refuses nan
        raise argparse.ArgumentTypeError(f"expected an object scale in [{MIN_SCALE:g}, {MAX_SCALE:g}], got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    debug_help = "on an error, show the full Python traceback instead of one line"
    common = argparse.ArgumentParser(add_help=False)  # --debug after the subcommand too
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    parser = _Parser(
        prog="bench",
        description="dgtr-bench: physics-validated benchmark for dexterous grasp generation "
                    "(DGTR, baselines, MuJoCo judge).",
        epilog=EXIT_CODES_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true", help=debug_help)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (help_, add, run) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_, parents=[common], epilog=EXIT_CODES_HELP,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        add(p)
        p.set_defaults(_run=run)
    return parser


EXIT_CODES_HELP = """exit codes:
  0    success
  1    bad data or a failed run: a file, dataset, mesh, checkpoint, method output or run
       folder that cannot be used, an operating-system error (missing file, permission
       denied, disk full), or a regression found by `bench check`
  2    bad usage: an unknown option, a value out of range, an --out folder that holds
       another command's run
  3    internal error (a bug: please report it with the --debug traceback)
  130  interrupted (Ctrl-C); `bench run` resumes when the same command is rerun
errors are one line on stderr; --debug shows the traceback"""


def _os_error_line(e: OSError) -> str:
    where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
    what = e.strerror or str(e) or type(e).__name__
    return f"{where}: {what}" if where else what


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; returns the exit code (see :data:`EXIT_CODES_HELP`)."""
    from dgtr.errors import EXIT_DATA, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_USAGE, BenchError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_USAGE
    prefix = f"bench {args.command}"
    try:
        return args._run(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prefix}: interrupted" + (f"; {getattr(args, '_resume_hint')}" if getattr(args, "_resume_hint", None)
                                          else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    except BenchError as e:
        if args.debug:
            raise
        print(f"{prefix}: error: {e}", file=sys.stderr)
        return e.exit_code
    except OSError as e:
        if args.debug:
            raise
        print(f"{prefix}: error: {_os_error_line(e)}", file=sys.stderr)
        return EXIT_DATA
    except (ValueError, KeyError, TypeError, ImportError) as e:
        # library checks that predate dgtr.errors: still one line, as bad data
        if args.debug:
            raise
        msg = " ".join((e.args[0] if isinstance(e, KeyError) and e.args else str(e)).__str__().split())
        print(f"{prefix}: error: {msg or type(e).__name__}", file=sys.stderr)
        return EXIT_DATA
    except Exception as e:  # a bug: say so in one line, keep the traceback for --debug
        if args.debug:
            raise
        print(f"{prefix}: internal error: {type(e).__name__}: {' '.join(str(e).split())} "
              "(rerun with --debug for the traceback, and please report it)", file=sys.stderr)
        return EXIT_INTERNAL
