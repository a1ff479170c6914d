"""How the bundled mini benchmark (:mod:`dgtr.data.mini`) is built: its settings and jobs.

    bench build-mini --workers 2
"""
from __future__ import annotations

import hashlib

from dgtr.data.mini import DEXGRASPNET_SCALES, FULL_MIN_VALIDATED, MAX_GRASP_SPAN, MAX_GRASP_WIDTH, full_specs, mini_specs
from dgtr.synthesis.optimizer import SynthesisConfig
from dgtr.synthesis.pipeline import BuildSettings, ObjectJob

__all__ = ["MINI_SETTINGS", "FULL_SETTINGS", "mini_jobs", "full_jobs", "FULL_MIN_VALIDATED"]

#: the settings the bundled benchmark was built with (see the manifest for the measured
#: yield); coacd pieces capped at 32 and hulls at 64 vertices, for speed
MINI_SETTINGS = BuildSettings(synthesis=SynthesisConfig(), hands_per_round=64, max_rounds=2, target=32,
                              protocol="dexgraspnet", seed=0, coacd=(("max_convex_hull", 32),),
                              max_hull_vertices=64)


#: the bigger split's extra objects: a third round for objects short of 40 validated
#: grasps, coacd pieces capped at 16 and hulls at 48 vertices (the bundled package
#: stays under 20 MB; fewer pieces also synthesise faster)
FULL_SETTINGS = BuildSettings(synthesis=SynthesisConfig(), hands_per_round=64, max_rounds=3, target=40,
                              protocol="dexgraspnet", seed=0, coacd=(("max_convex_hull", 16),),
                              max_hull_vertices=48)


def _scale(code: str, source: str, max_span: float | None = None) -> float:
    """A DexGraspNet scale drawn from the code, capped so that the object's thinnest
    oriented-bounding-box extent is at most :data:`MAX_GRASP_WIDTH` (else the smallest
    scale): a 23 cm ball is not a one-hand grasp (0 of 128 hands held one:
    ``bench synth procedural:sphere:100 --scale 0.12 --out DIR``). ``max_span``: also cap
    the middle extent (the bigger split's :data:`~dgtr.data.mini.MAX_GRASP_SPAN`; None for
    the mini benchmark, whose scales are fixed)."""
    from dgtr.objects.sources import load_source

    h = int.from_bytes(hashlib.sha256(code.encode()).digest()[:4], "little")
    drawn = DEXGRASPNET_SCALES[h % len(DEXGRASPNET_SCALES)]
    thinnest, middle, _ = sorted(float(x) for x in load_source(source).bounding_box_oriented.primitive.extents)
    allowed = [s for s in DEXGRASPNET_SCALES if thinnest * s <= MAX_GRASP_WIDTH
               and (max_span is None or middle * s <= max_span)] or [DEXGRASPNET_SCALES[0]]
    return min(drawn, max(allowed))


def mini_jobs() -> list[ObjectJob]:
    """The 80 jobs of :func:`mini_specs` with their scales (loads every mesh: the
    household ones need pybullet_data)."""
    return [ObjectJob(code, src, _scale(code, src), split) for code, src, split in mini_specs()]


def full_jobs() -> list[ObjectJob]:
    """The bigger split's 248 extra jobs (:func:`~dgtr.data.mini.full_specs`), scaled as
    the mini's and also capped by :data:`~dgtr.data.mini.MAX_GRASP_SPAN` across the
    middle direction (plates)."""
    return [ObjectJob(code, src, _scale(code, src, MAX_GRASP_SPAN), split) for code, src, split in full_specs()]
