"""``bench run``: evaluate methods on a dataset (the harness itself is :mod:`bench.run`)."""
from __future__ import annotations

import argparse
import sys

from bench.arguments import non_negative_int, output_path, parse_objects, parse_overrides, positive_int, seed_int
from dgtr.errors import UsageError

NAME = "run"
HELP = "evaluate methods on a dataset: MuJoCo six-direction test, Q1, Pen, diversity"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from dgtr.learning.registry import ENTRY_POINT_GROUP
    from dgtr.data.specs import DATASET_SPEC_HELP

    p.add_argument("--dataset", required=True, help=DATASET_SPEC_HELP)
    p.add_argument("--methods", required=True, metavar="[LABEL=]METHOD,...",
                   help="comma-separated methods: a registered name (gt, ...), an installed entry point of "
                        f"group {ENTRY_POINT_GROUP}, module:Class for any importable GraspMethod, or file:PATH "
                        "for grasps predicted elsewhere (a folder of <code>.npz, as OUT/predictions/<label>/; one "
                        ".npz with a code array; a DexGraspNet-layout folder; a CSV of code, scale and the 28 qpos "
                        "names: baselines/predictions.py; the first 16 per (object, scale), as the learned methods "
                        "predict, unless LABEL.n_grasps is given), or a judge canary: control:palm-offset[=M] "
                        "(the dataset's own grasps with the palm moved M metres, default 0.05, back along its "
                        "approach axis), control:open-hand (the hand opened flat), control:other-object (another "
                        "object's grasps at this one); a sound judge gives each about 0%% held (success_all; "
                        "validate-judge: <= 2%%), so a canary that holds means a judge gone soft "
                        "(bench/controls.py). LABEL "
                        "(default: the name; control-palm-offset etc. for the canaries) names the method's rows "
                        "and its --method-arg options; use two "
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
    p.add_argument("--timing-objects", type=non_negative_int, default=10, metavar="N",
                   help="time each method's inference at batch 1 on the first N objects (an extra, discarded "
                        "predict call each): summary.csv's t_inf_ms is their median (default 10; 0: none)")
    p.add_argument("--bootstrap", type=non_negative_int, default=0, metavar="N",
                   help="add 95%% bootstrap-over-objects intervals (N replicates, seeded by --seed) of success_any, "
                        "success_all, eta_np, eta_tb, q1 and delta_t to summary.csv (<metric>_lo, <metric>_hi) and "
                        "summary.md (default 0: none). On a finished run: from its tables, no simulation")
    p.add_argument("--margin", action="store_true",
                   help="also measure each grasp's stability margin: per direction, the largest load (in multiples "
                        "of the protocol's, i.e. of the object's weight for dexgraspnet) it resists, by bisection in "
                        "the simulator up to 64x, within 10%%, from the same settled state "
                        "(sim_eval/physics/margin.py). Writes grasps.csv's margin_g (the minimum over directions) "
                        "and margin_g_<dir>, summary.csv's margin_g_median and margin_auc; without it those columns "
                        "are empty. Costs about 10x the judge's simulation time")
    p.add_argument("--out", type=output_path, required=True,
                   help="output folder (summary.csv, grasps.csv, objects.csv, manifest.json, journal.jsonl). "
                        "Rerunning the same command on it resumes a killed or interrupted run (finished objects "
                        "are kept); a different command is refused unless --force")
    p.add_argument("--force", action="store_true",
                   help="if --out holds another command's run (or a malformed one), delete its files and start over")


def run(args: argparse.Namespace) -> int:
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
                         inference_gpus=1.0 if args.inference_gpus is None else args.inference_gpus,
                         bootstrap=args.bootstrap, margin=args.margin)
    print(" | ".join(SUMMARY_COLUMNS))
    for r in rows:
        print(" | ".join(f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c]) for c in SUMMARY_COLUMNS))
    print(f"wrote {args.out}/summary.csv, summary.md, grasps.csv, objects.csv, manifest.json")
    return 0
