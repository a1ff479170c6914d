"""The one adapter of every learned method: checkpoint, device, clouds, seeding.

A subclass sets ``recipe`` (its :class:`~dgtr.learning.trainer.Recipe`) and
``shipped_checkpoint`` (the folder its default weights ship in), and implements
:meth:`LearnedMethod.sample`: ``clouds (B, n_points, 3)``, scales, observations ->
``B`` grasp batches. Options every learned method takes: ``checkpoint`` (a ``bench train
<name>`` folder's ``model/``; default: the shipped one), ``device``, and its own. A cloud
the network cannot use (non-finite, fewer points than the network samples) gets no
grasps and one line on stderr; clouds with more points are reduced by farthest-point
sampling (deterministic).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

import torch

from dgtr.grasp import GraspBatch
from dgtr.learning.method import GraspMethod, MethodError, Observation

__all__ = ["LearnedMethod", "load_trained", "fit_cloud"]


def load_trained(recipe, path: str | Path, *, device="cpu"):
    """``(model in eval mode, config)`` from a checkpoint folder (``bench train``'s
    ``model/``, one of its ``checkpoints/step-<N>``, or a shipped one); a missing or
    mismatched one raises :class:`MethodError` with the command that trains it."""
    from dgtr.learning.checkpoint import CheckpointError, load_checkpoint

    path = Path(path)
    hint = f"train one with `bench train {recipe.name} --out RUN` and pass checkpoint=RUN/model"
    if not (path / "weights.pt").is_file():
        raise MethodError(f"{path}: no {recipe.name} checkpoint ({hint})")
    try:
        config, state = load_checkpoint(path, method=recipe.name, map_location=device)
    except CheckpointError as e:
        raise MethodError(f"{e} ({hint})") from None
    cfg = recipe.config_from_dict(config, where=f"{path}/config.json")
    model = recipe.build(cfg.model)
    if any(k.startswith("model.") for k in state):  # a training checkpoint: the model's tensors only
        state = {k[6:]: v for k, v in state.items() if k.startswith("model.")}
    weights = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    try:
        model.load_state_dict(weights)
    except RuntimeError as e:  # another architecture: name the first mismatch
        first = " ".join(str(e).strip().splitlines()[:2])[:300]
        raise MethodError(f"{path}: weights do not fit the configured {recipe.name} ({first}; {hint})") from None
    return model.to(device).eval(), cfg


def fit_cloud(points: torch.Tensor, n: int) -> torch.Tensor:
    """``(P, 3)`` -> ``(n, 3)``: farthest-point samples when ``P > n`` (deterministic);
    a cloud of another shape, with fewer points or with non-finite ones raises ``ValueError``."""
    from dgtr.geometry.sampling import farthest_point_sample

    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"{tuple(points.shape)} points, the network needs ({n}, 3)")
    if not torch.isfinite(points).all():
        raise ValueError("non-finite points")
    if len(points) < n:
        raise ValueError(f"{tuple(points.shape)} points, the network needs ({n}, 3)")
    return points if len(points) == n else points[farthest_point_sample(points[None], n)[0]]


class LearnedMethod(GraspMethod):
    """A method whose network ``bench train`` trains (see the module doc)."""

    #: the method's training recipe
    recipe = None
    #: where its default checkpoint ships
    shipped_checkpoint: Path | None = None

    def __init__(self, *, checkpoint: str | Path | None = None, device: str = "cpu") -> None:
        from dgtr.learning.checkpoint import checkpoint_digest

        if checkpoint is None and self.shipped_checkpoint is None:
            raise MethodError(f"{self.name}: no shipped checkpoint; pass checkpoint=PATH")
        self.checkpoint = Path(checkpoint) if checkpoint is not None else Path(self.shipped_checkpoint)
        self.device = torch.device(device)
        self.model, self.config = load_trained(self.recipe.named(self.name), self.checkpoint, device=self.device)
        self.checkpoint_sha256 = checkpoint_digest(self.checkpoint)  # once: describe() and any cache key

    @property
    def n_points(self) -> int:
        """Points of each cloud the network takes."""
        return self.recipe.n_points(self.config)

    def _cloud(self, o: Observation) -> torch.Tensor | None:
        try:
            return fit_cloud(o.points.to(self.device, torch.float32), self.n_points)
        except ValueError as e:
            print(f"{self.name}: {o.code} at scale {o.scale:g}: unusable cloud ({e}); no grasps", file=sys.stderr)
            return None

    def sample(self, clouds: torch.Tensor, scales: list[float], observations: list[Observation],
               generator: torch.Generator) -> list[GraspBatch]:
        """``clouds (B, n_points, 3)`` of the usable observations -> one batch each."""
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
