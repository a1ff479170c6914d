"""The stability margin: the largest load, in multiples of the hold test's own, a grasp resists.

    search = MarginSearch()                                # k in [0, 64], within 10%
    out = hold_directions(scene, ..., margin=search)        # out["margin_g"]: (6,)
    result = six_direction_test(obj, grasps, margin=True)  # result.margin_g: (B, 6)

Per grasp and direction, the hold test is repeated with the load scaled by ``k``
(``k * protocol.load_per_kg * mass``; for ``dexgraspnet`` that is ``k`` times the object's
weight, hence ``margin_g``), each probe from the *same settled state* (one
``mj_setState``: the settle runs once per grasp, not once per probe) and judged by the
hold test's own criteria and loop (:func:`sim_eval.physics.simulate.hold_directions`).
``k = 1`` is the hold test itself, so its verdict is the first probe, and ``margin >= 1``
exactly where the direction was held.

The search (:meth:`MarginSearch.search`) is a bisection split at 1:

- held at 1: probe ``k_max``; held there -> ``k_max`` (censored), else a *geometric*
  bisection of ``[1, k_max]`` (midpoint ``sqrt(lo * hi)``) until ``hi <= lo * (1 + tol)``;
- not held at 1: a plain bisection of ``[0, 1]`` until ``hi - lo <= tol``.

``lo`` is always a load seen to hold (or 1, or 0) and ``hi`` one seen to drop (or
``k_max``); the margin is ``lo``, a lower bound within ``tol`` of the first load seen to
drop. Geometric above 1 because the margins span decades: on 8 shared DexGraspNet grasps
per object, the minimum over directions ran from 0 to 100 g (median about 14 g), so a
linear search to 8 g (the first design) censored most real grasps at 8. With the defaults
(``k_max = 64``, ``tol = 0.1``) a held direction costs up to 7 probes (``k_max`` and 6
halvings of ``log k``), a dropped one 4. A dropped probe stops early (slip), a held one at
early success, so a probe costs about what a direction of the hold test does.

Values: ``0`` where the grasp is not held at ``tol`` times the load, also where the judge
never loaded it: an invalid grasp, one refused at the penetration gate, one whose settle
went unstable -- the judge's verdict there is "not held" at any load. ``NaN`` only where
the margin was not computed: the probes' budget (``max_probes`` times the hold test's:
steps and seconds) or the hold test's ran out, or the margin was not asked for. Physics
need not be monotone in ``k`` (a harder push can seat an object better), so the margin is
the bisection's bracket, not a proof that every smaller load holds; ``tests/test_margin.py``
checks the order on real grasps (held at half the margin, dropped above 1.5 x margin + tol).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

__all__ = ["MarginSearch", "K_MAX", "TOLERANCE"]

#: default upper end of the search, in multiples of the protocol's load
K_MAX = 64.0
#: default tolerance of the final bracket: relative above 1, in multiples of the load below
TOLERANCE = 0.1


@dataclasses.dataclass(frozen=True)
class MarginSearch:
    """The bisection's settings (see the module doc).

    Args:
        k_max: the largest load tried, in multiples of the protocol's load (in [1, 1000]).
        tol: the final bracket's tolerance (in (0, 1)): ``hi <= lo * (1 + tol)`` above 1,
            ``hi - lo <= tol`` below 1.
    """

    k_max: float = K_MAX
    tol: float = TOLERANCE

    def __post_init__(self) -> None:
        if isinstance(self.k_max, bool) or not isinstance(self.k_max, (int, float)) or not 1.0 <= self.k_max <= 1000:
            raise ValueError(f"k_max: expected a number in [1, 1000] (multiples of the load), got {self.k_max!r}")
        if isinstance(self.tol, bool) or not isinstance(self.tol, (int, float)) or not 0.0 < self.tol < 1.0:
            raise ValueError(f"tol: expected a number in (0, 1) (multiples of the load), got {self.tol!r}")

    @property
    def max_probes(self) -> int:
        """The most probes one direction can take beyond the k = 1 hold test."""
        above = 1 + max(0, math.ceil(math.log2(math.log(self.k_max) / math.log1p(self.tol)))) if self.k_max > 1 else 0
        below = math.ceil(math.log2(1.0 / self.tol))
        return max(above, below)

    def search(self, probe: Callable[[float], bool], *, held_at_1: bool) -> float:
        """The margin of one direction.

        Args:
            probe: ``k -> held`` at ``k`` times the load (from the settled state).
            held_at_1: the hold test's verdict (``probe(1.0)``, already run).

        Returns:
            The largest ``k`` seen to hold (1 when only the hold test held, 0 when none
            did), within ``tol`` (relative above 1, absolute below) of the smallest seen
            to drop; ``k_max`` when that held.
        """
        if held_at_1:
            lo, hi = 1.0, float(self.k_max)
            if hi == lo or probe(hi):
                return hi
            while hi > lo * (1.0 + self.tol):  # geometric: the margins span decades
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if probe(mid) else (lo, mid)
            return lo
        lo, hi = 0.0, 1.0
        while hi - lo > self.tol:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if probe(mid) else (lo, mid)
        return lo
