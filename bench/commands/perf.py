"""``bench perf``: the options and the printed tables of the suite's performance figures
(the measurements are :mod:`bench.perf`)."""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

from bench.arguments import object_scale, positive_int
from dgtr.errors import UsageError

NAME = "perf"
HELP = ("the suite's performance figures in one run (the default), or where time goes (synth: one "
        "optimiser step by energy term; steps: yield against step count; judge: the hold test)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", nargs="?", default="all", choices=["all", "synth", "steps", "judge", "latency"],
                   help="all (the default): the suite's figures in one run, as ratios (bench/perf: the judge's "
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


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)
    if args.what == "all":
        return _run_all(args)
    if args.what == "latency":
        return _run_latency(args)
    if args.what == "steps":
        return _run_steps(args)
    if args.what == "judge":
        return _run_judge(args)
    return _run_synth(args)


def _run_synth(args: argparse.Namespace) -> int:
    import json

    from bench.perf.synthesis import manifest_throughput, profile_synthesis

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
        val, syn, sec = manifest_throughput(m)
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
    from bench.perf.latency import method_latency

    rows = method_latency(args.dataset, parse_method_specs(args.methods, args.method_args), repeats=args.repeats,
                          points=args.points)
    print(f"predict() at batch 1 on {rows[0]['object']} ({args.dataset}, {args.points} points), one CPU thread, "
          f"{args.repeats} calls each:")
    print("method | grasps | median ms | p10 ms | p90 ms")
    for r in rows:
        print(f"{r['label']} | {r['n_grasps']} | {r['median_ms']:.1f} | {r['p10_ms']:.1f} | {r['p90_ms']:.1f}")
    return 0


def _print_throughput(sources: list[str], args: argparse.Namespace) -> None:
    from bench.perf.synthesis import throughput, throughput_totals

    print(f"end to end, {args.hands} hands per object at scale {args.scale}, one thread:")
    print("object | code | hands | validated | synthesis_s | judge_s | validated_per_cpu_s")

    def show(r):
        print(f"{r['object']} | {r['code']} | {r['hands']} | {r['validated']} | {r['seconds_synthesis']:.1f} | "
              f"{r['seconds_judge']:.1f} | {r['validated_per_cpu_s']:.3f}", flush=True)

    total = throughput_totals(throughput(sources, scale=args.scale, hands=args.hands, baseline=args.baseline,
                                         progress=show))
    for code, (v, sec) in total.items():
        print(f"total {code}: {v} validated in {sec:.0f} CPU-s = {v / sec:.3f} validated grasps per CPU-second")
    if args.baseline:
        cur, base = total["current"], total[args.baseline]
        if base[0] == 0:
            print(f"ratio current / {args.baseline}: undefined ({args.baseline} validated no grasp; use more --hands)")
        else:
            print(f"ratio current / {args.baseline}: {(cur[0] / cur[1]) / (base[0] / base[1]):.2f}x validated "
                  "grasps per CPU-second")


def _run_steps(args: argparse.Namespace) -> int:
    from bench.perf.synthesis import steps_study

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


def _run_judge(args: argparse.Namespace) -> int:
    from bench.perf.judge import judge_breakdown, judge_timing
    from dgtr.data.specs import open_dataset

    n = args.n or 10
    _print_breakdown(judge_breakdown(args.root, n=n, baseline=args.baseline), n, args.root)
    r = judge_timing(open_dataset(args.root), n=n)
    _print_bare_step(r)
    for workers, gps in r["grasps_per_s"].items():
        print(f"throughput, {workers} worker(s): {gps:.2f} grasps/s")
    return 0


def _print_breakdown(rows: dict, n: int, root) -> None:
    from bench.perf.judge import STAGES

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


def _run_all(args: argparse.Namespace) -> int:
    from dgtr.learning.registry import parse_method_specs
    from bench.perf.end_to_end import end_to_end
    from bench.perf.judge import judge_breakdown, judge_timing
    from bench.perf.latency import method_latency
    from dgtr.data.specs import absolute_spec, open_dataset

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
