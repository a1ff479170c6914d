"""``gt``: a dataset's own grasps, the reference row of every table."""
from __future__ import annotations

from dgtr.grasp import GraspBatch
from baselines.registry import GraspMethod

__all__ = ["GroundTruth"]


class GroundTruth(GraspMethod):
    """The first ``k`` grasps of the object in file order (all when ``k`` is None)."""

    name = "gt"

    def predict(self, dataset, code: str, *, k: int | None, seed: int) -> GraspBatch:
        grasps = dataset.grasps(code)
        return grasps if k is None else grasps[:k]
