"""DSMT, DGTR's training, as a :class:`~dgtr.learning.recipe.Recipe` of the one trainer.

Three stages (:class:`~dgtr.model.config.TrainSettings`), one optimiser and one schedule:

1. **DMT** (``dmt_steps``): dynamic matching -- the Hungarian matcher re-matches every
   step; no object-penetration or distance loss.
2. Before the first static step the matching of every training item is **recorded**: the
   model's final-layer assignment (query -> ground-truth grasp) on each item,
   un-augmented, under the training steps' statistics (train-mode BatchNorm in full
   batches, dropout off: :meth:`DSMT.record_matching`).
3. **SMW** (``smw_steps``): static matching -- the recorded assignment, no penetration.
4. **SMPT** (``smpt_steps``): static matching with the object-penetration and the
   hand-object distance losses.

SO(3) augmentation (``so3_augment``) rotates each item's cloud and grasps by a rotation
drawn from a generator seeded by ``(seed, step)``, in DMT's steps only: the static stages'
matching was recorded on the un-augmented items and names, per query, the grasp it
predicts in the object's own frame -- under a fresh rotation each step it no longer does
(issue 23's augmented run with it on in SMW/SMPT: train loss 16.5 at DMT's end, 46.5 at
SMW's first evaluation, validation 17.6 -> 30.6 by SMPT's end). The recorded matching is part of every
checkpoint (``matching.<item>.query`` / ``.target``), so a resumed run goes on with it.

    bench train dgtr --config dgtr/model/configs/mini_cpu.toml --out runs/dgtr
"""
from __future__ import annotations

import torch

from dgtr.geometry.rotations import random_rotations
from dgtr.learning.pointnet2 import GroupingIndices
from dgtr.learning.recipe import Recipe, Stage
from dgtr.model.config import DGTRSections

__all__ = ["DSMT", "STAGES", "rotate_batch"]

STAGES = ("dmt", "smw", "smpt")


def rotate_batch(targets: list[dict], R: torch.Tensor) -> list[dict]:
    """Rotate each item's cloud and grasps together by ``R (B, 3, 3)`` (exact: the
    object frame is rotated; joints do not change)."""
    out = []
    for t, r in zip(targets, R):
        r = r.to(t["points"].dtype)
        out.append(dict(t, points=t["points"] @ r.T, translation=t["translation"] @ r.T,
                        rotation=r @ t["rotation"]))
    return out


def _targets(items: list[dict], device) -> list[dict]:
    return [dict(points=it["points"].to(device), translation=it["translation"].to(device),
                 rotation=it["rotation"].to(device), joints=it["joints"].to(device), scale=it["scale"])
            for it in items]


