"""The bundled mini benchmark: its location and object list (the build's settings and
jobs, which need the synthesis, are in :mod:`dgtr.synthesis.mini`).

Objects (:func:`mini_jobs`), each at one scale:

Scales: drawn per object from DexGraspNet's five, capped by the object's thinnest
width (:data:`MAX_GRASP_WIDTH`).

- train: 5 procedural objects of each of the 12 kinds (seeds 0-4): 60 objects;
- test: 14 procedural objects of other seeds (each kind at seed 100; box and mug also
  at seed 101) and the 6 household meshes of :data:`~dgtr.objects.sources.PYBULLET_MESHES`:
  20 objects, 6 of them real.

Rebuild (needs ``pip install -e .[real-meshes]`` for the household meshes)::

    bench build-mini --workers 2

writes ``dgtr/data/mini/`` (DexGraspNet layout + ``manifest.json`` +
``synthesis.csv.gz``, see :mod:`dgtr.synthesis.build`); synthesis is resumable in
``--work`` (default ``runs/mini-work``).
"""
from __future__ import annotations

from pathlib import Path

from dgtr.objects.procedural import KINDS
from dgtr.objects.sources import PYBULLET_MESHES

__all__ = ["MINI_ROOT", "DEXGRASPNET_SCALES", "MAX_GRASP_WIDTH", "mini_specs", "mini_root", "mini_available"]

MINI_ROOT = Path(__file__).with_name("mini")
DEXGRASPNET_SCALES = (0.06, 0.08, 0.10, 0.12, 0.15)
TRAIN_SEEDS = range(5)
TEST_SEEDS = {kind: (100,) for kind in KINDS} | {"box": (100, 101), "mug": (100, 101)}

#: m: the widest an object may be across its thinnest direction (oriented bounding box)
#: to be graspable by one ShadowHand in all six gravity directions
MAX_GRASP_WIDTH = 0.11


def mini_specs() -> list[tuple[str, str, str]]:
    """``(code, source, split)`` of the 80 objects, test split first (so a partial build
    has a complete test split). Needs no mesh (see
    :func:`dgtr.synthesis.mini.mini_jobs` for the scales)."""
    specs = [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "test")
             for kind in KINDS for seed in TEST_SEEDS[kind]]
    specs += [(f"pybullet-{kind}", f"pybullet_data:{rel}", "test") for rel, (kind, _) in PYBULLET_MESHES.items()]
    specs += [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "train") for kind in KINDS for seed in TRAIN_SEEDS]
    return specs


def mini_available() -> bool:
    return (mini_root() / "manifest.json").is_file()


def mini_root() -> Path:
    """:data:`MINI_ROOT`, looked up at call time (tests point it elsewhere)."""
    return MINI_ROOT
