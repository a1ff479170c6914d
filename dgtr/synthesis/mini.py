"""How the bundled mini benchmark (:mod:`dgtr.data.mini`) is built: its settings and jobs.

    bench build-mini --workers 2
"""
from __future__ import annotations

import hashlib

from dgtr.data.mini import DEXGRASPNET_SCALES, MAX_GRASP_WIDTH, mini_specs
from dgtr.synthesis.optimizer import SynthesisConfig
from dgtr.synthesis.pipeline import BuildSettings, ObjectJob

__all__ = ["MINI_SETTINGS", "mini_jobs"]

#: the settings the bundled benchmark was built with (see the manifest for the measured
#: yield); coacd pieces capped at 32 and hulls at 64 vertices, for speed
MINI_SETTINGS = BuildSettings(synthesis=SynthesisConfig(), hands_per_round=64, max_rounds=2, target=32,
                              protocol="dexgraspnet", seed=0, coacd=(("max_convex_hull", 32),),
                              max_hull_vertices=64)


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


def mini_jobs() -> list[ObjectJob]:
    """The 80 jobs of :func:`mini_specs` with their scales (loads every mesh: the
    household ones need pybullet_data)."""
    return [ObjectJob(code, src, _scale(code, src), split) for code, src, split in mini_specs()]