class DSMT(DGTRSections, Recipe):
    """DGTR's recipe (see the module doc). Per run it keeps ``matching``: item -> ``(query
    indices, ground-truth indices)``, and one :class:`~dgtr.model.criterion.SetCriterion`
    per stage."""

    def stages(self, config) -> tuple[Stage, ...]:
        t = config.train
        late = "static" if t.static_matching else "dynamic"  # static_matching = false: an ablation
        return (Stage("dmt", t.dmt_steps, dict(matching="dynamic")),
                Stage("smw", t.smw_steps, dict(matching=late)),
                Stage("smpt", t.smpt_steps, dict(matching=late)))

    def n_points(self, config) -> int:
        return config.train.n_points

    def hand_points(self, config) -> int:
        return config.train.chamfer_points

    def build(self, model_config):
        from dgtr.model.dgtr import build_dgtr

        return build_dgtr(model_config)

    def begin(self, trainer) -> None:
        from dgtr.model.criterion import SetCriterion
        from dgtr.model.matcher import HungarianMatcher

        cfg = trainer.cfg
        w = cfg.loss
        matcher = HungarianMatcher(w_translation=w.match_translation, w_joints=w.match_joints,
                                   w_rotation=w.match_rotation, translation_range=cfg.model.translation_range)
        crit = {stage: SetCriterion(matcher, trainer.hand, weights=w.for_stage(stage),
                                    translation_range=cfg.model.translation_range) for stage in ("dmt", "smpt")}
        crit["smw"] = crit["dmt"]
        trainer.criteria = crit
        trainer.matching = {}  # item -> (query idx, gt idx)

    def log_every(self, trainer) -> int:
        return trainer.steps_per_epoch()

    def before_step(self, trainer, stage: Stage) -> None:
        if stage.options.get("matching") == "static" and not trainer.matching:
            self.record_matching(trainer)

    def forward(self, trainer, items: list[int], *, step: int | None, share: slice = slice(None),
                augment: bool = True):
        """The model's outputs and the targets on ``items[share]`` (the rotations of SO(3)
        augmentation are drawn for the whole step's batch, then shared out); ``step``
        ``None`` or ``augment`` false: no augmentation."""
        targets = _targets([trainer.data[i] for i in items], trainer.device)
        if step is not None and augment and trainer.cfg.train.so3_augment:
            g = torch.Generator().manual_seed(trainer.cfg.train.seed * 7_000_003 + step)
            targets = rotate_batch(targets, random_rotations(len(targets), g).to(trainer.device))
        targets = targets[share]
        points = torch.stack([t["points"] for t in targets])
        indices = GroupingIndices.cat([self.grouping(trainer, i) for i in items[share]]).to(trainer.device)
        return trainer.model(points, indices), targets

    @staticmethod
    def grouping(trainer, item: int) -> GroupingIndices:
        """The encoder's FPS/kNN indices of training item ``item``'s cloud, computed once
        (they depend on pairwise distances only: valid for the cloud rotated)."""
        cache = trainer.__dict__.setdefault("grouping", {})
        if item not in cache:
            points = trainer.data[item]["points"].to(trainer.device)[None]
            cache[item] = trainer.model.grouping_indices(points).to("cpu")
        return cache[item]

    def losses(self, trainer, items, *, stage, step, generator, share):
        static = stage.options.get("matching") == "static"
        outputs, targets = self.forward(trainer, items, step=step, share=share, augment=not static)
        if step is not None and not trainer.cfg.train.aux_loss:
            outputs = {k: v for k, v in outputs.items() if k != "aux_outputs"}
        indices = None
        if step is not None and static:
            indices = [tuple(t.to(trainer.device) for t in trainer.matching[i]) for i in items[share]]
        crit = trainer.criteria[stage.name]
        if stage.name == "smpt":
            crit.weights["object_penetration"] = trainer.cfg.loss.object_penetration * self.pen_ramp(trainer.cfg, step)
        losses = crit(outputs, targets, indices=indices)
        return losses, float(sum(len(i) for i, _ in losses["indices"]))

    @staticmethod
    def pen_ramp(config, step: int | None) -> float:
        """The factor of the object-penetration weight at training step ``step`` of SMPT
        (``train.pen_ramp_steps``: linear from ``1 / pen_ramp_steps`` to 1; ``None``, a
        validation step: 1)."""
        t = config.train
        if step is None or not t.pen_ramp_steps:
            return 1.0
        return min(1.0, (step - t.dmt_steps - t.smw_steps + 1) / t.pen_ramp_steps)

    @torch.no_grad()
    def record_matching(self, trainer) -> None:
        """The final layer's assignment on every training item, un-augmented, under the
        statistics the training steps use: train mode (BatchNorm on the batch's
        statistics, which are then put back as they were) with dropout off, in batches of
        ``batch_size`` (the last one filled up with items from the start, whose second
        matching is discarded)."""
        model = trainer.model
        crit = trainer.criteria["dmt"]
        bs = trainer.cfg.train.batch_size
        buffers = {k: v.clone() for k, v in model.named_buffers()}
        model.train()
        for m in model.modules():
            if isinstance(m, (torch.nn.Dropout, torch.nn.MultiheadAttention)):
                m.eval()  # dropout off (MultiheadAttention's attention dropout follows its own flag)
        try:
            order = list(trainer.train_items)
            for k in range(0, len(order), bs):
                items = order[k:k + bs]
                filled = items + order[:max(0, min(bs, len(order)) - len(items))]
                outputs, targets = self.forward(trainer, filled, step=None)
                final = {key: v for key, v in outputs.items() if key != "aux_outputs"}
                for i, (p, q) in zip(items, crit.matcher(final, targets)):
                    trainer.matching[i] = (p.cpu(), q.cpu())
        finally:
            with torch.no_grad():
                for k, v in model.named_buffers():
                    v.copy_(buffers[k])
            model.train()
        trainer.log(f"recorded the matching of {len(trainer.matching)} training items at step {trainer.step}")

    def state_tensors(self, trainer) -> dict[str, torch.Tensor]:
        out = {}
        for i, (p, q) in trainer.matching.items():
            out[f"matching.{i}.query"], out[f"matching.{i}.target"] = p, q
        return out

    def load_state_tensors(self, trainer, state) -> None:
        trainer.matching = {}
        for k, v in state.items():
            if k.startswith("matching.") and k.endswith(".query"):
                i = int(k.split(".")[1])
                trainer.matching[i] = (v, state[f"matching.{i}.target"])

    def meta(self, trainer) -> dict:
        return dict(n_matched_items=len(trainer.matching))
