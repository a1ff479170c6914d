"""``gt``: a dataset's own grasps, the reference row of every table."""
from __future__ import annotations

import torch

from dgtr.grasp import GraspBatch
from baselines.registry import GraspMethod

__all__ = ["GroundTruth"]


class GroundTruth(GraspMethod):
    """The first ``k`` grasps of the object in file order (all when ``k`` is None), in
    float64 as stored: float32 rounding of a pose can flip a borderline hold."""

    name = "gt"

    def predict(self, dataset, code: str, *, k: int | None, seed: int) -> GraspBatch:
        grasps = dataset.grasps(code, dtype=torch.float64)
        return grasps if k is None else grasps[:k]
