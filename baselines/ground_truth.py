"""``gt``: a dataset's own grasps, the reference row of every table."""
from __future__ import annotations

from typing import Sequence

import torch

from dgtr.learning.method import GraspMethod, Observation
from dgtr.grasp import GraspBatch, group_by_scale, scale_key

__all__ = ["GroundTruth"]


class GroundTruth(GraspMethod):
    """The grasps the dataset stores for each observation's (object, scale), in file
    order and in float64 as stored: float32 rounding of a pose can flip a borderline
    hold. The only method that sees the dataset (``needs_dataset``)."""

    needs_dataset = True
    uses_points = False  # its grasps are the dataset's: only code and scale are read

    def __init__(self, *, dataset) -> None:
        self.dataset = dataset

    def predict(self, observations: Sequence[Observation], *, seed: int) -> list[GraspBatch]:
        out, cache = [], {}
        for o in observations:
            if o.code not in cache:
                g = self.dataset.grasps(o.code, dtype=torch.float64)
                cache[o.code] = (g, group_by_scale(g.scale))
            g, groups = cache[o.code]
            idx = groups.get(scale_key(o.scale))
            out.append(g[torch.as_tensor(idx)] if idx is not None else g[:0])
        return out
