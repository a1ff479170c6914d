"""Where synthesis time goes: ``bench perf synth`` and ``bench perf steps``.

Times, on one object and ``B`` hands, each part of one optimiser step separately
(forward and backward of that part alone, median over repeats; every energy term is
reported beyond the forward kinematics it needs; the penetration terms also by the
all-pairs kernels their culled ones replaced, for the ratio), then a whole
:func:`~dgtr.synthesis.optimizer.synthesize` run per step (which evaluates the energy
once per step and adds the optimiser's own work), then the judge per grasp.
:func:`throughput` measures validated grasps per CPU-second end to end, optionally
against a baseline git revision in the same run (:func:`throughput_totals` sums its rows
per tree; :func:`manifest_throughput` reads the same figure from a built dataset's
manifest). :func:`steps_study` measures validated yield against the optimiser's step count.
"""
from __future__ import annotations

import statistics
import time

import torch

from dgtr.hand.penetration import penetration_energy
from dgtr.synthesis.energy import HandPose, force_closure_energy, hand_in_object_energy
from dgtr.synthesis.optimizer import SynthesisConfig, initialize_grasps, synthesize

__all__ = ["profile_synthesis", "steps_study", "throughput", "throughput_totals", "manifest_throughput"]


def _time(fn, repeats: int) -> float:
    fn()  # warm-up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def profile_synthesis(source: str = "procedural:mug:0", *, scale: float = 0.1, n_hands: int = 64,
                      n_steps: int = 30, repeats: int = 10, max_convex_hull: int = 32) -> dict[str, float]:
    """Seconds per step of each part (keys ``part: ...``), of a whole step, and of the
    judge per grasp; plus ``pieces`` and ``hands``."""
    from dgtr.hand.model import HandModel
    from dgtr.objects.model import ObjectModel
    from dgtr.objects.sources import convex_pieces, load_source
    from sim_eval.physics.hold import six_direction_test

    pieces = convex_pieces(load_source(source), name=source, max_convex_hull=max_convex_hull)
    obj = ObjectModel(pieces, dtype=torch.float32)
    hand = HandModel(dtype=torch.float32)
    cfg = SynthesisConfig(n_steps=n_steps)
    gen = torch.Generator().manual_seed(0)
    init = initialize_grasps(obj, n_hands, scale, config=cfg, generator=gen, dtype=torch.float32)
    # a mid-optimisation state: some steps in, hands touching the object
    grasps, _, _ = synthesize(hand, obj, init, config=SynthesisConfig(n_steps=100), generator=gen)
    x0 = HandPose.pack(grasps).detach()
    s = grasps.scale
    contact = torch.randint(140, (n_hands, 4), generator=gen)
    pts, _ = obj.surface_points(cfg.n_object_points, oversample=4)
    P = pts[None] * s[:, None, None]

    def part(f):
        def run():
            x = x0.clone().requires_grad_(True)
            T = hand.link_poses(HandPose(x, s).grasps())
            f(x, T).sum().backward()
        return run

    def contacts(x, T):
        c = hand.contact_candidates(T).gather(1, contact[..., None].expand(-1, -1, 3))
        sd, _, n = obj.closest(c, s[:, None])
        return force_closure_energy(c, n) + 100 * sd.abs().sum(-1)

    parts = {
        "forward kinematics": lambda x, T: T.sum(),
        "E_fc + E_dis (object nearest point of 4 contacts)": contacts,
        "E_pen (object points inside the hand)": lambda x, T: penetration_energy(hand, T, P),
        "E_hpen (hand points inside the object)": lambda x, T: hand_in_object_energy(hand, obj, T, s),
        "E_spen (self-penetration)": lambda x, T: hand.self_penetration_energy(T),
        # the kernels the culled ones replaced, for the ratio in one run
        "E_pen reference (every point x every primitive)": lambda x, T: penetration_energy(hand, T, P, culled=False),
        "E_hpen dense (every hand point, autograd)": lambda x, T: obj.piece_depth(hand.surface_points(T),
                                                                                 s[:, None]).sum(-1),
    }
    raw = {k: _time(part(f), repeats) for k, f in parts.items()}
    fk = raw.pop("forward kinematics")
    out = {"part: forward kinematics (forward + backward)": fk}
    out.update({f"part: {k}, beyond FK": max(v - fk, 0.0) for k, v in raw.items()})
    t0 = time.perf_counter()
    synthesize(hand, obj, init, config=cfg, generator=torch.Generator().manual_seed(1))
    out["whole step"] = (time.perf_counter() - t0) / n_steps
    t0 = time.perf_counter()
    six_direction_test(obj, grasps.to(dtype=torch.float64), protocol="dexgraspnet")
    out["judge per grasp"] = (time.perf_counter() - t0) / n_hands
    out["pieces"], out["hands"] = len(pieces), n_hands
    return out


