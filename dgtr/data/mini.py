"""The bundled mini benchmark: its object list, build command and location.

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
``synthesis.csv.gz``, see :mod:`dgtr.data.build`); synthesis is resumable in
``--work`` (default ``runs/mini-work``).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from dgtr.objects.procedural import KINDS
from dgtr.objects.sources import PYBULLET_MESHES
from dgtr.synthesis.optimizer import SynthesisConfig
from dgtr.synthesis.pipeline import BuildSettings, ObjectJob

__all__ = ["MINI_ROOT", "DEXGRASPNET_SCALES", "mini_jobs", "mini_specs", "mini_root", "MINI_SETTINGS", "mini_available"]

MINI_ROOT = Path(__file__).with_name("mini")
DEXGRASPNET_SCALES = (0.06, 0.08, 0.10, 0.12, 0.15)
TRAIN_SEEDS = range(5)
TEST_SEEDS = {kind: (100,) for kind in KINDS} | {"box": (100, 101), "mug": (100, 101)}

#: the settings the bundled benchmark was built with (see the manifest for the measured
#: yield); coacd pieces capped at 32 and hulls at 64 vertices, for speed
MINI_SETTINGS = BuildSettings(synthesis=SynthesisConfig(), hands_per_round=64, max_rounds=2, target=32,
                              protocol="dexgraspnet", seed=0, coacd=(("max_convex_hull", 32),),
                              max_hull_vertices=64)


#: m: the widest an object may be across its thinnest direction (oriented bounding box)
#: to be graspable by one ShadowHand in all six gravity directions
MAX_GRASP_WIDTH = 0.11


def _scale(code: str, source: str) -> float:
    """A DexGraspNet scale drawn from the code, capped so that the object's thinnest
    oriented-bounding-box extent is at most :data:`MAX_GRASP_WIDTH` (else the smallest
    scale): a 23 cm ball is not a one-hand grasp (0 of 128 hands held one:
    ``bench synth procedural:sphere:100 --scale 0.12 --out DIR``)."""
    from dgtr.objects.sources import load_source

    h = int.from_bytes(hashlib.sha256(code.encode()).digest()[:4], "little")
    drawn = DEXGRASPNET_SCALES[h % len(DEXGRASPNET_SCALES)]
    thinnest = float(min(load_source(source).bounding_box_oriented.primitive.extents))
    allowed = [s for s in DEXGRASPNET_SCALES if thinnest * s <= MAX_GRASP_WIDTH] or [DEXGRASPNET_SCALES[0]]
    return min(drawn, max(allowed))


def mini_specs() -> list[tuple[str, str, str]]:
    """``(code, source, split)`` of the 80 objects, test split first (so a partial build
    has a complete test split). Needs no mesh (see :func:`mini_jobs` for the scales)."""
    specs = [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "test")
             for kind in KINDS for seed in TEST_SEEDS[kind]]
    specs += [(f"pybullet-{kind}", f"pybullet_data:{rel}", "test") for rel, (kind, _) in PYBULLET_MESHES.items()]
    specs += [(f"proc-{kind}-{seed:03d}", f"procedural:{kind}:{seed}", "train") for kind in KINDS for seed in TRAIN_SEEDS]
    return specs


def mini_jobs() -> list[ObjectJob]:
    """The 80 jobs of :func:`mini_specs` with their scales (loads every mesh: the
    household ones need pybullet_data)."""
    return [ObjectJob(code, src, _scale(code, src), split) for code, src, split in mini_specs()]


def mini_available() -> bool:
    return (mini_root() / "manifest.json").is_file()


def mini_root() -> Path:
    """:data:`MINI_ROOT`, looked up at call time (tests point it elsewhere)."""
    return MINI_ROOT
