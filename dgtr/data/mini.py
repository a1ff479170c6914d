"""The bundled mini benchmark: its location and object list (the build's settings and
jobs, which need the synthesis, are in :mod:`dgtr.synthesis.mini`).

Objects (:func:`mini_jobs`), each at one scale:

Scales: drawn per object from DexGraspNet's five, capped by the object's thinnest
width (:data:`MAX_GRASP_WIDTH`).

- train: 5 procedural objects of each of the 12 kinds (seeds 0-4): 60 objects;
- test: 14 procedural objects of other seeds (each kind at seed 100; box and mug also
  at seed 101) and the 6 household meshes of :data:`~dgtr.objects.sources.PYBULLET_MESHES`:
  20 objects, 6 of them real.

The bigger training split ``mini:train-full`` (:func:`full_specs`): the 60 train
objects plus 248 more (seeds 5-25 of the 8 convex kinds, 5-21 of torus and mug; seeds
0-19 of plate and thinbox, 0-5 of hammer), built into :data:`FULL_ROOT` by ``bench build-mini --full --workers 2``; only
objects with at least :data:`FULL_MIN_VALIDATED` validated grasps enter it. The test
split is the same 20 objects either way.

Rebuild (needs ``pip install -e .[real-meshes]`` for the household meshes)::

    bench build-mini --workers 2

writes ``dgtr/data/mini/`` (DexGraspNet layout + ``manifest.json`` +
``synthesis.csv.gz``, see :mod:`dgtr.synthesis.build`); synthesis is resumable in
``--work`` (default ``runs/mini-work``).

The bundled grasps were synthesised before synthesis clamped its hands into the joint
limits; ``python scripts/clamp_bundled_grasps.py`` clamped their stored joints after the
build (issue 23; the manifests' ``joints_clamped``), keeping every object and grasp. Their
``held``, ``penetration_m`` and ``energy`` are the build's, of the unclamped pose; the
clamped grasps re-judged: ``results/README.md``.
"""
from __future__ import annotations

from pathlib import Path

from dgtr.objects.procedural import EXTRA_KINDS, KINDS
from dgtr.objects.sources import PYBULLET_MESHES

__all__ = ["MINI_ROOT", "FULL_ROOT", "DEXGRASPNET_SCALES", "MAX_GRASP_WIDTH", "MAX_GRASP_SPAN", "mini_specs",
           "full_specs", "mini_root", "full_root", "mini_available", "full_available", "FULL_MIN_VALIDATED"]

MINI_ROOT = Path(__file__).with_name("mini")
#: the bigger training split's extra objects (``mini:train-full`` = ``mini:train`` + these)
FULL_ROOT = Path(__file__).with_name("mini_full")
#: more seeds of each mini kind. coacd takes minutes per bowl, L-shape, mug or hammer (on
#: top of about 40 s of synthesis): the convex kinds get 21 more seeds, torus and mug 17,
#: bowl and L-shape none (mini:train has 5 of each)
FULL_SEEDS = {kind: range(5, 26) for kind in ("box", "cylinder", "sphere", "capsule", "ellipsoid", "cone",
                                             "superquadric", "polytope")} | {"torus": range(5, 22),
                                                                             "mug": range(5, 22)}
#: seeds of the kinds only the bigger split has
EXTRA_KIND_SEEDS = {"plate": range(20), "thinbox": range(20), "hammer": range(6)}
#: an extra object enters ``mini:train-full`` with at least this many validated grasps
FULL_MIN_VALIDATED = 32
DEXGRASPNET_SCALES = (0.06, 0.08, 0.10, 0.12, 0.15)
TRAIN_SEEDS = range(5)
TEST_SEEDS = {kind: (100,) for kind in KINDS} | {"box": (100, 101), "mug": (100, 101)}

#: m: the widest an object may be across its thinnest direction (oriented bounding box)
#: to be graspable by one ShadowHand in all six gravity directions
MAX_GRASP_WIDTH = 0.11
#: m: for the bigger split, also the widest across the middle direction (a 23 cm plate
#: held at its rim: 2 of 64 hands held; at 15.5 cm 19 of 64 did)
MAX_GRASP_SPAN = 0.16


def mini_specs() -> list[tuple[str, str, str]]:
    """``(code, source, split)`` of the 80 objects, test split first (so a partial build
    has a complete test split). Needs no mesh (see
    :func:`dgtr.synthesis.mini.mini_jobs` for the scales)."""
    specs = [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "test")
             for kind in KINDS for seed in TEST_SEEDS[kind]]
    specs += [(f"pybullet-{kind}", f"pybullet_data:{rel}", "test") for rel, (kind, _) in PYBULLET_MESHES.items()]
    specs += [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "train") for kind in KINDS for seed in TRAIN_SEEDS]
    return specs


def full_specs() -> list[tuple[str, str, str]]:
    """``(code, source, "train")`` of the bigger split's 248 extra objects
    (:data:`FULL_SEEDS`, :data:`EXTRA_KIND_SEEDS`; never a test seed: a test). Needs no
    mesh."""
    specs = [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "train")
             for kind in KINDS for seed in FULL_SEEDS.get(kind, ())]
    specs += [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "train")
              for kind in EXTRA_KINDS for seed in EXTRA_KIND_SEEDS[kind]]
    return specs


def full_available() -> bool:
    return (full_root() / "manifest.json").is_file()


def full_root() -> Path:
    """:data:`FULL_ROOT`, looked up at call time (tests point it elsewhere)."""
    return FULL_ROOT


def mini_available() -> bool:
    return (mini_root() / "manifest.json").is_file()


def mini_root() -> Path:
    """:data:`MINI_ROOT`, looked up at call time (tests point it elsewhere)."""
    return MINI_ROOT
