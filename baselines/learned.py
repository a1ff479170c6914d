"""The method side of every learned baseline: checkpoint, device, clouds, seeding.

A subclass sets ``recipe`` (its :class:`~baselines.training.Recipe`) and implements
:meth:`LearnedBaseline.sample`: ``clouds (B, n_points, 3)``, scales -> ``B`` grasp
batches. Options every learned baseline takes: ``checkpoint`` (a ``bench train <name>``
folder's ``model/``; default: the shipped ``baselines/weights/<name>``), ``device``,
``n_grasps`` (default 16). A cloud the network cannot use (non-finite, fewer points than
the encoder samples) gets no grasps and one line on stderr; clouds with more points are
reduced by farthest-point sampling (deterministic).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

import torch

from baselines.method import GraspMethod, MethodError, Observation
from dgtr.grasp import GraspBatch

__all__ = ["LearnedBaseline", "WEIGHTS_DIR"]

#: where the shipped baseline checkpoints live (baselines/weights/<name>/)
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


class LearnedBaseline(GraspMethod):
    recipe = None  # a Recipe instance

    def __init__(self, *, checkpoint: str | Path | None = None, device: str = "cpu", n_grasps: int = 16) -> None:
        from baselines.checkpoint import checkpoint_digest
        from baselines.training import load_method_checkpoint

        if not isinstance(n_grasps, int) or isinstance(n_grasps, bool) or n_grasps < 1:
            raise MethodError(f"n_grasps: expected a positive integer, got {n_grasps!r}")
        self.n_grasps = n_grasps
        self.checkpoint = Path(checkpoint) if checkpoint is not None else WEIGHTS_DIR / self.recipe.name
        self.device = torch.device(device)
        self.model, self.config = load_method_checkpoint(self.recipe, self.checkpoint, device=self.device)
        self.checkpoint_sha256 = checkpoint_digest(self.checkpoint)

    def describe(self) -> dict:
        d = super().describe()
        d.update(checkpoint=str(self.checkpoint), checkpoint_sha256=self.checkpoint_sha256)
        return d

    @property
    def n_points(self) -> int:
        from baselines.common import ENCODERS

        return ENCODERS[self.config.model.encoder][0]

    def _cloud(self, o: Observation) -> torch.Tensor | None:
        from baselines.common import fit_cloud

        try:
            return fit_cloud(o.points.to(self.device, torch.float32), self.n_points)
        except ValueError as e:
            print(f"{self.name}: {o.code} at scale {o.scale:g}: unusable cloud ({e}); no grasps", file=sys.stderr)
            return None

    def sample(self, clouds: torch.Tensor, scales: list[float], observations: list[Observation],
               generator: torch.Generator) -> list[GraspBatch]:
        raise NotImplementedError

    @torch.no_grad()
    def predict(self, observations: Sequence[Observation], *, seed: int) -> list[GraspBatch]:
        torch.manual_seed(seed)
        g = torch.Generator(device=self.device).manual_seed(seed)
        clouds = [self._cloud(o) for o in observations]
        out = [GraspBatch.empty() for _ in observations]
        ok = [i for i, c in enumerate(clouds) if c is not None]
        if ok:
            got = self.sample(torch.stack([clouds[i] for i in ok]), [observations[i].scale for i in ok],
                              [observations[i] for i in ok], g)
            for i, grasps in zip(ok, got):
                out[i] = grasps.to(device="cpu", dtype=torch.float32)
        return out

