"""A torch ``Dataset`` of (object point cloud, all its ground-truth grasps), for training.

One item per (object, scale) of a DexGraspNet-layout dataset (DGTR's set prediction
predicts all grasps of one object at once)::

    ds = GraspSetDataset("mini:train")            # or a DexGraspNetDataset / a path
    item = ds[0]
    item["points"]       # (P, 3) float32, FPS of the object's surface at its scale (P = 4,096)
    item["normals"]      # (P, 3) outward normals
    item["translation"]  # (G, 3);  item["rotation"] (G, 3, 3) R_obj_palm;  item["joints"] (G, 22)
                         # joints clamped into the hand's limits: the grasp the judge held, and
                         # one the joint head (a sigmoid over those limits) can reach
    item["code"], item["scale"]

Points are farthest-point samples (seeded: the same ``seed`` gives the same points)
computed once per object and kept. :func:`collate_grasp_sets` stacks items into a batch,
padding grasps to the largest ``G`` with a ``grasp_mask``.
"""
from __future__ import annotations

import numpy as np
import torch

from dgtr.data.dexgraspnet import DexGraspNetDataset
from dgtr.grasp import group_by_scale
from dgtr.hand.joints import clamp_joints

__all__ = ["GraspSetDataset", "collate_grasp_sets"]


class GraspSetDataset(torch.utils.data.Dataset):
    """Args:
        dataset: a :class:`DexGraspNetDataset`, a dataset spec (``mini``, ``mini:train``,
            ``dexgraspnet:PATH``) or a folder.
        n_points: object surface points per item (DGTR: 4,096).
        seed: seed of the farthest-point sampling.
        dtype: of the returned float tensors.
    """

    def __init__(self, dataset, *, n_points: int = 4096, seed: int = 0, dtype: torch.dtype = torch.float32):
        if not isinstance(dataset, DexGraspNetDataset):
            from dgtr.data.specs import open_dataset

            dataset = open_dataset(str(dataset))
        if n_points < 1:
            raise ValueError(f"n_points: expected a positive integer, got {n_points}")
        self.dataset, self.n_points, self.seed, self.dtype = dataset, n_points, seed, dtype
        self.items: list[tuple[str, float, np.ndarray]] = []  # (code, scale, grasp indices)
        self._grasps = {}
        for code in dataset.codes:
            g = dataset.grasps(code, dtype=torch.float64)
            self._grasps[code] = g
            for s, idx in group_by_scale(g.scale).items():
                self.items.append((code, s, idx))
        if not self.items:
            raise ValueError(f"{dataset.root}: no grasps to train on")
        self._points: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def __len__(self) -> int:
        return len(self.items)

    def object_points(self, code: str) -> tuple[torch.Tensor, torch.Tensor]:
        """``(points (P, 3), normals (P, 3))`` of the normalised object (scale 1)."""
        if code not in self._points:
            obj = self.dataset.load_object(code, dtype=torch.float64)
            self._points[code] = obj.surface_points(self.n_points, seed=self.seed)
        return self._points[code]

    def __getitem__(self, i: int) -> dict:
        code, scale, idx = self.items[i]
        pts, normals = self.object_points(code)
        g = self._grasps[code][torch.as_tensor(idx)]
        return dict(code=code, scale=float(scale), points=(pts * scale).to(self.dtype),
                    normals=normals.to(self.dtype), translation=g.translation.to(self.dtype),
                    rotation=g.rotation.to(self.dtype), joints=clamp_joints(g.joints).to(self.dtype))


def collate_grasp_sets(items: list[dict]) -> dict:
    """Batch items: ``points (B, P, 3)``, ``normals``, ``scale (B,)``, ``code`` list, and
    grasps padded to ``G_max``: ``translation (B, G, 3)``, ``rotation (B, G, 3, 3)``
    (identity padding), ``joints (B, G, 22)``, ``grasp_mask (B, G)`` bool."""
    B, G = len(items), max(len(it["translation"]) for it in items)
    like = items[0]["translation"]
    out = dict(code=[it["code"] for it in items], scale=torch.tensor([it["scale"] for it in items], dtype=like.dtype),
               points=torch.stack([it["points"] for it in items]), normals=torch.stack([it["normals"] for it in items]),
               translation=like.new_zeros(B, G, 3), rotation=torch.eye(3, dtype=like.dtype).repeat(B, G, 1, 1),
               joints=like.new_zeros(B, G, 22), grasp_mask=torch.zeros(B, G, dtype=torch.bool))
    for b, it in enumerate(items):
        n = len(it["translation"])
        out["translation"][b, :n] = it["translation"]
        out["rotation"][b, :n] = it["rotation"]
        out["joints"][b, :n] = it["joints"]
        out["grasp_mask"][b, :n] = True
    return out