def steps_study(sources: list[str], steps: list[int], *, scale: float = 0.1, n_hands: int = 32,
                seed: int = 0, max_convex_hull: int = 32, weights: dict[str, float] | None = None) -> list[dict]:
    """Validated yield and throughput against the optimiser's step count: for each
    object and each ``n_steps``, the same initial hands are optimised with the default
    schedule's decay intervals scaled by ``n_steps / 600`` (the same schedule, more or
    less finely stepped) and judged. One row per (object, n_steps). ``weights``: energy
    weights other than the default (e.g. ``DEXGRASPNET_WEIGHTS``: no ``E_hpen``)."""
    import dataclasses

    import numpy as np

    from dgtr.hand.model import HandModel
    from dgtr.objects.model import ObjectModel
    from dgtr.objects.sources import convex_pieces, load_source
    from sim_eval.physics.hold import JudgeHands, six_direction_test

    hand = HandModel(dtype=torch.float32)
    judge_hands = JudgeHands()
    base = SynthesisConfig() if weights is None else SynthesisConfig(weights=tuple(weights.items()))
    rows = []
    for src in sources:
        obj = ObjectModel(convex_pieces(load_source(src), name=src, max_convex_hull=max_convex_hull),
                          dtype=torch.float32)
        for n in steps:
            f = n / base.n_steps
            cfg = dataclasses.replace(base, n_steps=n, step_decay_every=max(1, round(base.step_decay_every * f)),
                                      temperature_decay_every=max(1, round(base.temperature_decay_every * f)))
            gen = torch.Generator().manual_seed(seed)
            init = initialize_grasps(obj, n_hands, scale, config=cfg, generator=gen, dtype=torch.float32)
            t0 = time.perf_counter()
            grasps, terms, curve = synthesize(hand, obj, init, config=cfg, generator=gen)
            t1 = time.perf_counter()
            res = six_direction_test(obj, grasps.to(dtype=torch.float64), protocol="dexgraspnet", hands=judge_hands)
            t2 = time.perf_counter()
            med = np.median(curve, axis=1)
            rows.append(dict(object=src, n_steps=n, hands=n_hands, E_hpen_weight=dict(cfg.weights)["E_hpen"],
                             validated=int(res.success_all.sum()), gate_failures=int((res.grasp_reason == "penetration").sum()),
                             yield_pct=100 * float(res.success_all.mean()),
                             energy_start=float(med[0]), energy_mid=float(med[n // 2]), energy_end=float(med[-1]),
                             seconds_synthesis=t1 - t0, seconds_judge=t2 - t1,
                             validated_per_cpu_s=float(res.success_all.sum()) / (t2 - t0)))
    return rows


#: run in a fresh interpreter by :func:`throughput`, for this tree and for a baseline
#: revision alike: it may use only what every revision since the mini build has
#: (``synthesize_object``, ``ObjectJob``, ``MINI_SETTINGS``)
_THROUGHPUT_SCRIPT = r"""
import dataclasses, json, sys
import torch
torch.set_num_threads(1)
from dgtr.synthesis.mini import MINI_SETTINGS
from dgtr.synthesis.pipeline import ObjectJob, synthesize_object
import re
src, scale, hands = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
settings = dataclasses.replace(MINI_SETTINGS, hands_per_round=hands, max_rounds=1)
code = re.sub(r"[^A-Za-z0-9_-]", "_", src.rpartition("/")[2])
o = synthesize_object(ObjectJob(code, src, scale), settings)
print(json.dumps(dict(hands=int(len(o["success_all"])), validated=int(o["success_all"].sum()),
                      seconds_synthesis=float(o["seconds_synthesis"]), seconds_judge=float(o["seconds_judge"]))))
"""


def _measure(root, source: str, scale: float, hands: int) -> dict:
    from dgtr.provenance import run_in_tree

    # CPU-seconds: the GPU, if any, is hidden (synthesize_object would use it)
    return run_in_tree(root, _THROUGHPUT_SCRIPT, source, scale, hands, what=f"throughput run of {source}")


def throughput(sources: list[str], *, scale: float = 0.1, hands: int = 64, baseline: str | None = None,
               progress=None) -> list[dict]:
    """Validated grasps per CPU-second, end to end: for each mesh source, one round of
    ``hands`` hands with the mini benchmark's settings (synthesis + the six-direction
    judge, one thread, on the CPU even where a GPU is present, seconds as the dataset
    manifest counts them).

    With ``baseline`` (a git revision), the same measurement runs on that revision too,
    checked out in a temporary ``git worktree``, alternating with this tree object by
    object (so both see the same machine load). Each run is a fresh interpreter.
    One row per (source, code) with ``code`` = ``"current"`` or the revision.
    """
    import contextlib
    from pathlib import Path

    from dgtr.provenance import revision_worktree

    rows = []
    with contextlib.ExitStack() as stack:
        trees = [("current", Path(__file__).resolve().parents[2])]
        if baseline:
            trees.append((baseline, stack.enter_context(revision_worktree(baseline))))
        for src in sources:
            for name, root in trees:
                r = _measure(root, src, scale, hands)
                cpu = r["seconds_synthesis"] + r["seconds_judge"]
                rows.append(dict(object=src, code=name, **r, validated_per_cpu_s=r["validated"] / cpu))
                if progress:
                    progress(rows[-1])
    return rows


def throughput_totals(rows: list[dict]) -> dict[str, list]:
    """:func:`throughput`'s rows summed per tree: ``{code: [validated, CPU-seconds]}``, in
    the rows' order."""
    total = {}
    for r in rows:
        t = total.setdefault(r["code"], [0, 0.0])
        t[0] += r["validated"]
        t[1] += r["seconds_synthesis"] + r["seconds_judge"]
    return total


def manifest_throughput(manifest: dict) -> tuple[int, int, float]:
    """``(validated, synthesised, CPU-seconds)`` over a built dataset's objects (kept ones and
    skipped ones that were synthesised), as its ``manifest.json`` counts them."""
    objs = manifest["objects"] + [o for o in manifest["skipped"] if "n_synthesized" in o]
    sec = sum(o["seconds_synthesis"] + o["seconds_judge"] for o in objs)
    val = sum(o.get("n_validated", 0) for o in objs)
    syn = sum(o["n_synthesized"] for o in objs)
    return val, syn, sec
